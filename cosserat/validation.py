"""Argument checks shared by the solvers: every bad input becomes a ValueError that names it."""
from __future__ import annotations

import numpy as np


def as_vector(name: str, value, size: int) -> np.ndarray:
    """Return ``value`` as a finite float array of shape (size,), or raise ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {arr}")
    return arr


def as_tensions(value, n_tendons: int) -> np.ndarray:
    """Return tendon tensions (N) as a finite non-negative array of shape (n_tendons,)."""
    arr = as_vector("tensions", value, n_tendons)
    if np.any(arr < 0.0):
        raise ValueError(f"tensions must be >= 0 N (tendons cannot push), got {arr}")
    return arr


def as_points(value, base_tolerance: float) -> np.ndarray:
    """Return observed centreline points (M, 3), M >= 3, finite, the first within ``base_tolerance`` of the base."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"points must be numeric, got {type(value).__name__}") from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points must have shape (M, 3), got shape {arr.shape}")
    if arr.shape[0] < 3:
        raise ValueError(f"points must hold at least 3 points, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("points must be finite (no NaN or inf)")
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
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(v) or not lower <= v <= upper:
        raise ValueError(f"{name} must be a finite number from {lower:g} (round-off) to {upper:g} {unit}, "
                         f"got {value!r}")
    return v


def as_count(name: str, value, minimum: int, maximum: int | None = None, cost=None) -> int:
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
