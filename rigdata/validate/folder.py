"""One validation pass over a dataset folder, before any compute (docs/testbed.md, "Validation").

``validate_testbed(root)`` checks a testbed HDF5 folder (meta.json, the rig it declares, the split, every
sequence file by its SHA-256 or header) and returns its meta; ``validate_folder(root)`` checks either kind.

``validate_recorded(root)`` checks everything the loader and the methods rely on and returns what the loader
needs (calibration, per-sequence tables, image size); every problem found is collected and one
:class:`~testbed.storage.DatasetError` lists them all, each naming the file, the field and the frame (one
message about many files is listed once, with the count):

- ``calibration.json`` against a JSON schema (keys, types, 3x3 / 3-vectors, tip_cap), then geometry: K a
  pinhole with positive focal lengths and its principal point in the image; R_CB orthonormal with det +1;
  the base in front of the camera; a plate with point, a normal that can be normalised and that faces the
  robot, friction >= 0; pwm_max > 0; the robot (and true_robot) valid TendonRobot arguments in metres;
  every number finite.
- ``frames.csv``: the required columns, as many PWM (and tension) columns as the robot has tendons, numeric
  and finite cells, integer frame numbers that are unique, time strictly increasing, contact and exclude
  0/1. A frame may be dropped explicitly with ``exclude`` = 1: excluded frames are counted and reported
  (``meta["excluded_frames"]`` and a warning) and need no images.
- images, for every kept frame: the file exists, its header is a PNG of the right kind (8-bit RGB; depth
  16-bit millimetres for ``depth_kind`` "metric", 8- or 16-bit grayscale for "relative_inverse"; an 8-bit
  or 1-bit mask, grayscale or palette for an integer ``mask_label``, colour for an [R, G, B] one) or a
  ``.npy`` of float depth, not truncated, and all of them have one size; depth and mask are present for
  every frame or for none. Integer ``.npy`` depth is refused (units); the depth of the first, middle and
  last frame of each sequence is read and must fit the declared kind on the rig's geometry
  (:mod:`testbed.encoding_checks`; a mismatch names the kind that fits) and metric depth must be metres;
  the masks of those frames must fit ``mask_label``.
  ``validate="full"`` decodes every image instead of its header.
- ``centreline.npy``: float (T, K, 3) with one entry per row of frames.csv, finite.
- ``split.json``: lists of existing sequence names, no duplicates, no name in two parts.
"""
from __future__ import annotations

import csv
import difflib
import json
import math
import os
import re
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import encoding_checks, storage
from .dataset import CONTACT_THRESHOLD, default_split
from .storage import DatasetError

__all__ = ["validate_recorded", "validate_testbed", "validate_folder", "folder_kind", "validate_split",
           "validate_testbed_meta", "RecordedSequenceInfo", "RecordedInfo", "CALIBRATION_SCHEMA",
           "MAX_IMAGE_SIDE", "MAX_DEPTH_M"]

MAX_IMAGE_SIDE = 8192          # pixels: larger images are refused before anything decodes them
MAX_DEPTH_M = 50.0             # m: depth beyond this on a lab rig is a units error (millimetres stored as metres)
MAX_LENGTH_M = 10.0            # m: longer robots, camera offsets or plates farther away are a units error
MAX_PROBLEMS = 30              # problems listed in one error message
MAX_FORCE_N = 1000.0           # N: a tip force beyond this on a soft robot is a units or sensor error
_TIP_CAPS = ["flat", "round"]
_ROBOT_KEYS = ("length", "radius", "youngs_modulus", "poisson_ratio", "density", "tendon_offset", "n_tendons",
               "gravity")

_NUMBER = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3}
_MAT3 = {"type": "array", "items": _VEC3, "minItems": 3, "maxItems": 3}
_ROBOT = {"type": "object", "required": ["length", "radius", "youngs_modulus"],
          "properties": {"length": _NUMBER, "radius": _NUMBER, "youngs_modulus": _NUMBER, "poisson_ratio": _NUMBER,
                         "density": _NUMBER, "tendon_offset": _NUMBER, "n_tendons": {"type": "integer"},
                         "gravity": _VEC3},
          "additionalProperties": False}
#: JSON schema of calibration.json (structure and types; the geometry is checked in code)
CALIBRATION_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "calibration.json of a recorded softforce dataset",
    "type": "object",
    "required": ["K", "R_CB", "t_CB", "robot"],
    "properties": {
        "K": _MAT3, "R_CB": _MAT3, "t_CB": _VEC3, "robot": _ROBOT, "true_robot": _ROBOT,
        "plane": {"type": "object", "required": ["point", "normal", "friction"],
                  "properties": {"point": _VEC3, "normal": _VEC3, "friction": _NUMBER},
                  "additionalProperties": False},
        "pwm_max": {"type": ["number", "null"]},
        "tip_cap": {"enum": _TIP_CAPS},
        "pwm_hold": {"enum": ["linear", "previous", "current"]},
        "depth_kind": {"enum": ["metric", "relative_inverse"]},
        "mask_label": {"oneOf": [{"type": "integer", "minimum": 0, "maximum": 65535},
                                 {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255},
                                  "minItems": 3, "maxItems": 3}]},
        "notes": {},
    },
}
_SPLIT_SCHEMA = {
    "type": "object", "required": ["train", "test"],
    "additionalProperties": {"type": "array", "items": {"type": "string"}},
}


