"""The shared in-memory dataset interface: ``Dataset`` (ds.meta, ds.names, ds[name], ds.split(...)) and
lazily read ``Sequence`` objects (seq["rgb"] ...), for testbed HDF5 folders and recorded-real folders.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from . import storage
from .storage import DatasetError

__all__ = ["Dataset", "Sequence", "H5Sequence", "load_dataset", "DatasetError"]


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
        """Read frames (index, slice or index array) of one array without caching the whole array."""
        if key in self._cache:
            return self._cache[key][frames]
        if key not in self._keys:
            raise KeyError(f"sequence {self.name!r} has no array {key!r}; available: {list(self._keys)}")
        return self._load(key, frames)

    def _load(self, key: str, frames=slice(None)) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class H5Sequence(Sequence):
    """A sequence stored as one testbed HDF5 file (see testbed.storage)."""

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
    import json
    try:
        return json.loads(f.attrs["attrs_json"])
    except Exception as e:
        raise DatasetError(f"{path}: corrupt sequence attributes ({e})") from None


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


def _load_testbed(root: Path, validate: bool | str = True) -> Dataset:
    meta = storage.read_json(root / "meta.json")
    if meta.get("format") != storage.FORMAT:
        raise DatasetError(f"{root / 'meta.json'}: not a testbed dataset (format {meta.get('format')!r})")
    names = meta.get("names", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or not names:
        raise DatasetError(f"{root / 'meta.json'}: 'names' must be a non-empty list of sequence names")
    if len(set(names)) != len(names):
        raise DatasetError(f"{root / 'meta.json'}: 'names' lists a sequence twice")
    hint = f"resume with `python -m testbed.generate --out {root}`"
    missing = [n for n in names if not (root / f"{n}.h5").exists()]
    if missing:
        raise DatasetError(f"{root}: incomplete dataset, {len(missing)} of {len(names)} sequence files missing "
                           f"(e.g. {missing[0]}.h5); {hint}")
    from .validate import validate_split, validate_testbed_meta
    validate_split(meta.get("split"), names, root / "meta.json")
    validate_testbed_meta(meta, root / "meta.json")
    checksums = meta.get("checksums") if isinstance(meta.get("checksums"), dict) else {}
    for n in names:                      # every file before any compute: its SHA-256, else its header
        path = root / f"{n}.h5"
        if validate and n in checksums and storage.file_sha256(path) != checksums[n]:
            raise DatasetError(f"{path}: damaged: its SHA-256 differs from the one recorded in meta.json; {hint} "
                               "(regenerates it)")
        if validate == "full":
            storage.verify_sequence(path, meta.get("n_frames"), (meta.get("width"), meta.get("height")))
        else:
            storage.open_sequence(path).close()
    # the testbed's renderer draws the rod as capsules: every testbed dataset has round tip caps
    meta.setdefault("tip_cap", "round")
    meta_to_numpy(meta)
    return Dataset(meta, names, lambda n: H5Sequence(root / f"{n}.h5"), root)


def load_dataset(path, depth_backend: Callable | None = None, mask_backend: Callable | None = None,
                 validate: bool | str = True) -> Dataset:
    """Open a testbed HDF5 folder or a recorded-real folder (CONVENTIONS.md) as a lazy Dataset.

    ``depth_backend(rgb (H,W,3) uint8) -> (H,W) float m`` and ``mask_backend(rgb) -> (H,W) bool`` fill in
    depth/mask that a recorded folder lacks; without them such a sequence simply has no "depth"/"mask".
    ``validate`` (default True) checks the whole folder before anything is computed: a recorded folder's
    calibration, tables, split and every image header (:mod:`testbed.validate`); a testbed folder's split
    and every file's SHA-256 against meta.json. ``"full"`` also decodes every image / reads every array;
    False keeps only the cheap checks. Problems raise one DatasetError naming file, field and frame.

    Example
    -------
    >>> ds = load_dataset(default_dataset(quick=True))            # doctest: +SKIP
    >>> seq = ds[0]; seq["force"].shape                            # doctest: +SKIP
    (20, 3)
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    if validate not in (True, False, "full"):
        raise ValueError(f"validate must be True, False or 'full', got {validate!r}")
    if (root / "meta.json").exists():
        return _load_testbed(root, validate)
    if (root / "calibration.json").exists():
        from .recorded import load_recorded
        return load_recorded(root, depth_backend=depth_backend, mask_backend=mask_backend, validate=validate)
    raise DatasetError(f"{root}: neither a testbed dataset (meta.json) nor a recorded dataset (calibration.json)")
