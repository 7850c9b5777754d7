"""The shared in-memory dataset interface: ``Dataset`` (ds.meta, ds.names, ds[name], ds.split(...)) and
lazily read ``Sequence`` objects (seq["rgb"] ...).

This module sits below both backends: :mod:`rigdata.h5dataset` (testbed HDF5 folders) and
:mod:`rigdata.recorded` (recorded folders) subclass ``Sequence``; :mod:`rigdata.loader` chooses between
them (``rigdata.load_dataset``). It imports neither.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .storage import DatasetError

__all__ = ["Dataset", "Sequence", "DatasetError", "default_split", "meta_to_numpy", "CONTACT_THRESHOLD"]

#: N; |F| above which a frame counts as in contact when its source has no contact flags (recorded frames.csv)
CONTACT_THRESHOLD = 0.02


class Sequence:
    """One recorded or generated sequence of T frames; arrays are read on first access and then cached.

    Keys: rgb (T,H,W,3) uint8, depth (T,H,W) float32 m, mask (T,H,W) bool, pwm (T,n), tension (T,n) N,
    force (T,3) N in B, contact (T,) bool, centreline (T,K,3) m in B, time (T,) s, plus optional
    depth_relative, mask_noisy and extras listed by ``keys()``.
    """

    def __init__(self, name: str, n_frames: int, keys: tuple, attrs: dict | None = None):
        self.name = name
        self._n = int(n_frames)
        self._keys = tuple(keys)
        self.attrs = dict(attrs or {})
        self._cache: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, frames={self._n})"

    def keys(self) -> tuple:
        """Names of the arrays this sequence provides."""
        return self._keys

    def __contains__(self, key) -> bool:
        return key in self._keys

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._cache:
            if key not in self._keys:
                raise KeyError(f"sequence {self.name!r} has no array {key!r}; available: {list(self._keys)}")
            self._cache[key] = self._load(key)
        return self._cache[key]

    def read(self, key: str, frames=slice(None)) -> np.ndarray:
        """Read frames (index, slice or index array, in any order, negative from the end) of one array without
        caching the whole array; IndexError naming the sequence for frames outside 0 … T−1."""
        if key not in self._keys:
            raise KeyError(f"sequence {self.name!r} has no array {key!r}; available: {list(self._keys)}")
        frames = self._frame_index(frames)
        if key in self._cache:
            return self._cache[key][frames]
        if isinstance(frames, np.ndarray):           # storage reads increasing indices: read sorted, reorder
            uniq, inverse = np.unique(frames, return_inverse=True)
            return self._load(key, uniq)[inverse.reshape(frames.shape)]
        return self._load(key, frames)

    def _frame_index(self, frames):
        """frames as a slice, an int in 0 … T−1 or an int array of them; IndexError / TypeError naming the sequence."""
        if isinstance(frames, slice):
            return frames
        if isinstance(frames, (bool, np.bool_)):
            raise TypeError(f"sequence {self.name!r}: frames must be an index, a slice or an index array, "
                            f"got {frames!r}")
        arr = np.asarray(frames)
        if arr.dtype.kind not in "iu":
            raise TypeError(f"sequence {self.name!r}: frames must be integer indices, got {frames!r}"[:300])
        bad = (arr < -self._n) | (arr >= self._n)
        if np.any(bad):
            raise IndexError(f"sequence {self.name!r}: frame {int(arr[bad].flat[0])} is outside 0 … {self._n - 1} "
                             f"({self._n} frames)")
        arr = np.where(arr < 0, arr + self._n, arr)
        return int(arr) if arr.ndim == 0 else arr

    def _load(self, key: str, frames=slice(None)) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class Dataset:
    """Sequences by name plus metadata; ``ds[name_or_index]``, iteration, ``len``, ``split('train'|'test')``."""

    def __init__(self, meta: dict, names: list[str], factory: Callable[[str], Sequence], root: Path | None = None):
        self.meta = meta
        self.names = sorted(names)
        self._factory = factory
        self.root = root
        split = meta.get("split", {})
        unknown = [n for part in split.values() for n in part if n not in set(self.names)]
        if unknown:
            raise DatasetError(f"{root}: split names sequences that do not exist: {unknown[:5]}")

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, sequences={len(self)})"

    def __iter__(self) -> Iterator[Sequence]:
        for name in self.names:
            yield self._factory(name)

    def __getitem__(self, key) -> Sequence:
        if isinstance(key, (int, np.integer)):
            if not -len(self.names) <= key < len(self.names):
                raise IndexError(f"sequence index {key} out of range for {len(self.names)} sequences")
            key = self.names[key]
        if key not in self.names:
            raise KeyError(f"no sequence named {key!r} (have {len(self.names)}, e.g. {self.names[:3]})")
        return self._factory(key)

    def split(self, which: str) -> list[Sequence]:
        """The sequences of meta["split"][which] ('train' or 'test'), in split order."""
        split = self.meta.get("split", {})
        if which not in split:
            raise ValueError(f"which must be one of {sorted(split)}, got {which!r}")
        return [self._factory(n) for n in split[which]]


def default_split(names: list[str], rng: np.random.Generator | None = None, test_fraction: float = 0.2) -> dict:
    """80/20 train/test split of names: random from rng if given, else by sorted name (last 20 % test)."""
    names = sorted(names)
    n_test = int(round(test_fraction * len(names)))
    if len(names) >= 2:
        n_test = min(max(n_test, 1), len(names) - 1)
    order = list(rng.permutation(len(names))) if rng is not None else list(range(len(names)))
    test = sorted(names[i] for i in order[len(names) - n_test:])
    train = [n for n in names if n not in set(test)]
    return {"train": train, "test": test}


def meta_to_numpy(meta: dict) -> dict:
    """Convert the JSON lists of meta["camera"] and meta["plane"] to NumPy arrays (in place) and return meta."""
    cam = meta.get("camera")
    if cam:
        for k in ("K", "R_CB", "t_CB"):
            if k in cam:
                cam[k] = np.asarray(cam[k], dtype=float)
    plane = meta.get("plane")
    if plane:
        for k in ("point", "normal"):
            if k in plane:
                plane[k] = np.asarray(plane[k], dtype=float)
    return meta
