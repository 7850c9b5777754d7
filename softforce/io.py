"""A sensor's file: one zip archive holding a versioned JSON description and a NumPy ``.npz`` of its arrays,
both verified by SHA-256 on loading. No pickle: a file can be read without running anything it holds.

Layout: ``header.json`` {"format", "version", "sha256": {entry: hex digest}}, ``sensor.json`` (the payload)
and ``arrays.npz`` (numeric arrays only, loaded with ``allow_pickle=False``).
"""
from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

FORMAT = "softforce.sensor"
VERSION = 3              # written; 2 adds the force-scale term ("force_scale_std"), 3 the contact decision's
#                          temperature ("decision_temperature")
READS = (1, 2, 3)        # versions this softforce reads (version 1 has no force-scale term; 1 and 2 no temperature)
ENTRIES = ("sensor.json", "arrays.npz")


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_archive(path, payload: dict, arrays: dict) -> Path:
    """Write payload (JSON values) and arrays {name: numeric ndarray} to ``path`` -> the path written."""
    path = Path(path)
    body = json.dumps(payload, indent=1, sort_keys=True).encode()
    buf = io.BytesIO()
    for k, v in arrays.items():
        if np.asarray(v).dtype.kind not in "biuf":
            raise ValueError(f"array {k!r} must be numeric, got dtype {np.asarray(v).dtype}")
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    blobs = {"sensor.json": body, "arrays.npz": buf.getvalue()}
    header = {"format": FORMAT, "version": VERSION, "sha256": {k: _digest(b) for k, b in blobs.items()}}
    tmp = path.with_name(path.name + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("header.json", json.dumps(header, indent=1))
        for k, b in blobs.items():
            z.writestr(k, b)
    tmp.replace(path)
    return path


def read_archive(path) -> tuple[dict, dict]:
    """(payload, arrays) of a file written by :func:`write_archive`; ValueError names the file and what is wrong
    (not a sensor file, another format version, a missing entry, content that fails its checksum)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"sensor file {path} not found")
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            missing = [n for n in ("header.json",) + ENTRIES if n not in names]
            if missing:
                raise ValueError(f"sensor file {path} lacks {missing}: not a softforce sensor file")
            header = json.loads(z.read("header.json"))
            blobs = {n: z.read(n) for n in ENTRIES}
    except (zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError, OSError, EOFError) as e:
        raise ValueError(f"sensor file {path} cannot be read as a softforce sensor ({e})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ValueError(f"sensor file {path}: format {header.get('format') if isinstance(header, dict) else None!r}"
                         f" is not {FORMAT!r}")
    if header.get("version") not in READS:
        raise ValueError(f"sensor file {path} has format version {header.get('version')!r}; this softforce reads "
                         f"versions {', '.join(map(str, READS))}: calibrate again or use the softforce that wrote it")
    sums = header.get("sha256") or {}
    for n, b in blobs.items():
        if sums.get(n) != _digest(b):
            raise ValueError(f"sensor file {path}: {n} fails its SHA-256 check (the file was edited or is corrupted)")
    try:
        payload = json.loads(blobs["sensor.json"])
        with np.load(io.BytesIO(blobs["arrays.npz"]), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (ValueError, json.JSONDecodeError) as e:
        raise ValueError(f"sensor file {path}: its content cannot be read ({e})") from None
    return payload, arrays