# --------------------------------------------------------------------------- collected problems
class Problems:
    """Problems found so far, each 'file: field: what' (paths relative to the dataset root).

    The same message about several files (a problem of every frame) is reported once, with its count."""

    def __init__(self, root: Path, kind: str = "recorded"):
        self.root = root
        self.kind = kind
        self.groups: dict[str, list[str]] = {}       # message -> files, in the order found
        self.n = 0

    def add(self, path, message: str) -> None:
        try:
            rel = Path(path).relative_to(self.root)
        except ValueError:
            rel = Path(path)
        self.groups.setdefault(message, []).append(str(rel))
        self.n += 1

    def __len__(self) -> int:
        """The number of problems found (each file counted)."""
        return self.n

    @property
    def distinct(self) -> int:
        """The number of distinct problems (one message about many files counts once)."""
        return len(self.groups)

    @property
    def items(self) -> list[str]:
        """The problems as lines: 'file: message', or 'file (and N more alike: ...): message'."""
        out = []
        for message, files in self.groups.items():
            if len(files) == 1:
                out.append(f"{files[0]}: {message}")
                continue
            seqs = {f.split("/")[1] for f in files if f.startswith("sequences/") and f.count("/") >= 2}
            where = f", in {len(seqs)} sequences" if len(seqs) > 1 else ""
            out.append(f"{files[0]} (and {len(files) - 1} more alike: {len(files)} in all{where}): {message}")
        return out

    def raise_if_any(self) -> None:
        if not self.groups:
            return
        items = self.items
        shown = items[:MAX_PROBLEMS]
        more = f"\n  ... and {len(items) - MAX_PROBLEMS} more" if len(items) > MAX_PROBLEMS else ""
        raise DatasetError(f"{self.root}: {self.kind} dataset refused, {len(items)} problem"
                           f"{'s' if len(items) > 1 else ''}:\n  - " + "\n  - ".join(shown) + more)


# --------------------------------------------------------------------------- results
@dataclass
class RecordedSequenceInfo:
    """What validation learned about one sequences/<name>/ folder (kept frames only)."""

    folder: Path
    frames: list            # 6-digit frame names of the kept rows, in row order
    arrays: dict            # time, pwm, force, contact [, tension] over the kept rows
    rows: np.ndarray        # indices of the kept rows among all rows of frames.csv (for centreline.npy)
    excluded: list          # frame names marked exclude = 1
    depth: str | None       # "npy" | "png" | None per sequence (all frames alike)
    depth_ext: dict = field(default_factory=dict)   # frame -> ".npy" / ".png"
    mask: bool = False
    centreline: bool = False


@dataclass
class RecordedInfo:
    """Validated calibration (as loaded, normalised) plus the sequences and the image size."""

    calibration: dict
    sequences: dict          # name -> RecordedSequenceInfo
    width: int
    height: int
    split: dict


# --------------------------------------------------------------------------- file headers
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_KIND = {0: "grayscale", 2: "RGB", 3: "palette", 4: "grayscale+alpha", 6: "RGBA"}


