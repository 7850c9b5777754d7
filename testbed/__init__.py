"""testbed: the synthetic rig of the paper in simulation (rod + plate + camera), its datasets and loaders.

Public entry points::

    testbed.load_dataset(DIR)            # testbed HDF5 folder or recorded-real folder -> Dataset
    testbed.default_dataset(quick=False) # path of the embedded default dataset (generated on first use)
    testbed.generate_dataset(DIR, ...)   # same as `python -m testbed.generate`
    testbed.default_rig(width, height)   # the rig: robot, plate, camera, actuation, motion
    testbed.write_recorded(ds, DIR)      # export to the recorded-real folder layout (any encoding;
                                         # command line: python -m testbed.export)

See docs/testbed.md.
"""
from .camera import Camera, look_at
from .dataset import Dataset, Sequence
from .default import cache_root, default_dataset
from .loader import load_dataset
from .version import GENERATOR_VERSION
from .motors import ActuationModel
from .recorded import write_recorded
from .render import Renderer
from .rig import DEFAULT_ROBOT, Rig, default_rig
from .simulate import simulate_sequence
from .storage import DatasetError
from .trajectory import TrajectoryConfig, random_pwm_trajectory

__all__ = ["load_dataset", "default_dataset", "generate_dataset", "make_sequence", "default_rig", "Rig",
           "Dataset", "Sequence", "DatasetError", "Camera", "look_at", "ActuationModel", "TrajectoryConfig",
           "random_pwm_trajectory", "Renderer", "simulate_sequence", "write_recorded", "cache_root",
           "GENERATOR_VERSION", "DEFAULT_ROBOT"]


def __getattr__(name):
    # generate is imported lazily so that `python -m testbed.generate` runs it exactly once
    if name in ("generate_dataset", "make_sequence"):
        from . import generate
        return getattr(generate, name)
    raise AttributeError(f"module 'testbed' has no attribute {name!r}")
