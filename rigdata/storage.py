"""HDF5 and JSON files of a testbed dataset, written atomically (temporary file + rename).

Layout of a testbed dataset folder::

    DIR/meta.json            dataset metadata (robot, plane, camera, actuation, seed, split, version, ...)
    DIR/seq_00000.h5 ...     one HDF5 file per sequence; datasets named as the Sequence keys

A sequence file exists under its final name only once it is complete; partially written files carry a
``.tmp`` suffix and are removed or overwritten on resume. Every array carries a Fletcher-32 checksum, so
a damaged file raises ``DatasetError`` when read instead of returning wrong numbers. ``verify_sequence``
reads every array (so every checksum) of a file; the generator also records each finished file's SHA-256
in ``meta.json`` ("checksums"), checked by ``load_dataset`` and on resume.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import h5py
import numpy as np

__all__ = ["DatasetError", "write_json", "read_json", "write_sequence", "open_sequence", "verify_sequence",
           "file_sha256", "SEQUENCE_KEYS", "IMAGE_KEYS"]

#: per-frame arrays every testbed sequence file holds
SEQUENCE_KEYS = ("rgb", "depth", "mask", "pwm", "tension", "force", "contact", "centreline", "time")
#: image-like arrays, stored chunked one frame per chunk and compressed
IMAGE_KEYS = ("rgb", "depth", "mask", "depth_relative", "mask_noisy")
#: arrays that are finite in every frame of a valid file (anchor, for one, is NaN without contact)
FINITE_KEYS = ("pwm", "tension", "force", "centreline", "time")
FORMAT = "softforce-testbed"


class DatasetError(ValueError):
    """A dataset file or folder is missing, corrupt, truncated or inconsistent (the message names it)."""


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_json(path, obj) -> None:
    """Write obj as indented JSON to path atomically."""
    path = Path(path)
    tmp = _tmp_path(path)
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path) -> dict:
    """Read a JSON object from path; DatasetError if missing or unreadable."""
    path = Path(path)
    try:
        with open(path) as f:
            obj = json.load(f)
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: corrupt or truncated JSON ({e})") from None
    if not isinstance(obj, dict):
        raise DatasetError(f"{path}: expected a JSON object, got {type(obj).__name__}")
    return obj


def _digest(a: np.ndarray) -> str:
    """SHA-256 (hex) of an array's dtype, shape and bytes."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def write_sequence(path, arrays: dict, attrs: dict) -> None:
    """Write one sequence (dict of per-frame NumPy arrays, dict of JSON-able attributes) atomically to path."""
    path = Path(path)
    tmp = _tmp_path(path)
    # -0.0 -> 0.0, so that a file's bytes (its SHA-256 in meta.json) are a function of the values alone
    arrays = {k: (a + a.dtype.type(0)) if a.dtype.kind == "f" else a for k, a in
              ((k, np.asarray(v)) for k, v in arrays.items())}
    try:
        with h5py.File(tmp, "w") as f:
            for key, value in arrays.items():
                if key in IMAGE_KEYS:
                    chunks = (1,) + value.shape[1:]
                    f.create_dataset(key, data=value, chunks=chunks, compression="lzf",
                                     shuffle=value.dtype.itemsize > 1, fletcher32=True)
                else:                      # checksummed so that corruption is an error, not silent
                    f.create_dataset(key, data=value, chunks=value.shape or None, fletcher32=value.ndim > 0)
            f.attrs["format"] = FORMAT
            text = json.dumps(attrs, sort_keys=True)
            f.attrs["attrs_json"] = text
            # SHA-256 of every array's bytes and of the attributes: HDF5's Fletcher-32 misses some damage
            # (a corrupted byte of a compressed chunk was measured to read back changed without an error)
            f.attrs["sha256_json"] = json.dumps({k: _digest(v) for k, v in arrays.items()}
                                                | {"attrs_json": hashlib.sha256(text.encode()).hexdigest()},
                                                sort_keys=True)
            f.attrs["complete"] = True
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def open_sequence(path) -> h5py.File:
    """Open a sequence file read-only; DatasetError naming the file if it is corrupt, truncated or foreign."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise DatasetError(f"{path}: sequence file not found") from None
    except OSError as e:
        raise DatasetError(f"{path}: corrupt or truncated HDF5 file ({e})") from None
    try:
        ok = f.attrs.get("format") == FORMAT and bool(f.attrs.get("complete", False))
        missing = [k for k in SEQUENCE_KEYS if k not in f]
    except Exception as e:  # h5py raises various errors on damaged metadata
        f.close()
        raise DatasetError(f"{path}: corrupt HDF5 file ({e})") from None
    if not ok or missing:
        f.close()
        why = f"missing arrays {missing}" if missing else "not a complete testbed sequence file"
        raise DatasetError(f"{path}: {why}")
    return f


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def verify_sequence(path, n_frames: int | None = None, size: tuple[int, int] | None = None) -> None:
    """Read every array of a sequence file (verifying every Fletcher-32 checksum) and check its shapes.

    ``n_frames`` and ``size`` (width, height) are what the file must hold. DatasetError naming the file and
    the array otherwise.
    """
    path = Path(path)
    with open_sequence(path) as f:
        key = None
        try:
            attrs = json.loads(f.attrs["attrs_json"])
            if not isinstance(attrs, dict):
                raise ValueError("attributes are not a JSON object")
            digests = json.loads(f.attrs["sha256_json"]) if "sha256_json" in f.attrs else {}
            if digests and digests.get("attrs_json") != hashlib.sha256(f.attrs["attrs_json"].encode()).hexdigest():
                raise ValueError("attributes do not match their SHA-256")
            shapes = {}
            for key in f.keys():
                data = f[key][...]
                if key in FINITE_KEYS and not np.all(np.isfinite(data)):
                    raise ValueError("non-finite values")
                if digests and digests.get(key) != _digest(data):
                    raise ValueError("data do not match their SHA-256")
                shapes[key] = data.shape
            if digests and sorted(set(digests) - {"attrs_json"}) != sorted(f.keys()):
                raise ValueError("the arrays are not those written")
            key = None
        except Exception as e:  # h5py/zlib/fletcher32 errors come in many types
            where = f"array {key!r}" if key else "attributes"
            raise DatasetError(f"{path}: {where} corrupt ({str(e).splitlines()[0] if str(e) else type(e).__name__})"
                               ) from None
    T = shapes["time"][0] if shapes["time"] else 0
    for key, shape in shapes.items():
        if not shape or shape[0] != T:
            raise DatasetError(f"{path}: array {key!r} has shape {shape}, not {T} frames like 'time'")
    if n_frames is not None and T != n_frames:
        raise DatasetError(f"{path}: holds {T} frames, the dataset {n_frames}")
    if size is not None:
        w, h = size
        for key in IMAGE_KEYS:
            if key in shapes and tuple(shapes[key][1:3]) != (h, w):
                raise DatasetError(f"{path}: array {key!r} frames are {shapes[key][2]}x{shapes[key][1]} pixels, "
                                   f"the dataset's {w}x{h}")
