"""The image files of a recorded sequence: PNG and .npy headers, one size for all, the kind each file must be,
depth for every frame or none (and mask likewise), the values of a few depth and mask images against the
declared ``depth_kind`` and ``mask_label``, and the optional centreline.npy.

Headers are read without decoding (a truncated file is found by its missing end); ``full`` decodes every
image instead. The depth of the first, middle and last frame of each sequence is read and must fit the
declared kind on the rig's geometry (:mod:`rigdata.validate.encoding_checks`; a mismatch names the kind that
fits) and metric depth must be metres; the masks of those frames must fit ``mask_label``.
"""
from __future__ import annotations

import os
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..encodings import PNG_COLOUR_TYPES, read_mask
from ..storage import DatasetError
from . import encoding_checks
from .frames import RecordedSequenceInfo
from .problems import MAX_PROBLEMS, Problems

__all__ = ["MAX_IMAGE_SIDE", "MAX_DEPTH_M", "png_header", "npy_header", "read_depth_npy", "check_depth_units",
           "check_images", "check_centreline", "ImageSize"]

MAX_IMAGE_SIDE = 8192          # pixels: larger images are refused before anything decodes them
MAX_DEPTH_M = 50.0             # m: depth beyond this on a lab rig is a units error (millimetres stored as metres)
_PNG_SIG = b"\x89PNG\r\n\x1a\n"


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


class ImageSize:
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


def _check_png(path: Path, kind: str, sizes: ImageSize, problems: Problems, full: bool,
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
        what = f"{bits}-bit {PNG_COLOUR_TYPES.get(colour, f'colour type {colour}')}"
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


def _depth_header(path: Path, problems: Problems, sizes: ImageSize, depth_kind: str, full: bool) -> bool:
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


def check_images(info: RecordedSequenceInfo, sizes: ImageSize, problems: Problems, full: bool,
                 calib: dict | None = None) -> RecordedSequenceInfo:
    """Every kept frame's rgb/depth/mask files (headers, or full decodes with ``full``) -> a copy of info with
    depth, depth_ext and mask set to what the folder holds (``info`` itself is not changed).

    The depth of the first, middle and last frames (every frame with ``full``) is read and must fit the
    calibration's ``depth_kind``; masks must fit its ``mask_label``."""
    calib = calib or {}
    depth_kind, mask_label = calib.get("depth_kind", "metric"), calib.get("mask_label")
    folder = info.folder
    found = {}
    n0 = problems.distinct
    for f in info.frames:
        _check_png(folder / "rgb" / f"{f}.png", "rgb", sizes, problems, full)
        if problems.distinct - n0 > MAX_PROBLEMS:
            return replace(info, **found)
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
        found.update(depth="files", depth_ext=have)
        n1 = len(problems)
        for f, ext in have.items():
            _depth_header(folder / "depth" / f"{f}{ext}", problems, sizes, depth_kind, full)
            if problems.distinct - n0 > MAX_PROBLEMS:
                return replace(info, **found)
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
        found["mask"] = True
        n1 = len(problems)
        for f in masks:
            _check_png(folder / "mask" / f"{f}.png", "mask", sizes, problems, full, mask_label=mask_label)
            if problems.distinct - n0 > MAX_PROBLEMS:
                return replace(info, **found)
        if len(problems) == n1:
            _mask_values(folder, masks if full else sorted({masks[0], masks[len(masks) // 2], masks[-1]}),
                         problems, mask_label)
    return replace(info, **found)


def _mask_values(folder: Path, frames: list, problems: Problems, mask_label) -> None:
    """Segment images of a few frames: their values fit mask_label (a label is found at least once)."""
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


def check_centreline(info: RecordedSequenceInfo, n_rows: int, problems: Problems) -> bool:
    """Whether the sequence has a usable centreline.npy: float (n_rows, K >= 2, 3), finite (else a problem)."""
    path = info.folder / "centreline.npy"
    if not path.exists():
        return False
    try:
        shape, dtype = npy_header(path)
        c = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        problems.add(path, f"centreline: {e}")
        return False
    if dtype.kind != "f" or len(shape) != 3 or shape[0] != n_rows or shape[1] < 2 or shape[2] != 3:
        problems.add(path, f"centreline must be float (T={n_rows}, K>=2, 3) (one entry per row of frames.csv), "
                           f"got {dtype} {shape}")
        return False
    bad = np.flatnonzero(~np.all(np.isfinite(c), axis=(1, 2)))
    if bad.size:
        problems.add(path, f"centreline of row(s) {bad[:5].tolist()} is not finite")
        return False
    return True
