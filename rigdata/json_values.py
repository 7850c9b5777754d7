"""Plain JSON values of nested Python / NumPy data (for manifests, cell keys and sensor files)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["json_values"]


def json_values(x, *, keep_nonfinite: bool = False):
    """``x`` (dicts, lists, tuples, arrays, NumPy scalars, paths) -> the same data as JSON values.

    Keys become strings, tuples and arrays lists, NumPy scalars Python numbers, paths strings; a non-finite
    float (not inside an array) becomes None unless ``keep_nonfinite`` (then it stays, written as NaN / Infinity
    by :mod:`json`).

    Example
    -------
    >>> json_values({"a": np.arange(2), 3: (np.float32(0.5), float("nan"))})
    {'a': [0, 1], '3': [0.5, None]}
    """
    if isinstance(x, dict):
        return {str(k): json_values(v, keep_nonfinite=keep_nonfinite) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_values(v, keep_nonfinite=keep_nonfinite) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return json_values(x.item(), keep_nonfinite=keep_nonfinite)
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float) and not keep_nonfinite and not np.isfinite(x):
        return None
    return x
