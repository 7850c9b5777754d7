"""Testbed HDF5 dataset folders (meta.json + one ``<name>.h5`` per sequence, :mod:`rigdata.storage`) as a
lazy :class:`~rigdata.dataset.Dataset`: one backend of ``rigdata.load_dataset``."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import storage
from .dataset import Dataset, Sequence, meta_to_numpy
from .storage import DatasetError
from .validate import validate_testbed

__all__ = ["H5Sequence", "load_testbed"]


class H5Sequence(Sequence):
    """A sequence stored as one testbed HDF5 file (see rigdata.storage)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        with storage.open_sequence(self.path) as f:
            try:
                n = int(f["time"].shape[0])
                keys = tuple(sorted(f.keys()))
                attrs = _json_attrs(f, self.path)
            except DatasetError:
                raise
            except Exception as e:
                raise DatasetError(f"{self.path}: corrupt HDF5 file ({e})") from None
        super().__init__(attrs.get("name", self.path.stem), n, keys, attrs)

    def _load(self, key: str, frames=slice(None)) -> np.ndarray:
        with storage.open_sequence(self.path) as f:
            try:
                data = f[key][frames]
            except Exception as e:
                raise DatasetError(f"{self.path}: cannot read {key!r}, corrupt or truncated file ({e})") from None
        if key == "depth_relative":
            data = data.astype(np.float32)
        return np.asarray(data)


def _json_attrs(f, path: Path) -> dict:
    try:
        return json.loads(f.attrs["attrs_json"])
    except Exception as e:
        raise DatasetError(f"{path}: corrupt sequence attributes ({e})") from None


def load_testbed(root, validate: bool | str = True) -> Dataset:
    """Open a testbed HDF5 folder as a lazy Dataset, after :func:`rigdata.validate.validate_testbed`.

    ``validate``: True checks every file's SHA-256 against meta.json, "full" reads every array, False opens
    each file's header only; DatasetError naming the file otherwise.
    """
    root = Path(root)
    meta = validate_testbed(root, validate)
    # the testbed's renderer draws the rod as capsules: every testbed dataset has round tip caps
    meta.setdefault("tip_cap", "round")
    meta.setdefault("depth_kind", "metric")       # "depth" is metric; the monocular view is "depth_relative"
    meta_to_numpy(meta)
    return Dataset(meta, meta["names"], lambda n: H5Sequence(root / f"{n}.h5"), root)
