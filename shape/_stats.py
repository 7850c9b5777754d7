"""Order statistics of small 1-D arrays for the per-frame pipeline (np.median's value, without its overhead)."""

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
