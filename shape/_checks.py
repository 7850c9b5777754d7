"""Input validation shared by the shape package: each check raises ValueError naming the argument.

Every helper takes the argument's name first, then its value, then the constraints: the order of
:mod:`cosserat.validation` (``as_vector(name, value, size)``, ``as_count(name, value, minimum, maximum)``).
"""

from __future__ import annotations

import numpy as np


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
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must be {what}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def as_intrinsics(name: str, K) -> np.ndarray:
    """Return `K` as a (3, 3) float pinhole matrix (fx, fy > 0, last row 0 0 1) or raise ValueError."""
    arr = _finite(name, K, (3, 3), "a 3x3 intrinsic matrix")
    if arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise ValueError(f"{name} must have positive focal lengths, got fx={arr[0, 0]}, fy={arr[1, 1]}")
    if not np.allclose(arr[2], [0.0, 0.0, 1.0]) or abs(arr[1, 0]) > 1e-12:
        raise ValueError(f"{name} must be upper triangular with last row (0, 0, 1), got {arr.tolist()}")
    return arr


def as_rotation(name: str, R) -> np.ndarray:
    """Return `R` as a (3, 3) proper rotation matrix or raise ValueError."""
    arr = _finite(name, R, (3, 3), "a 3x3 rotation matrix")
    if not np.allclose(arr @ arr.T, np.eye(3), atol=1e-6) or np.linalg.det(arr) < 0:
        raise ValueError(f"{name} is not a proper rotation (R R^T != I or det < 0)")
    return arr


def as_vector(name: str, value, size: int) -> np.ndarray:
    """Return `value` as a finite float vector of length `size` (any shape holding `size` numbers) or raise."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have {size} elements, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def as_points(name: str, points) -> np.ndarray:
    """Return `points` as an (N, 3) finite float array or raise ValueError."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def as_positive(name: str, value, allow_zero: bool = False) -> float:
    """Return `value` as a finite positive float (or >= 0 with allow_zero) or raise ValueError."""
    try:
        val = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(val) or val < 0 or (val == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'} and finite, got {value!r}")
    return val


def as_count(name: str, value, minimum: int = 1, maximum: int | None = None) -> int:
    """Return `value` as an int in [`minimum`, `maximum`] or raise ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}")
    return int(value)


def as_rgb(name: str, rgb) -> np.ndarray:
    """Return `rgb` as an (H, W, 3) uint8 array or raise ValueError."""
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        if np.issubdtype(arr.dtype, np.floating) and np.nanmax(arr, initial=0) <= 1.0:
            arr = np.clip(np.nan_to_num(arr) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        elif np.issubdtype(arr.dtype, np.number):
            arr = np.clip(np.nan_to_num(arr), 0, 255).astype(np.uint8)
        else:
            raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
    return arr
