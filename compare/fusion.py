"""Precision-weighted fusion of two Gaussian force estimates, and the calibration of a reported variance.

The hybrid methods (compare/methods/hybrid.py) fuse the physics estimate, with its full 3x3 covariance, and a
network's Gaussian-head estimate (a variance per axis), frame by frame:

    Sigma = (Sigma_p^-1 + Sigma_n^-1)^-1,   F = Sigma (Sigma_p^-1 F_p + Sigma_n^-1 F_n),

so the physics decides the directions its covariance says it observes and the network the others (the
eigenvectors of Sigma_p with large eigenvalues: along the backbone). Frames without a trusted physics
estimate get the network alone, with its variance.
"""
from __future__ import annotations

import numpy as np

from softforce.error_model import coverage_2sigma  # noqa: F401  (the one coverage; used by the hybrids)

#: two-sided 95 % point of the standard normal: 2-sigma coverage is about 0.95 when a variance is honest
Z95 = 1.959964


def fuse_gaussian(force_p: np.ndarray, cov_p: np.ndarray, valid_p: np.ndarray, mean_n: np.ndarray,
                  var_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Physics (T,3) N, (T,3,3) N^2, valid (T,) and network mean (T,3) N, variance (T,3) N^2 -> fused
    (force (T,3) N, covariance (T,3,3) N^2); where the physics is not valid (or not finite) the network alone."""
    fp, cp = np.asarray(force_p, float).reshape(-1, 3), np.asarray(cov_p, float).reshape(-1, 3, 3)
    fn, vn = np.asarray(mean_n, float).reshape(-1, 3), np.asarray(var_n, float).reshape(-1, 3)
    if not (len(fp) == len(cp) == len(fn) == len(vn) == len(np.ravel(valid_p))):
        raise ValueError(f"fuse_gaussian needs the same number of frames, got {len(fp)}, {len(cp)}, {len(fn)}, "
                         f"{len(vn)}, {len(np.ravel(valid_p))}")
    if np.any(~(vn > 0)):
        raise ValueError("the network's variances must be positive and finite")
    use = np.asarray(valid_p, bool).reshape(-1) & np.all(np.isfinite(fp), 1) & np.all(np.isfinite(cp), (1, 2))
    force, cov = fn.copy(), np.zeros((len(fn), 3, 3))
    cov[:, [0, 1, 2], [0, 1, 2]] = vn
    if use.any():
        # the same fusion in its update form, which needs no inverse of Sigma_p (singular where the physics
        # pins a direction, e.g. on the plate): K = Sigma_p (Sigma_p + Sigma_n)^-1, F = F_p + K (F_n - F_p),
        # Sigma = (I - K) Sigma_p; Sigma_p + Sigma_n is positive definite since Sigma_n is
        p, n = cp[use], cov[use]
        K = np.swapaxes(np.linalg.solve(p + n, np.swapaxes(p, 1, 2)), 1, 2)
        force[use] = fp[use] + np.einsum("nij,nj->ni", K, fn[use] - fp[use])
        cov_f = p - K @ p
        cov[use] = 0.5 * (cov_f + np.swapaxes(cov_f, 1, 2))
    return force, cov


def variance_scale(errors: np.ndarray, variance: np.ndarray, coverage: float = 0.95) -> np.ndarray:
    """Held-out errors (N,3) N and reported variances (N,3) N^2 -> per-axis factor (3,) on the variance
    that makes the central ``coverage`` of |error| / sigma fall within 1.96 sigma (NaN rows ignored)."""
    e, v = np.asarray(errors, float).reshape(-1, 3), np.asarray(variance, float).reshape(-1, 3)
    ok = np.all(np.isfinite(e), 1) & np.all(np.isfinite(v) & (v > 0), 1)
    if ok.sum() < 10:
        raise ValueError(f"variance_scale needs at least 10 finite held-out frames, got {int(ok.sum())}")
    z = np.abs(e[ok]) / np.sqrt(v[ok])
    return (np.quantile(z, coverage, axis=0) / Z95) ** 2
