"""How a recorded folder stores its depth and segment images: the encodings, their writers and readers.

Depth (calibration.json ``depth_kind``):

=================  ============  ==========================================================================
encoding           depth_kind    file
=================  ============  ==========================================================================
``metric``         metric        ``depth/000000.npy``: float32 z-depth in metres
``metric-png``     metric        ``depth/000000.png``: 16-bit grayscale, millimetres (0 = no depth)
``relative8``      relative_     ``depth/000000.png``: 8-bit grayscale, larger = nearer, min-max normalised
                   inverse       per frame (what a monocular depth network's viewer writes)
``relative16``     relative_     ``depth/000000.png``: 16-bit grayscale, the same normalisation
                   inverse
``relative-npy``   relative_     ``depth/000000.npy``: float32, larger = nearer, as the network gave it
                   inverse
=================  ============  ==========================================================================

Relative depth is read as stored (a PNG scaled to 0 … 1, a ``.npy`` as is), never as metres.

Masks (calibration.json ``mask_label``): ``255`` (8-bit grayscale, rod = 255), ``01`` (rod = 1), ``label``
(8-bit label image, the rod's pixels carry an integer label) and ``colour`` (RGB segment image, the rod's
pixels carry an [R, G, B] colour). Without ``mask_label`` a grayscale mask's rod is > 127, or = 1 in an image
whose values are all 0 or 1.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

__all__ = ["DEPTH_ENCODINGS", "DEPTH_KINDS", "MASK_ENCODINGS", "depth_kind_of", "encode_depth", "write_depth",
           "relative_from_png", "normalise_per_frame", "write_mask", "decode_mask", "read_mask",
           "default_mask_label", "LABEL_ROD", "COLOUR_ROD", "PNG_COLOUR_TYPES"]

DEPTH_KINDS = ("metric", "relative_inverse")
DEPTH_ENCODINGS = ("metric", "metric-png", "relative8", "relative16", "relative-npy")
MASK_ENCODINGS = ("255", "01", "label", "colour")
#: the rod's label / colour written by the ``label`` and ``colour`` encodings (any value may be declared)
LABEL_ROD = 3
COLOUR_ROD = (200, 40, 160)
_OTHER_LABEL, _OTHER_COLOUR = 1, (40, 120, 40)    # a second class (the rest of the image's near pixels)
#: PNG colour types (the IHDR byte) by name, as messages about a file's kind say them
PNG_COLOUR_TYPES = {0: "grayscale", 2: "RGB", 3: "palette", 4: "grayscale+alpha", 6: "RGBA"}


def depth_kind_of(encoding: str) -> str:
    """The calibration's depth_kind ("metric" | "relative_inverse") of a depth encoding name."""
    if encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth encoding must be one of {DEPTH_ENCODINGS}, got {encoding!r}")
    return "metric" if encoding.startswith("metric") else "relative_inverse"


def normalise_per_frame(rel: np.ndarray) -> np.ndarray:
    """Relative depth (H, W) -> float (H, W) min-max normalised to 0 … 1 over its finite pixels (NaN -> 0)."""
    rel = np.asarray(rel, float)
    ok = np.isfinite(rel)
    if not ok.any():
        return np.zeros(rel.shape)
    lo, hi = float(rel[ok].min()), float(rel[ok].max())
    out = (np.where(ok, rel, lo) - lo) / max(hi - lo, 1e-300)
    return np.clip(out, 0.0, 1.0)


def encode_depth(depth: np.ndarray, encoding: str) -> tuple[np.ndarray, str]:
    """(array to store, file extension) of one depth frame: metric z-depth (m) for the metric encodings,
    relative inverse depth (larger = nearer, any scale) for the relative ones."""
    kind = depth_kind_of(encoding)
    d = np.asarray(depth, float)
    if kind == "metric":
        if encoding == "metric":
            return d.astype(np.float32), ".npy"
        mm = np.where(np.isfinite(d), np.round(d * 1000.0), 0)
        return np.clip(mm, 0, 65535).astype(np.uint16), ".png"
    if encoding == "relative-npy":
        return d.astype(np.float32), ".npy"
    full = 255 if encoding == "relative8" else 65535
    q = np.round(normalise_per_frame(d) * full)
    return q.astype(np.uint8 if full == 255 else np.uint16), ".png"


