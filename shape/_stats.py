"""Order statistics of small 1-D arrays for the per-frame pipeline (np.median's and np.percentile's values,
without their overhead)."""

from __future__ import annotations

import numpy as np


def median(a) -> float:
    """The median of the values of ``a`` in float64 (NaN if any is NaN or ``a`` is empty): np.median's value
    for float64 input, by one partition (np.median's wrappers cost ~10 µs a call, and a frame's reconstruction
    takes two dozen).

    >>> median([3.0, 1.0, 2.0]), median([4.0, 1.0, 3.0, 2.0])
    (2.0, 2.5)
    """
    a = np.asarray(a, dtype=float).ravel()
    n = a.size
    if n == 0 or np.isnan(a).any():
        return float("nan")
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    p = np.partition(a, (h - 1, h))
    return float((p[h - 1] + p[h]) / 2.0)


def percentiles(a, q) -> np.ndarray:
    """The percentiles q (k,) in [0, 100] of the values of ``a`` -> (k,) float64: np.percentile's value (linear
    interpolation) for finite float64 input, by one partition at the order statistics they need (np.percentile
    costs ~40 µs a call on a few thousand values; the depth alignment takes four per frame).

    >>> percentiles([4.0, 1.0, 3.0, 2.0], [0, 50, 90]).tolist()
    [1.0, 2.5, 3.7]
    """
    a = np.asarray(a, dtype=float).ravel()
    q = np.asarray(q, dtype=float) / 100.0
    if a.size == 0:
        raise ValueError("percentiles of no values")
    virtual = q * (a.size - 1)
    lo = np.floor(virtual).astype(np.intp)
    hi = np.minimum(lo + 1, a.size - 1)
    p = np.partition(a, np.unique(np.concatenate([lo, hi])))
    below, above = p[lo], p[hi]
    gamma = virtual - lo
    diff = above - below                     # np.percentile's lerp, exactly: from the nearer end
    return np.where(gamma >= 0.5, above - diff * (1.0 - gamma), below + diff * gamma)
