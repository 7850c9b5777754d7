"""rigdata: the data of a tendon-driven soft-robot rig, recorded or simulated — the dataset interface, its two
folder formats, their validation, the image encodings, the geometry shared by renderers and reconstruction,
and the force metrics.

Public entry points::

    rigdata.load_dataset(DIR)             # testbed HDF5 folder or recorded folder -> Dataset (validated first)
    rigdata.validate_folder(DIR)          # (sequences, frames); python -m rigdata.validate DIR [--full]
    rigdata.write_recorded(ds, DIR)       # export any Dataset to the recorded folder layout
    rigdata.force_metrics(true, pred)     # RMSE and MRE per axis and of |F|
    rigdata.default_dataset(quick=False)  # the embedded default dataset's folder (made by the simulator on
                                          # first use)

Modules: :mod:`~rigdata.dataset` (Dataset, Sequence), :mod:`~rigdata.storage` and :mod:`~rigdata.h5dataset`
(testbed HDF5 folders), :mod:`~rigdata.recorded` and :mod:`~rigdata.recorded_writer` (recorded folders),
:mod:`~rigdata.encodings` (depth and mask files), :mod:`~rigdata.validate` (the checks),
:mod:`~rigdata.loader` (``load_dataset``), :mod:`~rigdata.geometry` (tip caps, ray-capsule),
:mod:`~rigdata.metrics` and :mod:`~rigdata.default`. rigdata imports no other package of the project at
import time. See docs/rigdata.md.
"""
from .dataset import CONTACT_THRESHOLD, Dataset, Sequence
from .default import default_dataset
from .geometry import TIP_CAPS
from .loader import load_dataset
from .metrics import force_metrics
from .recorded_writer import write_recorded
from .storage import DatasetError
from .validate import validate_folder

__all__ = ["load_dataset", "Dataset", "Sequence", "DatasetError", "validate_folder", "write_recorded",
           "force_metrics", "default_dataset", "TIP_CAPS", "CONTACT_THRESHOLD"]