def write_depth(folder: Path, frame: str, depth: np.ndarray, encoding: str) -> Path:
    """Write depth frame ``frame`` (6-digit name) of ``encoding`` into folder; returns the file's path."""
    arr, ext = encode_depth(depth, encoding)
    path = Path(folder) / f"{frame}{ext}"
    if ext == ".npy":
        np.save(path, arr)
    elif not cv2.imwrite(str(path), arr):
        raise OSError(f"{path}: could not write the depth image")
    return path


def relative_from_png(img: np.ndarray) -> np.ndarray:
    """A relative-depth PNG's pixels (uint8 or uint16) -> float32 0 … 1 (the stored scale, not metres)."""
    full = 255.0 if img.dtype == np.uint8 else 65535.0
    return img.astype(np.float32) / full


def default_mask_label(encoding: str):
    """The calibration's mask_label for a mask encoding (None for the grayscale ones)."""
    if encoding not in MASK_ENCODINGS:
        raise ValueError(f"mask encoding must be one of {MASK_ENCODINGS}, got {encoding!r}")
    return {"label": LABEL_ROD, "colour": list(COLOUR_ROD)}.get(encoding)


def write_mask(path: Path, mask: np.ndarray, encoding: str, other: np.ndarray | None = None) -> None:
    """Write a rod mask (H, W) bool as a segment image of ``encoding``; ``other`` (H, W) bool pixels (e.g. the
    plate) get a second label / colour in the label and colour encodings, so the rod is not just "non-zero"."""
    m = np.asarray(mask, bool)
    if encoding == "255":
        img = m.astype(np.uint8) * 255
    elif encoding == "01":
        img = m.astype(np.uint8)
    elif encoding == "label":
        img = np.zeros(m.shape, np.uint8)
        if other is not None:
            img[np.asarray(other, bool)] = _OTHER_LABEL
        img[m] = LABEL_ROD
    elif encoding == "colour":
        img = np.zeros(m.shape + (3,), np.uint8)
        if other is not None:
            img[np.asarray(other, bool)] = _OTHER_COLOUR
        img[m] = COLOUR_ROD
        img = img[..., ::-1]                     # RGB -> BGR for OpenCV
    else:
        raise ValueError(f"mask encoding must be one of {MASK_ENCODINGS}, got {encoding!r}")
    if not cv2.imwrite(str(path), img):
        raise OSError(f"{path}: could not write the mask image")


def read_mask(path: Path, mask_label=None) -> np.ndarray:
    """A segment image's pixels as stored: (H, W) label indices / gray values, or (H, W, 3) RGB when
    ``mask_label`` is a colour. A palette PNG gives its indices for an integer label, its colours otherwise."""
    from PIL import Image
    with Image.open(path) as im:
        if isinstance(mask_label, (list, tuple)):
            return np.asarray(im.convert("RGB"))
        if im.mode == "P" and mask_label is not None:
            return np.asarray(im)
        if im.mode == "1":
            return np.asarray(im, np.uint8)
        if im.mode.startswith("I"):
            return np.asarray(im).astype(np.int64)
        return np.asarray(im.convert("L"))


def decode_mask(img: np.ndarray, mask_label=None) -> np.ndarray:
    """Stored segment pixels (read_mask) -> rod mask (H, W) bool: ``== mask_label`` (an integer, or an [R, G, B]
    colour on an (H, W, 3) image), else grayscale > 127 (or = 1 where every value is 0 or 1)."""
    if isinstance(mask_label, (list, tuple)):
        return np.all(img[..., :3] == np.asarray(mask_label, img.dtype)[None, None, :], axis=-1)
    if mask_label is not None:
        return img == int(mask_label)
    return img > (127 if img.max(initial=0) > 1 else 0)
