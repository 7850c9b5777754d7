"""One validation pass over a dataset folder, before any compute (docs/rigdata.md, "Validation").

``validate_recorded(root)`` checks everything the loader and the methods rely on in a recorded folder and
returns what the loader needs (normalised calibration, per-sequence tables, image size); every problem found
is collected and one :class:`~rigdata.storage.DatasetError` lists them all, each naming the file, the field
and the frame (one message about many files is listed once, with the count). ``validate_testbed(root)``
checks a testbed HDF5 folder and returns its meta; ``validate_folder(root)`` checks either kind. The checks
never change what they are given: they return normalised copies.

One module per part of a folder:

- :mod:`~rigdata.validate.calibration`: calibration.json against its JSON schema, then its geometry and units;
- :mod:`~rigdata.validate.frames`: frames.csv (parser, header, values);
- :mod:`~rigdata.validate.images`: image headers, kinds, sizes, depth and mask values, centreline.npy;
- :mod:`~rigdata.validate.encoding_checks`: which depth kind and segment encoding the files hold;
- :mod:`~rigdata.validate.split`: split.json;
- :mod:`~rigdata.validate.folder`: the pass over a whole folder (recorded or testbed);
- :mod:`~rigdata.validate.problems`: the collector that turns every problem into one error;
- :mod:`~rigdata.validate.cli`: ``python -m rigdata.validate DIR [--full]``.
"""
from .calibration import CALIBRATION_SCHEMA, MAX_LENGTH_M, check_calibration
from .cli import main
from .folder import (RecordedInfo, folder_kind, validate_folder, validate_recorded, validate_testbed,
                     validate_testbed_meta)
from .frames import MAX_FORCE_N, RecordedSequenceInfo
from .images import MAX_DEPTH_M, MAX_IMAGE_SIDE, check_depth_units, read_depth_npy
from .problems import MAX_PROBLEMS, Problems
from .split import SPLIT_SCHEMA, validate_split

__all__ = ["validate_recorded", "validate_testbed", "validate_folder", "folder_kind", "validate_split",
           "validate_testbed_meta", "check_calibration", "RecordedSequenceInfo", "RecordedInfo", "Problems",
           "CALIBRATION_SCHEMA", "SPLIT_SCHEMA", "MAX_IMAGE_SIDE", "MAX_DEPTH_M", "MAX_FORCE_N", "MAX_LENGTH_M",
           "MAX_PROBLEMS", "check_depth_units", "read_depth_npy", "main"]
