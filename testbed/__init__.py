"""testbed: the synthetic rig of the paper in simulation (rod + plate + camera), its renderers and the
generator of its datasets.

Public entry points::

    testbed.default_dataset(quick=False) # path of the embedded default dataset (generated on first use)
    testbed.generate_dataset(DIR, ...)   # same as `python -m testbed.generate`
    testbed.default_rig(width, height)   # the rig: robot, plate, camera, actuation, motion
    testbed.write_recorded(ds, DIR)      # export to the recorded folder layout (any encoding, relative depth
                                         # from the testbed's depth-network model; python -m testbed.export)
    testbed.load_dataset(DIR)            # the data loader, rigdata.load_dataset (also Dataset, Sequence,
                                         # DatasetError: the dataset I/O lives in rigdata)

See docs/testbed.md (the simulator) and docs/rigdata.md (the formats and the loader).
"""
from rigdata import Dataset, DatasetError, Sequence, load_dataset

from .camera import Camera, look_at
from .default import cache_root, default_dataset
from .version import GENERATOR_VERSION
from .motors import ActuationModel
from .render import Renderer
from .rig import DEFAULT_ROBOT, Rig, default_rig
from .simulate import simulate_sequence
from .trajectory import TrajectoryConfig, random_pwm_trajectory

__all__ = ["load_dataset", "default_dataset", "generate_dataset", "make_sequence", "default_rig", "Rig",
           "Dataset", "Sequence", "DatasetError", "Camera", "look_at", "ActuationModel", "TrajectoryConfig",
           "random_pwm_trajectory", "Renderer", "simulate_sequence", "write_recorded", "cache_root",
           "GENERATOR_VERSION", "DEFAULT_ROBOT"]


def __getattr__(name):
    # generate and export are imported lazily so that `python -m testbed.generate` / `python -m testbed.export`
    # run them exactly once
    if name in ("generate_dataset", "make_sequence"):
        from . import generate
        return getattr(generate, name)
    if name == "write_recorded":
        from .export import write_recorded
        return write_recorded
    raise AttributeError(f"module 'testbed' has no attribute {name!r}")
