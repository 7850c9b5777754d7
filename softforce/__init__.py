"""softforce: the calibrated monocular tip-force pipeline, for a live rig or any recording.

    import softforce
    ds = softforce.load_dataset(DIR)                     # a testbed or recorded folder
    sensor = softforce.calibrate(ds, model="cosserat")   # on its training split (frames of known load)
    sensor.save("rig.sensor"); sensor = softforce.load("rig.sensor")
    sensor.reset()                                       # a new sequence
    est = sensor.estimate({"rgb": ..., "mask": ..., "depth": ..., "pwm": ..., "time": ...})
    est.force, est.std, est.covariance, est.converged    # N in the base frame B

Modules: :mod:`~softforce.rig` (the rig a dataset declares), :mod:`~softforce.reconstruction` (frame ->
centreline points), :mod:`~softforce.calibration` (frame choice, rig calibration, priors),
:mod:`~softforce.error_model` (noise measurement and coverage check), :mod:`~softforce.sensor` (the Sensor),
:mod:`~softforce.io` (its file). SI units, frames as in the cosserat package.
"""
from rigdata import load_dataset

from .error_model import COVERAGE_TARGET, ModelCalibration, calibrate_error_model, uncertainty_note
from .calibration import SharedCalibration, calibrate_shared, contact_of
from .rig import Rig
from .sensor import Sensor, Statistics, UncertaintyWarning, calibrate, estimate_along, load

__all__ = ["load_dataset", "calibrate", "load", "Sensor", "Statistics", "UncertaintyWarning", "Rig",
           "SharedCalibration", "ModelCalibration", "calibrate_shared", "calibrate_error_model", "estimate_along",
           "uncertainty_note", "contact_of", "COVERAGE_TARGET"]