def png_header(path: Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's IHDR; ValueError if not a complete PNG.

    Reads 33 bytes and the last 12: a truncated file lacks its closing IEND chunk.
    """
    with open(path, "rb") as f:
        head = f.read(33)
        if len(head) < 33 or head[:8] != _PNG_SIG or head[12:16] != b"IHDR":
            raise ValueError("not a PNG file")
        w, h = struct.unpack(">II", head[16:24])
        bit_depth, colour = head[24], head[25]
        f.seek(0, os.SEEK_END)
        if f.tell() < 45:
            raise ValueError("truncated PNG file")
        f.seek(-12, os.SEEK_END)
        if f.read(12)[4:8] != b"IEND":
            raise ValueError("truncated PNG file (no IEND chunk at its end)")
    return w, h, bit_depth, colour


def npy_header(path: Path) -> tuple[tuple, np.dtype]:
    """(shape, dtype) from a .npy header; ValueError if not a .npy file, object dtype or truncated."""
    from numpy.lib import format as npf
    with open(path, "rb") as f:
        try:
            version = npf.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = npf.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, _, dtype = npf.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy version {version}")
        except ValueError as e:
            raise ValueError(f"not a readable .npy file ({e})") from None
        if dtype.hasobject:
            raise ValueError("holds Python objects, not numbers")
        offset = f.tell()
        f.seek(0, os.SEEK_END)
        size = f.tell()
    need = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if size < need:
        raise ValueError(f"truncated .npy file ({size} bytes, its header needs {need})")
    return tuple(shape), dtype


def read_depth_npy(path: Path) -> np.ndarray:
    """A float depth .npy (allow_pickle off); DatasetError naming the file otherwise."""
    try:
        d = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DatasetError(f"{path}: corrupt depth file ({e})") from None
    if d.dtype.kind != "f":
        raise DatasetError(f"{path}: depth .npy holds {d.dtype}, not float metres (integer depth is raw sensor "
                           "units such as millimetres: store float32 metres, or a 16-bit millimetre PNG)")
    if d.ndim != 2:
        raise DatasetError(f"{path}: depth must be one (H, W) image, got shape {d.shape}")
    return d.astype(np.float32, copy=False)


def check_depth_units(path: Path, depth_m: np.ndarray) -> str | None:
    """A problem text if a depth image (already in metres) cannot be metric z-depth of a lab rig."""
    vals = depth_m[np.isfinite(depth_m) & (depth_m > 0)]
    if vals.size == 0:
        return "no finite positive depth value in the whole image"
    med = float(np.median(vals))
    if med > MAX_DEPTH_M:
        return (f"depth median {med:.4g} m is more than {MAX_DEPTH_M:g} m: depth must be float metres "
                "(millimetres stored as metres? divide by 1000)")
    return None


# --------------------------------------------------------------------------- calibration
def _walk_numbers(obj, path=""):
    if isinstance(obj, bool):
        return
    if isinstance(obj, (int, float)):
        yield path, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _walk_numbers(v, f"{path}.{k}" if path else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _walk_numbers(v, f"{path}[{i}]")


def _schema_errors(obj, schema) -> list[str]:
    import jsonschema
    out, required = [], {}
    validator = jsonschema.Draft202012Validator(schema)
    for e in sorted(validator.iter_errors(obj), key=lambda e: [str(p) for p in e.absolute_path]):
        where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in e.absolute_path).lstrip(".")
        msg = e.message
        if e.validator == "required":
            required.setdefault(where, []).append(re.sub(r"^'(.*)' is a required property$", r"\1", msg))
            continue
        if e.validator == "additionalProperties":
            allowed = sorted(e.schema.get("properties", {}))
            msg += f" (allowed: {', '.join(allowed)})"
        out.append(f"{where or 'top level'}: {msg}")
    return [f"{where or 'top level'}: missing keys {keys}" for where, keys in required.items()] + out


def _robot_problems(robot: dict, key: str) -> list[str]:
    from cosserat import TendonRobot
    out = []
    try:
        r = TendonRobot(**{k: (tuple(v) if k == "gravity" else v) for k, v in robot.items()})
    except (TypeError, ValueError) as e:
        return [f"{key}: {e}"]
    if r.length > MAX_LENGTH_M:
        out.append(f"{key}.length is {r.length:g} m: lengths are metres (millimetres? divide by 1000)")
    if r.radius >= r.length:
        out.append(f"{key}.radius ({r.radius:g} m) is not smaller than its length ({r.length:g} m)")
    return out


def check_calibration(calib: dict, path: Path, problems: Problems) -> bool:
    """Schema and geometry of calibration.json (normalises the plane normal and R_CB in place).

    Returns True when its structure is usable for checking the rest of the folder (geometry problems are
    recorded in ``problems`` either way)."""
    errors = _schema_errors(calib, CALIBRATION_SCHEMA)
    known = sorted(CALIBRATION_SCHEMA["properties"])
    extra = [k for k in calib if k not in CALIBRATION_SCHEMA["properties"]]
    for k in extra:             # a misspelt key must not silently switch a feature off
        close = [c for c in known if c.lower() == str(k).lower()] or \
            difflib.get_close_matches(str(k), known, n=1, cutoff=0.7)
        if close:
            errors.append(f"top level: unknown key {k!r}: did you mean {close[0]!r}? "
                          f"(known keys: {', '.join(known)})")
    for e in errors:
        problems.add(path, e)
    if errors:
        return False
    others = list(extra)                  # none of them close to a known key (else refused above)
    if others:
        warnings.warn(f"{path}: keys {others} are not part of the recorded-dataset layout and are ignored",
                      stacklevel=4)
    bad = [p for p, v in _walk_numbers({k: v for k, v in calib.items() if k != "notes"}) if not math.isfinite(v)]
    for p in bad:
        problems.add(path, f"{p}: must be a finite number, got {calib_value(calib, p)}")
    if bad:
        return False
    K = np.asarray(calib["K"], float)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        problems.add(path, f"K: focal lengths must be positive pixels, got fx = {K[0, 0]:g}, fy = {K[1, 1]:g}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-9) or abs(K[1, 0]) > 1e-9:
        problems.add(path, f"K: must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    R = np.asarray(calib["R_CB"], float)
    dev = float(np.max(np.abs(R @ R.T - np.eye(3))))
    det = float(np.linalg.det(R))
    if dev > 1e-3:
        problems.add(path, f"R_CB: not a rotation matrix (max |R R^T - I| = {dev:.3g}, det = {det:.4g})")
    elif det < 0:
        problems.add(path, f"R_CB: det = {det:.4g}: a reflection, not a rotation (det must be +1)")
    else:
        U, _, Vt = np.linalg.svd(R)                     # the nearest rotation: removes JSON rounding
        calib["R_CB"] = (U @ Vt).tolist()
    t = np.asarray(calib["t_CB"], float)
    if t[2] <= 0:
        problems.add(path, f"t_CB: the base (t_CB = {t.tolist()} m in the camera frame) must lie in front of the "
                           "camera (z > 0)")
    if np.linalg.norm(t) > MAX_LENGTH_M:
        problems.add(path, f"t_CB: {np.linalg.norm(t):.4g} m from the camera: lengths are metres "
                           "(millimetres? divide by 1000)")
    for key in ("robot", "true_robot"):
        if key in calib:
            for e in _robot_problems(calib[key], key):
                problems.add(path, e)
    if "true_robot" in calib and int(calib["true_robot"].get("n_tendons", 4)) != int(calib["robot"].get(
            "n_tendons", 4)):
        problems.add(path, "true_robot.n_tendons differs from robot.n_tendons (the same rig has the same tendons)")
    if "plane" in calib:
        pl = calib["plane"]
        p, n = np.asarray(pl["point"], float), np.asarray(pl["normal"], float)
        nn = float(np.linalg.norm(n))
        if nn < 1e-9:
            problems.add(path, f"plane.normal: {n.tolist()} cannot be normalised (zero vector)")
        else:
            n = n / nn
            pl["normal"] = n.tolist()
            if float(n @ -p) <= 0:
                problems.add(path, f"plane.normal {n.round(4).tolist()} points away from the robot: the base lies "
                                   "behind the plate (the normal points from the plate towards the robot; flip it?)")
        if np.linalg.norm(p) > MAX_LENGTH_M:
            problems.add(path, f"plane.point is {np.linalg.norm(p):.4g} m from the base: lengths are metres")
        if pl["friction"] < 0:
            problems.add(path, f"plane.friction must be a Coulomb coefficient >= 0, got {pl['friction']!r}")
    pwm_max = calib.get("pwm_max")
    if pwm_max is not None and pwm_max <= 0:
        problems.add(path, f"pwm_max must be > 0 (the PWM full scale), got {pwm_max!r}")
    return True


def calib_value(calib, dotted: str):
    obj = calib
    for part in re.findall(r"[^.\[\]]+", dotted):
        obj = obj[int(part)] if isinstance(obj, list) else obj[part]
    return obj


def check_principal_point(calib: dict, width: int, height: int, path: Path, problems: Problems) -> None:
    K = np.asarray(calib["K"], float)
    cx, cy = K[0, 2], K[1, 2]
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        problems.add(path, f"K: principal point ({cx:g}, {cy:g}) px lies outside the {width}x{height} images "
                           "(intrinsics of another resolution?)")


# --------------------------------------------------------------------------- frames.csv
def _read_table(path: Path, problems: Problems):
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        problems.add(path, "file not found (every sequence folder needs a frames.csv)")
        return None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        problems.add(path, f"unreadable ({e})")
        return None
    numbered = [(i + 1, r) for i, r in enumerate(rows) if r and any(c.strip() for c in r)]
    if len(numbered) < 2:
        problems.add(path, "needs a header row and at least one frame")
        return None
    header = [c.strip() for c in numbered[0][1]]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        problems.add(path, f"header: duplicate columns {dup}")
        return None
    data, bad = [], 0
    for line, r in numbered[1:]:
        if len(r) != len(header):
            problems.add(path, f"line {line}: {len(r)} values, the header has {len(header)} columns")
            bad += 1
            continue
        vals = []
        for h, c in zip(header, r):
            try:
                vals.append(float(c))
            except ValueError:
                problems.add(path, f"line {line}: column {h!r}: {c.strip()!r} is not a number")
                bad += 1
                vals.append(np.nan)
        data.append((line, vals))
        if bad > MAX_PROBLEMS:
            break
    if bad:
        return None
    return header, [ln for ln, _ in data], np.array([v for _, v in data], dtype=float)


def check_frames(folder: Path, n_tendons: int, problems: Problems,
                 pwm_max: float | None = None) -> RecordedSequenceInfo | None:
    """frames.csv of one sequence -> its info over the kept rows (None if it cannot be used); PWM must lie in
    0 … ``pwm_max`` (when given; else >= 0) and forces within MAX_FORCE_N."""
    path = folder / "frames.csv"
    table = _read_table(path, problems)
    if table is None:
        return None
    header, lines, data = table
    col = {h: i for i, h in enumerate(header)}
    n0 = len(problems)
    need = ["frame", "time"] + [f"pwm_{i}" for i in range(n_tendons)] + ["fx", "fy", "fz"]
    missing = [c for c in need if c not in col]
    pwm_cols = sorted((c for c in header if re.fullmatch(r"pwm_\d+", c)), key=lambda c: int(c[4:]))
    if len(pwm_cols) != n_tendons or missing and any(c.startswith("pwm_") for c in missing):
        problems.add(path, f"has {len(pwm_cols)} PWM columns {pwm_cols} but calibration.json robot.n_tendons is "
                           f"{n_tendons} (one pwm_i column per tendon, i = 0 … {n_tendons - 1})")
    elif missing:
        problems.add(path, f"missing columns {missing}")
    tension_cols = [c for c in header if re.fullmatch(r"tension_\d+", c)]
    want_t = [f"tension_{i}" for i in range(n_tendons)]
    if tension_cols and sorted(tension_cols) != sorted(want_t):
        problems.add(path, f"tension columns {tension_cols} do not match the {n_tendons} tendons ({want_t})")
    if len(problems) > n0:
        return None

    def where(k: int) -> str:
        f = data[k, col["frame"]]
        name = f"{int(f):06d}" if np.isfinite(f) and float(f).is_integer() and 0 <= f <= 999999 else repr(float(f))
        return f"line {lines[k]} (frame {name})"

    for c in ("exclude", "contact"):
        if c in col:
            v = data[:, col[c]]
            for k in np.flatnonzero(~np.isin(v, (0.0, 1.0)))[:5]:
                problems.add(path, f"{where(k)}: {c} must be 0 or 1, got {float(v[k])!r}")
    if len(problems) > n0:
        return None
    keep = np.ones(len(data), bool) if "exclude" not in col else data[:, col["exclude"]] == 0.0
    frame = data[:, col["frame"]]
    with np.errstate(invalid="ignore"):
        integral = np.isfinite(frame) & (np.mod(frame, 1.0) == 0) & (frame >= 0) & (frame <= 999999)
    for k in np.flatnonzero(~integral)[:5]:
        problems.add(path, f"line {lines[k]}: frame must be an integer 0 … 999999 (it names rgb/%06d.png), "
                           f"got {float(frame[k])!r}")
    if len(problems) > n0:
        return None
    values, first = np.unique(frame, return_index=True)
    for v in values[np.bincount(np.searchsorted(values, frame)) > 1][:5]:
        ks = np.flatnonzero(frame == v)
        problems.add(path, f"frame {int(v):06d} appears {len(ks)} times (lines {[lines[k] for k in ks]}): "
                           "frame numbers must be unique")
    used = [c for c in header if c in need or c in want_t or c == "contact"]
    for k in np.flatnonzero(keep):
        bad = [c for c in used if not np.isfinite(data[k, col[c]])]
        if bad:
            problems.add(path, f"{where(k)}: {', '.join(bad)} {'is' if len(bad) == 1 else 'are'} not finite "
                               f"({', '.join(repr(float(data[k, col[c]])) for c in bad)}); fix it or drop the frame with "
                               "a column 'exclude' = 1")
        if len(problems) - n0 > MAX_PROBLEMS:
            return None
    if len(problems) > n0:
        return None
    if not keep.any():
        problems.add(path, "every frame is excluded: nothing left")
        return None
    t = data[keep, col["time"]]
    kept_idx = np.flatnonzero(keep)
    for j in np.flatnonzero(np.diff(t) <= 0)[:5]:
        a, b = kept_idx[j], kept_idx[j + 1]
        problems.add(path, f"{where(b)}: time {float(t[j + 1])!r} s does not increase after {where(a)} at "
                           f"{float(t[j])!r} s "
                           "(time must increase strictly, row by row)")
    if want_t[0] in col:
        tens = data[np.ix_(kept_idx, [col[c] for c in want_t])]
        for k in np.flatnonzero(np.any(tens < 0, axis=1))[:5]:
            problems.add(path, f"{where(kept_idx[k])}: tensions must be >= 0 N (tendons cannot push), got "
                               f"{tens[k].tolist()}")
    _check_ranges(data, col, kept_idx, n_tendons, pwm_max, where, path, problems)
    if len(problems) > n0:
        return None
    arrays = {"time": t.copy(),
              "pwm": data[np.ix_(kept_idx, [col[f"pwm_{i}"] for i in range(n_tendons)])],
              "force": data[np.ix_(kept_idx, [col["fx"], col["fy"], col["fz"]])]}
    if want_t[0] in col:
        arrays["tension"] = data[np.ix_(kept_idx, [col[c] for c in want_t])]
    if "contact" in col:
        arrays["contact"] = data[kept_idx, col["contact"]] > 0.5
    else:
        arrays["contact"] = np.linalg.norm(arrays["force"], axis=1) > CONTACT_THRESHOLD
    names = [f"{int(v):06d}" for v in frame]
    return RecordedSequenceInfo(folder=folder, frames=[names[k] for k in kept_idx], arrays=arrays, rows=kept_idx,
                                excluded=[names[k] for k in np.flatnonzero(~keep)], depth=None)


def _check_ranges(data, col, kept, n_tendons, pwm_max, where, path, problems) -> None:
    """Physical ranges of the kept rows: PWM in 0 … pwm_max (>= 0 without one), |force| components <= MAX_FORCE_N."""
    ok = isinstance(pwm_max, (int, float)) and not isinstance(pwm_max, bool) and np.isfinite(pwm_max) and pwm_max > 0
    hi = float(pwm_max) if ok else np.inf            # an invalid pwm_max is reported by check_calibration
    for c, lo, top, what in ([(f"pwm_{i}", 0.0, hi, f"PWM must lie in 0 … {hi:g} (pwm_max)" if np.isfinite(hi)
                               else "PWM must be >= 0") for i in range(n_tendons)]
                             + [(c, -MAX_FORCE_N, MAX_FORCE_N, f"forces must lie within ±{MAX_FORCE_N:g} N")
                                for c in ("fx", "fy", "fz")]):
        v = data[kept, col[c]]
        bad = np.flatnonzero((v < lo) | (v > top))
        if bad.size:
            more = f" ({bad.size - 1} more rows like it)" if bad.size > 1 else ""
            problems.add(path, f"{where(kept[bad[0]])}, column {c}: {what}, got {float(v[bad[0]])!r}{more}")


# --------------------------------------------------------------------------- images
class _Sizes:
    """The image size all files must share (the first file read sets it)."""

    def __init__(self):
        self.size = None
        self.first = None

    def check(self, path: Path, w: int, h: int, problems: Problems) -> bool:
        if w < 1 or h < 1 or w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE:
            problems.add(path, f"image of {w}x{h} pixels (at most {MAX_IMAGE_SIDE} per side, at least 1)")
            return False
        if self.size is None:
            self.size, self.first = (w, h), path
            return True
        if (w, h) != self.size:
            problems.add(path, f"{w}x{h} pixels, but {self.first.relative_to(problems.root)} is "
                               f"{self.size[0]}x{self.size[1]} (rgb, depth and mask of every frame share one size)")
            return False
        return True


def _check_png(path: Path, kind: str, sizes: _Sizes, problems: Problems, full: bool,
               depth_kind: str = "metric", mask_label=None) -> bool:
    try:
        w, h, bits, colour = png_header(path)
    except FileNotFoundError:
        problems.add(path, f"missing {kind} image")
        return False
    except (OSError, ValueError) as e:
        problems.add(path, f"{kind} image: {e}")
        return False
    mask_ok = (colour in (2, 3, 6) if isinstance(mask_label, list) else
               bits in (1, 8, 16) and colour in (0, 3) if mask_label is not None else
               bits in (1, 8) and colour in (0, 2, 3, 4, 6))
    ok = {"rgb": bits == 8 and colour in (2, 6), "mask": mask_ok, "depth": colour == 0 and (
        bits == 16 if depth_kind == "metric" else bits in (8, 16))}[kind]
    if not ok:
        what = f"{bits}-bit {_PNG_KIND.get(colour, f'colour type {colour}')}"
        if kind == "depth" and depth_kind == "metric" and bits == 8 and colour == 0:
            problems.add(path, f"depth image is {what}: 8 bits cannot hold millimetres, this is relative depth "
                               f"(not 16-bit grayscale millimetres): {encoding_checks.hint('relative_inverse')}")
            return False
        want = {"rgb": "8-bit RGB", "mask": ("a colour image (mask_label is [R, G, B])" if isinstance(
            mask_label, list) else "a grayscale or palette label image (mask_label is an integer)"
            if mask_label is not None else "8-bit (or 1-bit) grayscale"),
                "depth": "16-bit grayscale millimetres" if depth_kind == "metric" else
                "8- or 16-bit grayscale relative depth"}
        problems.add(path, f"{kind} image is {what}, not {want[kind]}")
        return False
    if not sizes.check(path, w, h, problems):
        return False
    if full:
        import cv2
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None or img.shape[:2] != (h, w):
            problems.add(path, f"{kind} image does not decode (corrupt PNG data)")
            return False
    return True


def _depth_header(path: Path, problems: Problems, sizes: _Sizes, depth_kind: str, full: bool) -> bool:
    """Header checks of one depth file of the declared kind; False if it is unusable."""
    if path.suffix == ".png":
        return _check_png(path, "depth", sizes, problems, full, depth_kind)
    try:
        shape, dtype = npy_header(path)
    except (OSError, ValueError) as e:
        problems.add(path, f"depth: {e}")
        return False
    if dtype.kind != "f":
        problems.add(path, f"depth .npy holds {dtype} values, not float" + (
            " metres: integer depth is raw sensor units (millimetres?): store float32 metres, or 16-bit "
            "millimetre PNGs" if depth_kind == "metric" else ": store relative depth as float32 or as a PNG"))
        return False
    if len(shape) != 2:
        problems.add(path, f"depth must be one (H, W) image, got shape {shape}")
        return False
    return sizes.check(path, shape[1], shape[0], problems)


def check_images(info: RecordedSequenceInfo, sizes: _Sizes, problems: Problems, full: bool,
                 calib: dict | None = None) -> None:
    """Every kept frame's rgb/depth/mask files (headers, or full decodes with ``full``); fills info.depth/mask.

    The depth of the first, middle and last frames (every frame with ``full``) is read and must fit the
    calibration's ``depth_kind``; masks must fit its ``mask_label``."""
    calib = calib or {}
    depth_kind, mask_label = calib.get("depth_kind", "metric"), calib.get("mask_label")
    folder = info.folder
    n0 = problems.distinct
    for f in info.frames:
        _check_png(folder / "rgb" / f"{f}.png", "rgb", sizes, problems, full)
        if problems.distinct - n0 > MAX_PROBLEMS:
            return
    # depth: all frames or none, one of .npy / .png per frame
    have = {}
    for f in info.frames:
        exts = [e for e in (".npy", ".png") if (folder / "depth" / f"{f}{e}").is_file()]
        if len(exts) == 2:
            problems.add(folder / "depth" / f"{f}.npy", "a frame has both depth/<frame>.npy and "
                                                        "depth/<frame>.png: keep one")
        if exts:
            have[f] = exts[0]
    if have and len(have) < len(info.frames):
        missing = [f for f in info.frames if f not in have]
        problems.add(folder / "depth", f"depth is missing for {len(missing)} of {len(info.frames)} frames "
                                       f"(e.g. frame {missing[0]}: neither {missing[0]}.npy nor {missing[0]}.png); "
                                       "give depth for every frame or for none")
    elif have:
        info.depth, info.depth_ext = "files", have
        n1 = len(problems)
        for f, ext in have.items():
            _depth_header(folder / "depth" / f"{f}{ext}", problems, sizes, depth_kind, full)
            if problems.distinct - n0 > MAX_PROBLEMS:
                return
        if len(problems) == n1:                   # values: the kind fits, and metric depth is metres
            picks = info.frames if full else sorted({info.frames[0], info.frames[len(info.frames) // 2],
                                                     info.frames[-1]})
            for f in picks:
                if not _depth_values(folder / "depth" / f"{f}{have[f]}", problems, calib, depth_kind):
                    break
    masks = [f for f in info.frames if (folder / "mask" / f"{f}.png").is_file()]
    if masks and len(masks) < len(info.frames):
        missing = [f for f in info.frames if f not in set(masks)]
        problems.add(folder / "mask", f"mask is missing for {len(missing)} of {len(info.frames)} frames "
                                      f"(e.g. mask/{missing[0]}.png); give a mask for every frame or for none")
    elif masks:
        info.mask = True
        n1 = len(problems)
        for f in masks:
            _check_png(folder / "mask" / f"{f}.png", "mask", sizes, problems, full, mask_label=mask_label)
            if problems.distinct - n0 > MAX_PROBLEMS:
                return
        if len(problems) == n1:
            _mask_values(folder, masks if full else sorted({masks[0], masks[len(masks) // 2], masks[-1]}),
                         problems, mask_label)


def _mask_values(folder: Path, frames: list, problems: Problems, mask_label) -> None:
    """Segment images of a few frames: their values fit mask_label (a label is found at least once)."""
    from .encodings import read_mask
    imgs = []
    for f in frames:
        path = folder / "mask" / f"{f}.png"
        try:
            img = read_mask(path, mask_label)
            if mask_label is None:
                rgb = read_mask(path, [0, 0, 0])
                if np.any(rgb.max(axis=-1) != rgb.min(axis=-1)):
                    colours = np.unique(rgb.reshape(-1, 3), axis=0)[:4].tolist()
                    problems.add(path, f"mask is a colour segment image (colours {colours} ...): declare the "
                                       'rod\'s colour as "mask_label": [R, G, B] in calibration.json')
                    return
        except OSError as e:
            problems.add(path, f"mask image does not decode ({e})")
            return
        why = encoding_checks.mask_problem(img, mask_label)
        if why:
            problems.add(path, why)
            return
        imgs.append(img)
    if mask_label is not None and imgs and not encoding_checks.label_found(imgs, mask_label):
        vals = np.unique(imgs[0].reshape(-1, imgs[0].shape[-1]) if imgs[0].ndim == 3 else imgs[0], axis=0)
        problems.add(folder / "mask", f"no pixel of frames {frames} carries mask_label {mask_label} "
                                      f"(values found: {vals[:8].tolist()})")


def _depth_values(path: Path, problems: Problems, calib: dict | None = None, depth_kind: str = "metric") -> bool:
    """One depth image's values fit the declared kind (and metric depth is metres); False after a problem."""
    bits = None
    try:
        if path.suffix == ".npy":
            raw = d = read_depth_npy(path)
        else:
            import cv2
            raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if raw is None:
                raise DatasetError(f"{path}: depth PNG does not decode (corrupt)")
            bits = 8 * raw.dtype.itemsize
            d = raw.astype(np.float32) / 1000.0
            d[raw == 0] = np.nan
    except DatasetError as e:
        problems.add(path, str(e).split(": ", 1)[-1])
        return False
    fits, why = encoding_checks.depth_kind_evidence(raw, calib, bits) if calib else (None, "")
    if depth_kind == "metric" and fits == "relative_inverse":
        problems.add(path.parent, f"depth is not metric z-depth: {why}: {encoding_checks.hint(fits)}")
        return False
    if depth_kind == "relative_inverse":
        if fits == "metric":
            problems.add(path.parent, f"depth is not relative inverse depth (larger = nearer): {why}: it looks "
                                      f"like metric z-depth: {encoding_checks.hint(fits)}")
            return False
        if not np.isfinite(raw).any() or np.ptp(raw[np.isfinite(raw)]) == 0:
            problems.add(path, "relative depth is constant (or not finite) over the whole image")
            return False
        return True
    why = check_depth_units(path, d)
    if why:
        problems.add(path, why)
        return False
    return True


def check_centreline(info: RecordedSequenceInfo, n_rows: int, problems: Problems) -> None:
    path = info.folder / "centreline.npy"
    if not path.exists():
        return
    try:
        shape, dtype = npy_header(path)
        c = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        problems.add(path, f"centreline: {e}")
        return
    if dtype.kind != "f" or len(shape) != 3 or shape[0] != n_rows or shape[1] < 2 or shape[2] != 3:
        problems.add(path, f"centreline must be float (T={n_rows}, K>=2, 3) (one entry per row of frames.csv), "
                           f"got {dtype} {shape}")
        return
    bad = np.flatnonzero(~np.all(np.isfinite(c), axis=(1, 2)))
    if bad.size:
        problems.add(path, f"centreline of row(s) {bad[:5].tolist()} is not finite")
        return
    info.centreline = True


# --------------------------------------------------------------------------- split
def validate_split(split, names: list, path, problems: Problems | None = None) -> dict:
    """A split {part: [names]} checked: train and test present, lists of known names, no duplicate, no overlap."""
    own = problems is None
    if own:                           # called on its own: a testbed's meta.json (a recorded one passes its problems)
        problems = Problems(Path(path).parent, "testbed" if Path(path).name == "meta.json" else "recorded")
    errors = _schema_errors(split, _SPLIT_SCHEMA)
    for e in errors:
        problems.add(path, e)
    if not errors:
        known = set(names)
        seen: dict = {}
        for part, items in split.items():
            dup = sorted({n for n in items if items.count(n) > 1})
            if dup:
                problems.add(path, f"{part}: lists {dup[:5]} more than once")
            unknown = [n for n in items if n not in known]
            if unknown:
                problems.add(path, f"{part}: names sequences that do not exist: {unknown[:5]}")
            for n in dict.fromkeys(items):
                seen.setdefault(n, []).append(part)
        both = {n: parts for n, parts in seen.items() if len(parts) > 1}
        if both:
            ex = ", ".join(f"{n} ({' and '.join(p)})" for n, p in list(both.items())[:5])
            problems.add(path, f"{len(both)} sequence(s) in more than one part, e.g. {ex}: test data would leak "
                               "into training")
    if own:
        problems.raise_if_any()
    return split


def validate_testbed_meta(meta: dict, path: Path) -> None:
    """The rig description in a testbed meta.json (camera, robot, plane, pwm_max, tip_cap) checked like a
    calibration.json; DatasetError listing the problems."""
    problems = Problems(Path(path).parent, "testbed")
    cam = meta.get("camera") if isinstance(meta.get("camera"), dict) else {}
    calib = {k: cam[k] for k in ("K", "R_CB", "t_CB") if k in cam}
    for k in ("robot", "true_robot", "plane", "pwm_max", "tip_cap"):
        if k in meta:
            calib[k] = meta[k]
    for k in ("robot", "true_robot"):
        if isinstance(calib.get(k), dict):
            calib[k] = dict(calib[k])
    if isinstance(calib.get("plane"), dict):
        calib["plane"] = dict(calib["plane"])
    if "pwm_max" not in calib:
        problems.add(path, "missing key 'pwm_max'")
    if check_calibration(calib, Path(path), problems):
        w, h = cam.get("width"), cam.get("height")
        if not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_IMAGE_SIDE for v in (w, h)):
            problems.add(path, f"camera width/height must be pixel counts 1 … {MAX_IMAGE_SIDE}, got {w!r}, {h!r}")
        else:
            check_principal_point(calib, w, h, Path(path), problems)
    problems.raise_if_any()
    cam.update({k: calib[k] for k in ("R_CB",) if k in calib})
    if "plane" in calib and isinstance(meta.get("plane"), dict):
        meta["plane"]["normal"] = calib["plane"]["normal"]


# --------------------------------------------------------------------------- the pass
def _read_json(path: Path, problems: Problems):
    try:
        text = path.read_text()
    except FileNotFoundError:
        problems.add(path, "file not found")
        return None
    except (OSError, UnicodeDecodeError) as e:
        problems.add(path, f"unreadable ({e})")
        return None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        problems.add(path, f"corrupt or truncated JSON ({e})")
        return None
    if not isinstance(obj, dict):
        problems.add(path, f"expected a JSON object, got {type(obj).__name__}")
        return None
    return obj


def validate_recorded(root, images: bool | str = True) -> RecordedInfo:
    """Validate a recorded dataset folder (module docstring) -> RecordedInfo; DatasetError listing every problem.

    ``images``: True checks every image file's header and the depth values of 3 frames per sequence; "full"
    decodes every file; False skips the image files (the CSV, JSON and split checks always run).
    """
    root = Path(root)
    problems = Problems(root)
    full = images == "full"
    calib_path = root / "calibration.json"
    calib = _read_json(calib_path, problems)
    ok = calib is not None and check_calibration(calib, calib_path, problems)
    seq_root = root / "sequences"
    names = sorted(p.name for p in seq_root.iterdir() if p.is_dir()) if seq_root.is_dir() else []
    if not names:
        problems.add(seq_root, "no sequence folders")
    if not ok:
        problems.raise_if_any()
    n_tendons = int(calib["robot"].get("n_tendons", 4))
    if n_tendons < 1:
        problems.raise_if_any()
    sizes = _Sizes()
    seqs = {}
    for name in names:
        info = check_frames(seq_root / name, n_tendons, problems, calib.get("pwm_max"))
        if info is None:
            continue
        n_rows = len(info.frames) + len(info.excluded)
        if images:
            check_images(info, sizes, problems, full, calib)
        else:
            info.depth = "files" if any((info.folder / "depth").glob(f"{info.frames[0]}.*")) else None
            info.depth_ext = {f: (".npy" if (info.folder / "depth" / f"{f}.npy").exists() else ".png")
                              for f in info.frames} if info.depth else {}
            info.mask = (info.folder / "mask" / f"{info.frames[0]}.png").exists()
        check_centreline(info, n_rows, problems)
        seqs[name] = info
        if problems.distinct > 3 * MAX_PROBLEMS:
            break
    if sizes.size is None and seqs:
        first = seqs[names[0]] if names[0] in seqs else next(iter(seqs.values()))
        try:
            w, h, *_ = png_header(first.folder / "rgb" / f"{first.frames[0]}.png")
            sizes.size = (w, h)
        except (OSError, ValueError) as e:
            problems.add(first.folder / "rgb" / f"{first.frames[0]}.png", f"rgb image: {e}")
    if sizes.size is not None:
        check_principal_point(calib, *sizes.size, calib_path, problems)
    pwm_max = calib.get("pwm_max")
    if pwm_max is None and seqs and len(seqs) == len(names):
        pwm_max = float(max(np.abs(s.arrays["pwm"]).max() for s in seqs.values()))
        if not pwm_max > 0:
            problems.add(calib_path, "pwm_max is not given and every PWM value in frames.csv is 0: the PWM full "
                                     "scale cannot be derived (add \"pwm_max\")")
        calib["pwm_max"] = pwm_max
    split_path = root / "split.json"
    if split_path.exists():
        split = _read_json(split_path, problems)
        if split is not None:
            validate_split(split, names, split_path, problems)
    else:
        split = default_split(names)
    problems.raise_if_any()
    excluded = {n: s.excluded for n, s in seqs.items() if s.excluded}
    if excluded:
        total = sum(len(v) for v in excluded.values())
        warnings.warn(f"{root}: {total} frame(s) excluded by frames.csv column 'exclude' in {len(excluded)} "
                      f"sequence(s) (see meta['excluded_frames'])", stacklevel=3)
    return RecordedInfo(calibration=calib, sequences=seqs, width=sizes.size[0], height=sizes.size[1],
                        split={"train": list(split["train"]), "test": list(split["test"]),
                               **{k: list(v) for k, v in split.items() if k not in ("train", "test")}})


def validate_testbed(root, level: bool | str = True) -> dict:
    """Validate a testbed HDF5 folder -> its meta dict (JSON values); DatasetError naming file and field.

    Checks meta.json (format, sequence names, the rig via :func:`validate_testbed_meta`, the split) and that
    every sequence file exists; ``level`` True also checks each file's SHA-256 against meta.json, "full"
    reads every array (Fletcher-32 checksums, shapes), False opens each file's header only.
    """
    root = Path(root)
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
    if meta.get("complete", True) is not True:
        raise DatasetError(f"{root / 'meta.json'}: incomplete dataset, 'complete' is {meta.get('complete')!r} (the "
                           f"generation did not finish); {hint}")
    validate_split(meta.get("split"), names, root / "meta.json")
    validate_testbed_meta(meta, root / "meta.json")
    checksums = meta.get("checksums") if isinstance(meta.get("checksums"), dict) else {}
    for n in names:                      # every file before any compute: its SHA-256, else its header
        path = root / f"{n}.h5"
        if level and n in checksums and storage.file_sha256(path) != checksums[n]:
            raise DatasetError(f"{path}: damaged: its SHA-256 differs from the one recorded in meta.json; {hint} "
                               "(regenerates it)")
        if level == "full":
            storage.verify_sequence(path, meta.get("n_frames"), (meta.get("width"), meta.get("height")))
        else:
            storage.open_sequence(path).close()
    return meta


def folder_kind(root) -> str:
    """The kind of a dataset folder: 'testbed' (it has a meta.json) or 'recorded' (a calibration.json).

    DatasetError when the folder is missing or is neither.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    if (root / "meta.json").exists():
        return "testbed"
    if (root / "calibration.json").exists():
        return "recorded"
    raise DatasetError(f"{root}: neither a testbed dataset (meta.json) nor a recorded dataset (calibration.json)")


def validate_folder(root, level: bool | str = True) -> tuple[int, int]:
    """Validate a testbed or recorded dataset folder -> (number of sequences, number of frames)."""
    root = Path(root)
    if folder_kind(root) == "testbed":
        meta = validate_testbed(root, level)
        frames = 0
        for n in meta["names"]:
            with storage.open_sequence(root / f"{n}.h5") as f:
                frames += int(f["time"].shape[0])
        return len(meta["names"]), frames
    info = validate_recorded(root, images=level)
    return len(info.sequences), sum(len(s.frames) for s in info.sequences.values())


def main(argv=None) -> int:
    """``python -m testbed.validate DIR [--full]``: check a recorded (or testbed) dataset folder, print the result."""
    import argparse
    p = argparse.ArgumentParser(prog="python -m testbed.validate", description=main.__doc__)
    p.add_argument("folder")
    p.add_argument("--full", action="store_true", help="decode every image and read every array")
    a = p.parse_args(argv)
    try:
        n_seq, n = validate_folder(a.folder, "full" if a.full else True)
    except DatasetError as e:
        print(e)
        return 1
    print(f"{a.folder}: valid, {n_seq} sequences, {n} frames")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
