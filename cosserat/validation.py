"""The package's argument checks (used by cosserat, shape, testbed, learned): every bad input becomes a
ValueError that names it.

One meaning everywhere: a *number* is a real, finite int or float (not a bool, a string, None or a complex
value); a *count* an integer (an integral float such as 3.0 is accepted, 3.5 is not); a *vector* of n a
1-D array of n numbers (a row or column of n, e.g. OpenCV's (3, 1) vectors, is accepted); a *flag* a bool
(not the string "no").
"""
from __future__ import annotations

import numbers

import numpy as np


def as_float_array(name: str, value) -> np.ndarray:
    """Return ``value`` as a float array, or raise ValueError naming ``name`` (strings, None, ragged or complex
    values are refused instead of being converted or losing their imaginary part)."""
    if value is None or isinstance(value, (str, bytes)):
        raise ValueError(f"{name} must be numeric, got {value!r}")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric (a regular array), got {type(value).__name__}") from exc
    if np.iscomplexobj(raw):
        raise ValueError(f"{name} must be real, got complex values")
    if raw.dtype == object or raw.dtype.kind in "USV":
        try:
            raw = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be numeric, got {value!r}"[:300]) from exc
    if raw.dtype == bool:
        raise ValueError(f"{name} must be numeric, got booleans")
    return raw.astype(float, copy=False)


def as_number(name: str, value, lower: float | None = None, upper: float | None = None, unit: str = "") -> float:
    """Return ``value`` as a finite float in [lower, upper], or raise ValueError naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise ValueError(f"{name} must be a number{f' ({unit})' if unit else ''}, got {value!r}")
    arr = np.asarray(value)
    if arr.shape != () or arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be a single number, got {value!r}")
    v = float(arr)
    bad = not np.isfinite(v) or (lower is not None and v < lower) or (upper is not None and v > upper)
    if bad:
        lo = "" if lower is None else f" >= {lower:g}"
        hi = "" if upper is None else f"{' and' if lo else ''} <= {upper:g}"
        raise ValueError(f"{name} must be a finite number{lo}{hi}{f' {unit}' if unit else ''}, got {value!r}")
    return v


def as_positive(name: str, value, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite positive float (or >= 0 with allow_zero), or raise ValueError naming ``name``."""
    v = as_number(name, value)
    if v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'} and finite, got {value!r}")
    return v


def as_flag(name: str, value) -> bool:
    """Return ``value`` as a bool (True/False, NumPy bools, or the integers 0 and 1), or raise ValueError."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ValueError(f"{name} must be True or False, got {value!r}")


def as_vector(name: str, value, size: int) -> np.ndarray:
    """Return ``value`` as a finite float array of shape (size,) (a (1, size) row or (size, 1) column is
    accepted), or raise ValueError naming ``name``."""
    arr = as_float_array(name, value)
    if arr.shape != (size,) and not (arr.size == size and arr.ndim >= 1 and sum(d != 1 for d in arr.shape) <= 1):
        raise ValueError(f"{name} must have shape ({size},), got shape {arr.shape}")
    arr = arr.reshape(size)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {arr}")
    return arr


def as_point_array(name: str, value, min_points: int = 0, rows: str = "N") -> np.ndarray:
    """Return ``value`` as a finite float (N, 3) array with N >= min_points, or raise ValueError naming ``name``
    (``rows``: how the message names the point count)."""
    arr = as_float_array(name, value)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape ({rows}, 3), got shape {arr.shape}")
    if arr.shape[0] < min_points:
        raise ValueError(f"{name} must hold at least {min_points} points, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def as_tensions(value, n_tendons: int) -> np.ndarray:
    """Return tendon tensions (N) as a finite non-negative array of shape (n_tendons,)."""
    arr = as_vector("tensions", value, n_tendons)
    if np.any(arr < 0.0):
        raise ValueError(f"tensions must be >= 0 N (tendons cannot push), got {arr}")
    return arr


def as_points(value, base_tolerance: float) -> np.ndarray:
    """Return observed centreline points (M, 3), M >= 3, finite, the first within ``base_tolerance`` of the base."""
    arr = as_point_array("points", value, 3, rows="M")
    d0 = float(np.linalg.norm(arr[0]))
    if d0 > base_tolerance:
        raise ValueError(
            f"points must be ordered base -> tip and start near the base (origin of B): the first point is "
            f"{d0 * 1e3:.1f} mm from it (tolerance {base_tolerance * 1e3:.1f} mm)")
    return arr


def as_tolerance(name: str, value, upper: float, unit: str = "N", lower: float = 1e-12) -> float:
    """Return a solver tolerance as a float in [lower, upper], or raise ValueError naming ``name``.

    NaN would make every convergence test false (the solver then reports a misleading failure), a tolerance
    below round-off (``lower``) can never be met, and one above ``upper`` would accept shapes that are not
    equilibria.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(v) or not lower <= v <= upper:
        raise ValueError(f"{name} must be a finite number from {lower:g} (round-off) to {upper:g} {unit}, "
                         f"got {value!r}")
    return v


def as_count(name: str, value, minimum: int = 1, maximum: int | None = None, cost=None) -> int:
    """Return an integer option in [minimum, maximum], or raise ValueError naming ``name``.

    ``cost(n) -> str`` describes what n would take (memory, time); it is quoted when n exceeds ``maximum``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and np.isfinite(value) and float(value).is_integer():
            value = int(value)
        else:
            raise ValueError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        try:
            what = cost(value) if cost is not None else None
        except (OverflowError, ValueError):
            what = "more memory and time than any machine has"
        why = f": {name}={value} would take {what}" if what else ""
        raise ValueError(f"{name} must be <= {maximum}{why}")
    return value


def as_image_uint8(name: str, value) -> np.ndarray:
    """Return image values (any shape) as uint8 0..255, or raise ValueError naming ``name``.

    The one convention for image values: integer images hold 0..255; float images hold 0..1 (as image
    libraries write floats) and are scaled by 255. A float image with values above 1 (0..255 floats), NaN
    or values out of range is refused with the reason, never clipped into a white or black image.
    """
    arr = np.asarray(value)
    if arr.dtype == np.uint8:
        return arr
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise ValueError(f"{name} must hold real numbers (uint8 0..255 or float 0..1), got dtype {arr.dtype}")
    if arr.size == 0:
        return arr.astype(np.uint8)
    if np.issubdtype(arr.dtype, np.integer):
        lo, hi = int(arr.min()), int(arr.max())
        if lo < 0 or hi > 255:
            raise ValueError(f"{name}: integer image values must lie in 0..255, got {lo}..{hi}")
        return arr.astype(np.uint8)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite values (NaN or inf) in {int(np.sum(~np.isfinite(arr)))} places")
    lo, hi = float(arr.min()), float(arr.max())
    if lo < 0.0 or hi > 1.0:
        hint = " (0..255 floats? divide by 255, or pass uint8)" if hi <= 255.0 and lo >= 0.0 else ""
        raise ValueError(f"{name}: float image values must lie in 0..1, got {lo:g}..{hi:g}{hint}")
    return np.clip(arr * 255.0 + 0.5, 0, 255).astype(np.uint8)
