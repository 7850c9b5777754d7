"""Image and camera checks of the shape package: each raises ValueError naming the argument.

The generic checks (numbers, counts, vectors, flags, point arrays) live in :mod:`cosserat.validation`, which
the shape modules import directly; this module holds only what is about images (masks, depth maps, RGB)
and cameras (intrinsics, rotations, fields of view).

**Float images**: an RGB image of floats must hold 0..1 (as image libraries write floats); one with values
above 1 (0..255 floats), NaN or negative values is refused with a message saying so. Integer images
are 0..255 (:func:`cosserat.validation.as_image_uint8`, which the networks' input preparation uses too).
"""

from __future__ import annotations

import numpy as np

from cosserat.validation import as_float_array, as_image_uint8

__all__ = ["as_mask", "as_depth", "check_depth", "as_intrinsics", "check_field_of_view", "as_rotation", "as_rgb"]


def as_mask(name: str, mask) -> np.ndarray:
    """Return `mask` as an (H, W) bool array or raise ValueError naming `name`."""
    arr = np.asarray(mask)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D (H, W) array, got shape {arr.shape}")
    if arr.shape[0] < 3 or arr.shape[1] < 3:
        raise ValueError(f"{name} is too small ({arr.shape}); need at least 3x3 pixels")
    if arr.dtype == bool:
        return arr
    if not (np.issubdtype(arr.dtype, np.number)):
        raise ValueError(f"{name} must be boolean or numeric, got dtype {arr.dtype}")
    return arr > (127 if arr.dtype == np.uint8 and arr.max(initial=0) > 1 else 0)


def as_depth(name: str, depth, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Return `depth` as an (H, W) float array (non-finite or <= 0 becomes NaN), checking its shape."""
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D (H, W) array, got shape {arr.shape}")
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"{name} shape {arr.shape} does not match mask shape {tuple(shape)}")
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=True)
    arr[~np.isfinite(arr) | (arr <= 0.0)] = np.nan
    return arr


def check_depth(name: str, depth, shape: tuple[int, int]) -> np.ndarray:
    """Return metric `depth` as a float (H, W) array without copying (invalid values are left to the reader).

    Integer depth is refused: it is a sensor's raw output (typically 16-bit millimetres), not metres.
    """
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D (H, W) array, got shape {arr.shape}")
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} shape {arr.shape} does not match mask shape {tuple(shape)}")
    if not np.issubdtype(arr.dtype, np.floating):
        if np.issubdtype(arr.dtype, np.integer) or arr.dtype == bool:
            raise ValueError(f"{name} must be float z-depth in metres, got integer dtype {arr.dtype} (raw sensor "
                             "units such as millimetres?): convert first, e.g. depth.astype(np.float32) / 1000 "
                             "for millimetres")
        raise ValueError(f"{name} must be numeric float metres, got dtype {arr.dtype}")
    return arr


def _finite(name: str, value, shape: tuple, what: str) -> np.ndarray:
    """Return `value` as a finite float array of `shape` (described as `what`) or raise ValueError."""
    arr = as_float_array(name, value)
    if arr.shape != shape:
        raise ValueError(f"{name} must be {what}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


_LAST_ROW, _EYE3 = np.array([0.0, 0.0, 1.0]), np.eye(3)


def _close(a: np.ndarray, b: np.ndarray, atol: float = 1e-8, rtol: float = 1e-5) -> bool:
    """np.allclose(a, b, rtol, atol) for finite arrays, without its ~15 µs of wrappers (the rig is checked each frame)."""
    return bool(np.all(np.abs(a - b) <= atol + rtol * np.abs(b)))


def as_intrinsics(name: str, K) -> np.ndarray:
    """Return `K` as a (3, 3) float pinhole matrix (fx, fy > 0, last row 0 0 1) or raise ValueError."""
    arr = _finite(name, K, (3, 3), "a 3x3 intrinsic matrix")
    if arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise ValueError(f"{name} must have positive focal lengths, got fx={arr[0, 0]}, fy={arr[1, 1]}")
    if not _close(arr[2], _LAST_ROW) or abs(arr[1, 0]) > 1e-12:
        raise ValueError(f"{name} must be upper triangular with last row (0, 0, 1), got {arr.tolist()}")
    return arr


MIN_FOV_DEG, MAX_FOV_DEG = 0.05, 150.0   # fields of view a real camera's K can give


def check_field_of_view(name: str, K: np.ndarray, shape_hw: tuple[int, int]) -> None:
    """Raise ValueError naming `name` when intrinsics K (3, 3) give an (H, W) image a field of view no camera has
    (K = identity: f = 1 px, about 180 degrees; a 1e12 px focal length: none)."""
    for f, side, axis in ((float(K[0, 0]), shape_hw[1], "horizontal"), (float(K[1, 1]), shape_hw[0], "vertical")):
        fov = float(np.degrees(2.0 * np.arctan(side / (2.0 * f))))
        if not MIN_FOV_DEG <= fov <= MAX_FOV_DEG:
            raise ValueError(f"{name}: a focal length of {f:.4g} px gives the {shape_hw[1]}x{shape_hw[0]} image a "
                             f"{axis} field of view of {fov:.3g} degrees (a camera has {MIN_FOV_DEG:g} to "
                             f"{MAX_FOV_DEG:g}): K is not this image's intrinsics (pixels, not metres or identity?)")


def as_rotation(name: str, R) -> np.ndarray:
    """Return `R` as a (3, 3) proper rotation matrix or raise ValueError."""
    arr = _finite(name, R, (3, 3), "a 3x3 rotation matrix")
    if not _close(arr @ arr.T, _EYE3, atol=1e-6) or np.linalg.det(arr) < 0:
        raise ValueError(f"{name} is not a proper rotation (R R^T != I or det < 0)")
    return arr


def as_rgb(name: str, rgb) -> np.ndarray:
    """Return `rgb` as an (H, W, 3) uint8 array (float images 0..1, see the module docstring) or raise ValueError."""
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name} is empty (shape {arr.shape}): need at least one pixel")
    return as_image_uint8(name, arr)
