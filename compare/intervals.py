"""Statistics of the studies: bootstrap confidence intervals over test sequences and paired differences.

The unit of resampling is the **test sequence**, not the frame: frames of one sequence share a trajectory,
a warm start and a reconstruction's systematic errors, so resampling frames would understate the spread.
Every metric here is the mean of a per-frame term (:func:`frame_terms`), taken from the one metric function
(:func:`compare.metrics.force_metrics`) applied to each frame alone with the split's Fmax, so that the mean
of the terms over a set of frames is exactly the metric of that set (MRE; RMSE is the square root of the mean
of its squared terms). Fmax stays that of the whole evaluated split in every resample (docs/conventions.md: one
scalar per split), so a resample changes which errors are averaged, never the normaliser.

Terms may carry several seeds ((n_seeds, N): one row per training / calibration seed); the bootstrap is then
two-stage: each replicate resamples the test sequences and, independently for each method, its seeds, so an
interval covers both what another recording and what another training run would change. With fewer than
MIN_SEQUENCES test sequences no interval is given (a percentile bootstrap over two clusters has three
possible outcomes) and nothing is called significant.

All functions are seeded and vectorised: a bootstrap draws (n_boot, n_sequences) sequence counts and
(n_boot, n_seeds) seed counts once and forms every resampled mean as one weighted sum.
"""
from __future__ import annotations

import numpy as np

from .metrics import coverage_2sigma, force_metrics

__all__ = ["frame_terms", "sequence_weights", "bootstrap_mean_ci", "paired_bootstrap", "N_BOOT", "LEVEL"]

N_BOOT = 2000        # bootstrap resamples
LEVEL = 0.95         # confidence level of every interval
MIN_SEQUENCES = 5    # fewer test sequences than this: no interval (NaN), never "significant"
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


def _as_runs(values) -> np.ndarray:
    """Terms (N,) or (n_seeds, N) -> (n_seeds, N) float."""
    v = np.asarray(values, float)
    if v.ndim == 1:
        v = v[None]
    if v.ndim != 2:
        raise ValueError(f"terms must have shape (N,) or (n_seeds, N), got {v.shape}")
    return v


def _sums(v: np.ndarray, index: np.ndarray, n_seq: int) -> tuple[np.ndarray, np.ndarray]:
    """(n_seeds, N) terms, frame -> sequence index -> (sums, counts) of the finite terms, each (n_seeds, S)."""
    ok = np.isfinite(v)
    sums = np.stack([np.bincount(index, weights=np.where(o, r, 0.0), minlength=n_seq) for r, o in zip(v, ok)])
    counts = np.stack([np.bincount(index, weights=o.astype(float), minlength=n_seq) for o in ok])
    return sums, counts


def _seed_counts(n_seeds: int, n_boot: int, rng) -> np.ndarray:
    """(n_boot, n_seeds) multiplicities of the seeds in each resample (all ones for a single seed)."""
    if n_seeds == 1:
        return np.ones((n_boot, 1))
    draws = rng.integers(0, n_seeds, size=(n_boot, n_seeds))
    w = np.zeros((n_boot, n_seeds))
    np.add.at(w, (np.arange(n_boot)[:, None], draws), 1.0)
    return w


def _replicates(runs: list, groups, n_boot: int, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Two-stage bootstrap of the means of several methods' terms on the same frames.

    ``runs``: one (n_seeds_m, N) array per method. Each replicate draws the test sequences with replacement
    (the same draw for every method: paired) and, per method, its seeds with replacement. Returns the point
    means (M,) (over all finite seed-frame terms), the replicates (n_boot, M) and the number of sequences.
    """
    groups = np.asarray(groups)
    labels, index, seq_counts = sequence_weights(groups, n_boot, seed)
    rng = np.random.default_rng([seed, 1])
    means, reps = [], []
    for v in runs:
        sums, counts = _sums(v, index, len(labels))
        total = counts.sum()
        means.append(sums.sum() / total if total else np.nan)
        w = _seed_counts(len(v), int(n_boot), rng)
        num = np.einsum("bs,sq,bq->b", w, sums, seq_counts)
        den = np.einsum("bs,sq,bq->b", w, counts, seq_counts)
        with np.errstate(invalid="ignore", divide="ignore"):
            reps.append(np.where(den > 0, num / den, np.nan))
    return np.array(means, float), np.stack(reps, axis=1), len(labels)


def bootstrap_mean_ci(values, groups, key: str = "mre_fc", n_boot: int = N_BOOT, level: float = LEVEL,
                      seed: int = 0) -> dict:
    """Per-frame terms (N,) or (n_seeds, N) with sequence labels (N,) -> {"value", "lo", "hi"}: the metric over
    every finite term and its percentile bootstrap interval at ``level``, resampling test sequences (and seeds,
    if several); NaN terms left out, no interval from fewer than MIN_SEQUENCES sequences."""
    if not 0 < level < 1:
        raise ValueError(f"level must lie strictly between 0 and 1, got {level!r}")
    v = _as_runs(values)
    if v.shape[1] != len(np.asarray(groups)):
        raise ValueError(f"values hold {v.shape[1]} frames, groups {len(np.asarray(groups))}")
    if not np.isfinite(v).any():
        return {"value": float("nan"), "lo": float("nan"), "hi": float("nan")}
    means, reps, n_seq = _replicates([v], groups, n_boot, seed)
    fin = reps[:, 0][np.isfinite(reps[:, 0])]
    a = (1 - level) / 2
    lo, hi = np.quantile(fin, [a, 1 - a]) if len(fin) and n_seq >= MIN_SEQUENCES else (np.nan, np.nan)
    return {"value": float(finish(key, means[0])), "lo": float(finish(key, lo)), "hi": float(finish(key, hi))}


def paired_bootstrap(a, b, groups, n_boot: int = N_BOOT, level: float = LEVEL, seed: int = 0) -> dict:
    """Per-frame terms of two methods, (N,) or (n_seeds, N) each, on the same frames with sequence labels (N,)
    -> the difference of their means (a − b) with its bootstrap interval (the same resampled sequences for both,
    each method's seeds resampled on their own), the two-sided bootstrap p-value and ``significant`` (the
    interval excludes 0). Only frames where both methods have a finite term in some seed count, for both."""
    a, b = _as_runs(a), _as_runs(b)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b must hold the same frames, got {a.shape[1]} and {b.shape[1]}")
    ok = np.isfinite(a).any(axis=0) & np.isfinite(b).any(axis=0)
    a, b = np.where(ok, a, np.nan), np.where(ok, b, np.nan)
    out = {"diff": float("nan"), "lo": float("nan"), "hi": float("nan"), "p": float("nan"),
           "significant": False, "n_frames": int(ok.sum())}
    if not ok.any():
        return out
    means, reps, n_seq = _replicates([a, b], groups, n_boot, seed)
    out["diff"] = float(means[0] - means[1])
    d = reps[:, 0] - reps[:, 1]
    fin = d[np.isfinite(d)]
    if not len(fin) or n_seq < MIN_SEQUENCES:
        return out
    alpha = (1 - level) / 2
    lo, hi = np.quantile(fin, [alpha, 1 - alpha])
    p = float(min(1.0, 2 * min(np.mean(fin <= 0), np.mean(fin >= 0))))
    return dict(out, lo=float(lo), hi=float(hi), p=p, significant=bool(lo > 0 or hi < 0))
