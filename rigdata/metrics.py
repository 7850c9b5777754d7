"""Force-estimation metrics of the paper: RMSE per axis and |Fc|, MRE in percent of Fmax (learned's and compare's).

RMSE = sqrt(mean (F − F')²) in N; MRE = mean |F − F'| / Fmax in percent, with Fmax one scalar (the largest
ground-truth |F| of the evaluated frames, unless given); |Fc| compares the magnitudes |F| and |F'|. Rows
whose prediction holds NaN (no trusted estimate) are left out; ``n_frames`` counts the rows that entered.
"""
from __future__ import annotations

import numpy as np

__all__ = ["force_metrics"]

AXES = ("fx", "fy", "fz", "fc")


def force_metrics(true, pred, fmax: float | None = None) -> dict:
    """(N,3) true and predicted forces in N -> rmse_fx..rmse_fc (N), mre_fx..mre_fc (%), fmax (N), n_frames.

    Predicted rows holding NaN are skipped (NaN metrics when none is left). Fmax defaults to the largest
    ground-truth |F| of all rows.

    >>> m = force_metrics([[1.0, 0, 0], [0, 2.0, 0]], [[0.5, 0, 0], [np.nan] * 3])
    >>> round(m["rmse_fx"], 3), round(m["mre_fx"], 1), m["fmax"], m["n_frames"]
    (0.5, 25.0, 2.0, 1)
    """
    true = np.asarray(true, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    if true.ndim != 2 or true.shape[1] != 3 or true.shape[0] < 1:
        raise ValueError(f"true must have shape (N, 3) with N >= 1, got {true.shape}")
    if pred.shape != true.shape:
        raise ValueError(f"pred must have the shape of true {true.shape}, got {pred.shape}")
    if not np.all(np.isfinite(true)):
        raise ValueError("true must be finite")
    fmax = float(np.linalg.norm(true, axis=1).max()) if fmax is None else fmax
    if not (np.isfinite(fmax) and fmax > 0):
        raise ValueError(f"fmax must be a positive number of newtons (the largest ground-truth |F|), got {fmax!r}")
    ok = np.all(np.isfinite(pred), axis=1)
    t, p = true[ok], pred[ok]
    err = np.column_stack([p - t, np.linalg.norm(p, axis=1) - np.linalg.norm(t, axis=1)])
    nan = float("nan")
    out: dict = {}
    for j, axis in enumerate(AXES):
        out[f"rmse_{axis}"] = float(np.sqrt(np.mean(err[:, j] ** 2))) if ok.any() else nan
    for j, axis in enumerate(AXES):
        out[f"mre_{axis}"] = float(100.0 * np.mean(np.abs(err[:, j])) / fmax) if ok.any() else nan
    out["fmax"] = float(fmax)
    out["n_frames"] = int(ok.sum())
    return out
