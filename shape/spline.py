"""Penalised cubic B-spline (P-spline) fits along a 1-D parameter, with Huber re-weighting."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline

from ._stats import median

_DEGREE = 3


def knot_vector(a: float, b: float, n_intervals: int) -> np.ndarray:
    """Return a clamped cubic knot vector on [a, b] with `n_intervals` equal intervals."""
    inner = np.linspace(a, b, max(int(n_intervals), 1) + 1)
    return np.concatenate([[a] * _DEGREE, inner, [b] * _DEGREE])


def design(t: np.ndarray, knots: np.ndarray, k: int = _DEGREE) -> np.ndarray:
    """Return the dense (len(t), n_basis) B-spline design matrix of degree k at parameters t (clipped to the knots).

    Vectorised Cox-de Boor recursion (The NURBS Book, A2.2) over all parameters at once (basis-major arrays,
    so each recursion step is a few contiguous row operations; the fits build four per reconstructed frame).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    t = np.minimum(np.maximum(t, knots[0]), knots[-1])
    nb = len(knots) - k - 1
    span = np.minimum(np.maximum(np.searchsorted(knots, t, side="right") - 1, k), nb - 1)
    n = len(t)
    N = np.empty((k + 1, n))
    N[0] = 1.0
    left = np.empty((k + 1, n))
    right = np.empty((k + 1, n))
    with np.errstate(divide="ignore", invalid="ignore"):
        for j in range(1, k + 1):
            left[j] = t - knots[span + 1 - j]
            right[j] = knots[span + j] - t
            saved = 0.0
            for r in range(j):
                denom = right[r + 1] + left[j - r]
                temp = N[r] / denom
                temp[~(denom > 0)] = 0.0          # a repeated knot: that basis piece is empty
                N[r] = saved + right[r + 1] * temp
                saved = left[j - r] * temp
            N[j] = saved
    out = np.zeros((n, nb))
    cols = span[:, None] - k + np.arange(k + 1)[None, :]
    np.put_along_axis(out, cols, N.T, axis=1)
    return out


def fit(t, y, knots, lam: float = 1e-3, weights=None, huber: float | None = None, iterations: int = 3,
        B: np.ndarray | None = None):
    """Fit y(t) ((N,) or (N, D)) with a second-difference-penalised cubic B-spline; returns coefficients.

    lam is the penalty relative to the data term (scaled by N / n_basis); huber (in units of the
    residual's robust scale) enables iteratively re-weighted Huber fitting; B a precomputed
    design(t, knots). Returns (n_basis, D).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    y2 = y.reshape(len(t), -1)
    w0 = np.ones(len(t)) if weights is None else np.asarray(weights, dtype=float)
    B = design(t, knots) if B is None else B
    nb = B.shape[1]
    D = _second_difference(knots, nb)
    P = lam * (w0.sum() / nb) * (D.T @ D)
    w = w0.copy()
    for it in range(iterations if huber else 1):
        BW = B * w[:, None]
        coef = np.linalg.solve(BW.T @ B + P + 1e-12 * np.eye(nb), BW.T @ y2)
        if not huber:
            break
        res = np.linalg.norm(y2 - B @ coef, axis=1)
        scale = 1.4826 * median(res[w0 > 0]) + 1e-12
        cut = huber * scale
        w = w0 * np.where(res <= cut, 1.0, cut / np.maximum(res, 1e-300))
    return coef


def _second_difference(knots: np.ndarray, nb: int) -> np.ndarray:
    """Return the cached Greville second-difference matrix for these knots (see _second_difference_uncached).

    The matrix is dimensionless (its rows are scaled by the abscissa spacing), so it depends on the knots only
    through their positions relative to the span: it is cached on the knots mapped onto [0, 1].
    """
    span = float(knots[-1] - knots[0])
    unit = (knots - knots[0]) / span if span > 0 else knots - knots[0]
    key = (nb, tuple(np.round(unit, 9)))
    D = _PENALTY_CACHE.get(key)
    if D is None:
        if len(_PENALTY_CACHE) > 64:
            _PENALTY_CACHE.clear()
        D = _PENALTY_CACHE[key] = _second_difference_uncached(unit, nb)
    return D


_PENALTY_CACHE: dict = {}


def _second_difference_uncached(knots: np.ndarray, nb: int) -> np.ndarray:
    """Return the (nb - 2, nb) second divided differences of coefficients at their Greville abscissae.

    A linear function has zero penalty, so where data are missing (the curve's ends) the fit is linear.
    Scaled by the mean abscissa spacing squared, like plain second differences on uniform knots.
    """
    k = _DEGREE
    xi = np.lib.stride_tricks.sliding_window_view(knots[1:], k)[:nb].mean(axis=1)
    h = np.diff(xi)
    h = np.where(h > 0, h, 1e-12)
    D = np.zeros((nb - 2, nb))
    rows = np.arange(nb - 2)
    D[rows, rows] = 1.0 / h[:-1]
    D[rows, rows + 1] = -1.0 / h[:-1] - 1.0 / h[1:]
    D[rows, rows + 2] = 1.0 / h[1:]
    return D * (np.mean(h) * 2.0 / (h[:-1] + h[1:]))[:, None] * np.mean(h)


def evaluate(t, knots, coef) -> np.ndarray:
    """Evaluate spline coefficients (n_basis, D) at parameters t (clipped to the knots); returns (len(t), D).

    The same values as design(t, knots) @ coef, by de Boor's algorithm (SciPy's BSpline) at a tenth of the cost.
    """
    return _curve(knots, coef)(_clipped(t, knots))


def derivative(t, knots, coef) -> np.ndarray:
    """Evaluate the first derivative d y / d t of the spline at parameters t (clipped to the knots); returns
    (len(t), D)."""
    c = np.asarray(coef, dtype=float).reshape(len(knots) - _DEGREE - 1, -1)
    return _curve(knots, c)(_clipped(t, knots), nu=1)


def _clipped(t, knots) -> np.ndarray:
    return np.clip(np.asarray(t, dtype=float).reshape(-1), knots[0], knots[-1])


def _curve(knots, coef) -> BSpline:
    """The cubic spline of ``coef`` on the clamped ``knots`` (SciPy's fast constructor: only the shapes are
    checked, here)."""
    knots, coef = np.asarray(knots, dtype=float), np.asarray(coef, dtype=float)
    if coef.ndim == 0 or coef.shape[0] != len(knots) - _DEGREE - 1:
        raise ValueError(f"coef must hold one row per basis function ({len(knots) - _DEGREE - 1} for "
                         f"{len(knots)} knots), got shape {coef.shape}")
    return BSpline.construct_fast(knots, coef, _DEGREE)
