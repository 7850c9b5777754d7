"""Rod segmentation backends: classical colour threshold (default), a small FCN, or the oracle mask."""

from __future__ import annotations

import cv2
import numpy as np

from cosserat.validation import as_count, as_positive, as_vector

from ._checks import as_mask, as_rgb
from .skeleton import largest_component

BACKENDS = ("classical", "fcn", "oracle")


def segment(rgb, backend: str = "classical", **kwargs) -> np.ndarray:
    """Return the rod mask (H, W) bool of an RGB image (H, W, 3) uint8 with the chosen backend.

    classical: segment_classical(rgb, **kwargs); fcn: kwargs model= (an FCN) or weights= (a path);
    oracle: kwargs mask= (the testbed's mask), returned validated. A trained FCN: ``segment(rgb, "fcn",
    weights="fcn.pt")``. An orange rod 5 pixels wide on a grey background:

    >>> rgb = np.full((40, 30, 3), 90, np.uint8); rgb[4:36, 13:18] = (230, 120, 40)
    >>> mask = segment(rgb)
    >>> bool(mask[20, 15]), bool(mask[20, 5])
    (True, False)
    >>> bool((segment(rgb, "oracle", mask=mask) == mask).all())
    True
    """
    if backend == "classical":
        return segment_classical(rgb, **kwargs)
    if backend == "fcn":
        from .fcn import load_fcn, predict_mask
        model = kwargs.pop("model", None)
        weights = kwargs.pop("weights", None)
        if model is None:
            if weights is None:
                raise ValueError("the fcn backend needs model= (an FCN) or weights= (a path to saved weights)")
            model = load_fcn(weights)
        return predict_mask(model, rgb, **kwargs)
    if backend == "oracle":
        if "mask" not in kwargs:
            raise ValueError("the oracle backend needs mask= (the ground-truth mask)")
        rgb = as_rgb("rgb", rgb)
        mask = as_mask("mask", kwargs["mask"])
        if mask.shape != rgb.shape[:2]:
            raise ValueError(f"mask shape {mask.shape} does not match rgb shape {rgb.shape[:2]}")
        return mask.copy()
    raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")


def rod_score(rgb, color=None) -> np.ndarray:
    """Return a per-pixel 'rod-ness' (H, W) float: Lab chroma, or closeness to a reference colour (RGB 0-255)."""
    lab = cv2.cvtColor(as_rgb("rgb", rgb), cv2.COLOR_RGB2LAB).astype(np.float32)
    if color is None:
        return np.hypot(lab[..., 1] - 128.0, lab[..., 2] - 128.0)
    c = as_vector("color", color, 3)
    if np.any(c < 0) or np.any(c > 255):
        raise ValueError(f"color must be an RGB triple in 0..255, got {c.tolist()}")
    ref = cv2.cvtColor(np.round(c).astype(np.uint8).reshape(1, 1, 3), cv2.COLOR_RGB2LAB).astype(np.float32)
    # lightness varies with shading: weigh it less than the colour
    d = lab - ref[0, 0]
    return -np.sqrt((0.3 * d[..., 0]) ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2)


def segment_classical(rgb, color=None, tolerance: float | None = None, open_px: int | None = None,
                      min_area: int = 20) -> np.ndarray:
    """Return the rod mask (H, W) bool: colour score, Otsu (or tolerance) threshold, morphology, largest component.

    color: the rod's RGB (0-255) to match within `tolerance` Lab units; without it the most colourful
    region (Lab chroma, Otsu threshold) is taken. open_px: morphology kernel radius 0 … max(H, W) pixels (default
    ~ image width / 160); min_area >= 0 pixels (a smaller region is no rod: an empty mask). Float images hold 0..1.
    """
    rgb = as_rgb("rgb", rgb)
    min_area = as_count("min_area", min_area, 0)
    if open_px is not None:
        open_px = as_count("open_px", open_px, 0, max(rgb.shape[:2]))
    score = rod_score(rgb, color)
    if tolerance is not None:
        tol = as_positive("tolerance", tolerance)
        binary = score >= (-tol if color is not None else tol)
    else:
        s8 = cv2.normalize(score, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        _, b = cv2.threshold(s8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        binary = b > 0
    k = int(open_px) if open_px is not None else max(1, round(rgb.shape[1] / 160))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    m = cv2.morphologyEx(binary.astype(np.uint8), cv2.MORPH_OPEN, kernel)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, kernel)
    out = largest_component(m.astype(bool))
    if out.sum() < min_area:
        return np.zeros(rgb.shape[:2], dtype=bool)
    return out
