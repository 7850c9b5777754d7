"""Which depth kind and which segment encoding a recorded folder's files hold, from their headers and values.

Used by :mod:`rigdata.validate.images` to refuse, with one message naming the calibration key that fits, a folder
whose depth does not match its declared ``depth_kind`` or whose masks do not match ``mask_label``:

* the header of a depth file: an 8-bit PNG cannot be millimetres (relative depth), an RGB PNG is no depth;
* the values of a depth image against the rig's geometry: on the calibrated plate, metric z-depth grows
  with the plate's distance and relative inverse depth falls with it; the depth at the projected base of
  the rod is its distance (metric) or not; a 16-bit PNG spanning 0 … 65535 is normalised, not millimetres;
* a segment image's values: a label image (a few small integers) or a colour image needs ``mask_label``; a
  declared label must be found in the images.
"""
from __future__ import annotations

import numpy as np

from ..encodings import PNG_COLOUR_TYPES, decode_mask

__all__ = ["depth_file_kind", "depth_kind_evidence", "mask_problem"]

_HINT = {"relative_inverse": 'declare "depth_kind": "relative_inverse" in calibration.json (the output of a '
                             'monocular depth network, larger = nearer: it is aligned to metres on the rig\'s '
                             'geometry)',
         "metric": 'declare "depth_kind": "metric" in calibration.json (or leave it out: metric is the default)'}


def hint(kind: str) -> str:
    """The advice for a folder whose depth fits ``kind``."""
    return _HINT[kind]


def depth_file_kind(ext: str, bits: int | None = None, colour: int | None = None, dtype=None) -> tuple[str, str]:
    """(what, kinds) of a depth file from its header: what in words, kinds among "metric", "relative_inverse",
    "both", "none" (the depth kinds that this storage can hold)."""
    if ext == ".npy":
        if dtype is not None and np.dtype(dtype).kind != "f":
            return f"{np.dtype(dtype)} .npy", "none"
        return "float .npy", "both"
    what = f"{bits}-bit {PNG_COLOUR_TYPES.get(colour, f'colour type {colour}')} PNG"
    if colour != 0:
        return what, "none"
    if bits == 16:
        return what, "both"
    if bits == 8:
        return what, "relative_inverse"
    return what, "none"


def _plane_inverse_depth(calib: dict, H: int, W: int, reach: float = 0.3):
    """(pixel indices, plate inverse z-depth 1/m) of pixels whose rays meet the calibrated plate near the base."""
    pl = calib.get("plane")
    if not pl:
        return None
    K = np.asarray(calib["K"], float)
    R, t = np.asarray(calib["R_CB"], float), np.asarray(calib["t_CB"], float)
    p = R @ np.asarray(pl["point"], float) + t
    n = R @ np.asarray(pl["normal"], float)
    if not np.linalg.norm(n) > 0 or abs(p @ n) < 1e-9:
        return None
    step = max(1, int(np.sqrt(H * W / 20000)))
    vv, uu = np.mgrid[0:H:step, 0:W:step]
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones(uu.shape)], -1).reshape(-1, 3)
    inv = (rays @ n) / (p @ n)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = rays / inv[:, None]
    ok = (inv > 0) & (np.linalg.norm(X - t, axis=1) <= reach)
    idx = (vv.ravel() * W + uu.ravel())[ok]
    return idx, inv[ok]


def _rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    if np.ptp(ra) == 0 or np.ptp(rb) == 0:
        return 0.0
    return float(np.corrcoef(ra, rb)[0, 1])


def depth_kind_evidence(values: np.ndarray, calib: dict, png_bits: int | None = None) -> tuple[str | None, str]:
    """(kind, why): which depth kind an image's values (H, W; a PNG's raw integers, a .npy's floats) fit on
    the rig's geometry — "metric", "relative_inverse" or None when the values do not tell."""
    v = np.asarray(values, float)
    H, W = v.shape
    if png_bits == 16 and v.max() >= 65000 and v[v > 0].min(initial=65535) <= 100:
        return "relative_inverse", "its values span the whole 16-bit range (normalised, not millimetres)"
    ok = np.isfinite(v)
    plate = _plane_inverse_depth(calib, H, W)
    if plate is not None:
        idx, inv = plate
        keep = ok.ravel()[idx]
        if keep.sum() >= 50:
            vals, inv = v.ravel()[idx][keep], inv[keep]
            zp = 1.0 / inv
            metres = vals / 1000.0 if png_bits == 16 else vals
            match = np.abs(metres - zp) < 0.01 * zp
            if match.sum() >= 20 and match.mean() >= 0.03:
                return "metric", "its values are the calibrated plate's distance in metres where the plate is seen"
            if np.ptp(inv) > 0.02 * np.median(inv):
                r = _rank_correlation(vals, inv)
                if r > 0.3:
                    return "relative_inverse", "on the calibrated plate its values grow towards the camera"
                if r < -0.3:
                    return "metric", "on the calibrated plate its values grow with distance"
    K = np.asarray(calib["K"], float)
    t = np.asarray(calib["t_CB"], float)
    u, w_ = K[0, 0] * t[0] / t[2] + K[0, 2], K[1, 1] * t[1] / t[2] + K[1, 2]
    if 0 <= u < W and 0 <= w_ < H:
        r = 3
        win = v[max(0, int(w_) - r):int(w_) + r + 1, max(0, int(u) - r):int(u) + r + 1]
        win = win[np.isfinite(win) & (win > 0)]
        z = float(np.median(win)) / (1000.0 if png_bits == 16 else 1.0) if win.size else float("nan")
        if not (0.5 * t[2] <= z <= 2.0 * t[2]):
            return None, f"its value at the rod's base is no depth near the calibrated {t[2]:.3g} m"
    return None, ""


def mask_problem(img: np.ndarray, mask_label) -> str | None:
    """A problem text if a segment image's pixels (rigdata.encodings.read_mask) do not fit ``mask_label``."""
    if mask_label is None:
        if img.ndim == 3:
            return None
        vals = np.unique(img)
        if vals.size > 2 and vals.max() <= 32:
            return (f"mask values {vals[:8].tolist()} look like a label image: declare the rod's label as "
                    '"mask_label": <integer> in calibration.json')
        return None
    if isinstance(mask_label, (list, tuple)):
        if img.ndim != 3:
            return f"mask is not a colour image but mask_label {list(mask_label)} is a colour"
        return None
    if img.ndim == 3:
        return f"mask is a colour image but mask_label {mask_label} is an integer label (give [R, G, B])"
    return None


def label_found(imgs: list, mask_label) -> bool:
    """Whether any of the segment images (read_mask) holds a pixel of ``mask_label``."""
    return any(decode_mask(im, mask_label).any() for im in imgs)
