"""``rigdata.load_dataset`` (also ``testbed.load_dataset`` and ``softforce.load_dataset``): the loader dispatch
above the two dataset backends.

A folder with a meta.json is a testbed HDF5 dataset (:mod:`rigdata.h5dataset`), one with a
calibration.json a recorded dataset (:mod:`rigdata.recorded`); both give the interface of
:mod:`rigdata.dataset`.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

from .dataset import Dataset
from .h5dataset import load_testbed
from .recorded import load_recorded
from .storage import DatasetError
from .validate import folder_kind

__all__ = ["load_dataset"]


def load_dataset(path, depth_backend: Callable | None = None, mask_backend: Callable | None = None,
                 validate: bool | str = True) -> Dataset:
    """Open a testbed HDF5 folder or a recorded-real folder (docs/conventions.md) as a lazy Dataset.

    ``depth_backend(rgb (H,W,3) uint8) -> (H,W) float m`` and ``mask_backend(rgb) -> (H,W) bool`` fill in
    depth/mask that a recorded folder lacks; without them such a sequence simply has no "depth"/"mask".
    ``validate`` (default True) checks the whole folder before anything is computed: a recorded folder's
    calibration, tables, split and every image header (:mod:`rigdata.validate`); a testbed folder's split
    and every file's SHA-256 against meta.json. ``"full"`` also decodes every image / reads every array;
    False keeps only the cheap checks. Problems raise one DatasetError naming file, field and frame.

    Example
    -------
    >>> ds = load_dataset(DIR)                                     # doctest: +SKIP
    >>> seq = ds[0]; seq["force"].shape                            # doctest: +SKIP
    (20, 3)
    """
    if not isinstance(path, (str, os.PathLike)):
        raise DatasetError(f"path must be a dataset folder (str or os.PathLike), got {type(path).__name__} {path!r}")
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    if validate not in (True, False, "full"):
        raise ValueError(f"validate must be True, False or 'full', got {validate!r}")
    if folder_kind(root) == "testbed":
        return load_testbed(root, validate)
    return load_recorded(root, depth_backend=depth_backend, mask_backend=mask_backend, validate=validate)
