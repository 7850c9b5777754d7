"""Statistics of the studies: bootstrap confidence intervals over test sequences and paired differences.

The unit of resampling is the **test sequence**, not the frame: frames of one sequence share a trajectory,
a warm start and a reconstruction's systematic errors, so resampling frames would understate the spread.
Every metric here is the mean of a per-frame term (:func:`frame_terms`), taken from the one metric function
(:func:`compare.metrics.force_metrics`) applied to each frame alone with the split's Fmax, so that the mean
of the terms over a set of frames is exactly the metric of that set (MRE; RMSE is the square root of the mean
of its squared terms). Fmax stays that of the whole evaluated split in every resample (CONVENTIONS.md: one
scalar per split), so a resample changes which errors are averaged, never the normaliser.

All functions are seeded and vectorised: a bootstrap draws (n_boot, n_sequences) sequence counts once and
forms every resampled mean as one weighted sum.
"""
from __future__ import annotations

import numpy as np

from .metrics import coverage_2sigma, force_metrics

__all__ = ["frame_terms", "sequence_weights", "bootstrap_mean_ci", "paired_bootstrap", "N_BOOT", "LEVEL"]

N_BOOT = 2000        # bootstrap resamples
LEVEL = 0.95         # confidence level of every interval
MIN_SEQUENCES = 2    # fewer test sequences than this: no interval (NaN), never "significant"
#: metrics whose per-frame term is averaged directly (MRE, %) or as a square before a root (RMSE, N)
MRE_KEYS = ("mre_fx", "mre_fy", "mre_fz", "mre_fc")
RMSE_KEYS = ("rmse_fx", "rmse_fy", "rmse_fz", "rmse_fc")


def frame_terms(true, pred, fmax: float, std=None) -> dict:
    """(N,3) true/pred forces N, Fmax N [, std (N,3) N] -> {metric: (N,) per-frame term, NaN where pred is NaN}.

    MRE keys hold each frame's MRE (%), RMSE keys each frame's squared error (N²) (so RMSE = sqrt(mean)),
    ``coverage_2sigma`` (if std is given) each frame's fraction of components within 2σ. All come from
    force_metrics / coverage_2sigma applied to that frame alone.
    """
    t = np.asarray(true, float).reshape(-1, 3)
    p = np.asarray(pred, float).reshape(-1, 3)
    if p.shape != t.shape:
        raise ValueError(f"pred must have the shape of true {t.shape}, got {p.shape}")
    n = len(t)
    out = {k: np.full(n, np.nan) for k in MRE_KEYS + RMSE_KEYS}
    if std is not None:
        s = np.asarray(std, float).reshape(-1, 3)
        out["coverage_2sigma"] = np.full(n, np.nan)
    for i in range(n):
        if not np.all(np.isfinite(p[i])):
            continue
        m = force_metrics(t[i:i + 1], p[i:i + 1], fmax)
        for k in MRE_KEYS:
            out[k][i] = m[k]
        for k in RMSE_KEYS:
            out[k][i] = m[k] ** 2
        if std is not None and np.all(np.isfinite(s[i])):
            out["coverage_2sigma"][i] = coverage_2sigma(t[i:i + 1], p[i:i + 1], s[i:i + 1])
    return out


def finish(key: str, mean):
    """A mean of per-frame terms -> the metric (RMSE keys: square root; others unchanged)."""
    mean = np.asarray(mean, float)
    return np.sqrt(mean) if key in RMSE_KEYS else mean


def sequence_weights(groups, n_boot: int = N_BOOT, seed: int = 0):
    """groups (N,) sequence labels -> (labels (S,), index (N,) into labels, counts (n_boot, S) of each
    sequence in each resample of S sequences drawn with replacement)."""
    labels, index = np.unique(np.asarray(groups, dtype=str), return_inverse=True)
    if len(labels) == 0:
        raise ValueError("groups must hold at least one sequence label")
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(labels), size=(int(n_boot), len(labels)))
    counts = np.zeros((int(n_boot), len(labels)))
    np.add.at(counts, (np.arange(int(n_boot))[:, None], draws), 1.0)
    return labels, index, counts


def _resampled_means(values, groups, n_boot: int, seed: int) -> tuple[float, np.ndarray]:
    """Mean of finite values (N,) and its bootstrap replicates (n_boot,) resampling the sequences ``groups``."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    if not ok.any():
        return float("nan"), np.full(int(n_boot), np.nan)
    labels, index, counts = sequence_weights(np.asarray(groups)[ok], n_boot, seed)
    if len(labels) < MIN_SEQUENCES:          # one sequence: every resample is the sample itself
        return float(v[ok].mean()), np.full(int(n_boot), np.nan)
    sums = np.bincount(index, weights=v[ok], minlength=len(labels))          # per sequence
    sizes = np.bincount(index, minlength=len(labels)).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        reps = (counts @ sums) / (counts @ sizes)
    return float(v[ok].mean()), reps


def bootstrap_mean_ci(values, groups, key: str = "mre_fc", n_boot: int = N_BOOT, level: float = LEVEL,
                      seed: int = 0) -> dict:
    """Per-frame terms (N,) with sequence labels (N,) -> {"value", "lo", "hi"}: the metric and its percentile
    bootstrap interval at ``level`` over resampled test sequences (NaN terms left out)."""
    if not 0 < level < 1:
        raise ValueError(f"level must lie strictly between 0 and 1, got {level!r}")
    mean, reps = _resampled_means(values, groups, n_boot, seed)
    a = (1 - level) / 2
    fin = reps[np.isfinite(reps)]
    lo, hi = np.quantile(fin, [a, 1 - a]) if len(fin) else (np.nan, np.nan)
    return {"value": float(finish(key, mean)), "lo": float(finish(key, lo)), "hi": float(finish(key, hi))}


def paired_bootstrap(a, b, groups, n_boot: int = N_BOOT, level: float = LEVEL, seed: int = 0) -> dict:
    """Per-frame terms of two methods a, b (N,) on the same frames, sequence labels (N,) -> the difference of
    their means (a − b) with its bootstrap interval over resampled sequences, the two-sided bootstrap p-value
    and ``significant`` (the interval excludes 0). Frames where either term is NaN are left out of both."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"a and b must hold the same frames, got shapes {a.shape} and {b.shape}")
    ok = np.isfinite(a) & np.isfinite(b)
    d = np.where(ok, a - b, np.nan)
    mean, reps = _resampled_means(d, groups, n_boot, seed)
    alpha = (1 - level) / 2
    fin = reps[np.isfinite(reps)]
    if not len(fin):
        return {"diff": mean, "lo": np.nan, "hi": np.nan, "p": np.nan, "significant": False,
                "n_frames": int(ok.sum())}
    lo, hi = np.quantile(fin, [alpha, 1 - alpha])
    p = float(min(1.0, 2 * min(np.mean(fin <= 0), np.mean(fin >= 0))))
    return {"diff": mean, "lo": float(lo), "hi": float(hi), "p": p,
            "significant": bool(lo > 0 or hi < 0), "n_frames": int(ok.sum())}
