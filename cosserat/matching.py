"""Point-to-curve matching: observed points with unknown arc length against a model centreline.

The model curve is the cubic Hermite interpolant of node positions and tangents, so its points are linear
in the node quantities and their Jacobians carry over with the same weights.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .solution import hermite

_SAMPLES_PER_SEGMENT = 8


@dataclass
class Match:
    """Closest curve points: arc length s (M,), curve points (M, 3), unit tangents (M, 3), segment k (M,),
    Hermite weights (M, 4) and whether each match lies strictly inside the curve (M,) bool."""

    s: np.ndarray
    points: np.ndarray
    tangents: np.ndarray
    segment: np.ndarray
    weights: np.ndarray
    interior: np.ndarray


def closest_points(s_nodes: np.ndarray, positions: np.ndarray, tangents: np.ndarray,
                   points: np.ndarray, s0: np.ndarray | None = None) -> Match:
    """Match points (M, 3) m to the Hermite curve of nodes (K,), (K, 3), (K, 3): the nearest curve point of each.

    A dense sampling finds the nearest span, two Newton steps on (c(s) - p)·c'(s) = 0 refine it; arc
    lengths are clamped to [s_0, s_K-1]. With ``s0`` (M,) m, the previous match of a curve that has barely
    moved, the dense search is skipped and three Newton steps start there. Works on the per-segment cubic
    coefficients, so each stage is a few whole-array operations (this runs several times per fit iteration).
    """
    coef, h = _segment_cubics(s_nodes, positions, tangents)
    lo, hi = s_nodes[0], s_nodes[-1]
    if s0 is not None:
        s, steps = np.minimum(np.maximum(np.asarray(s0, float), lo), hi), 3
    else:
        dense = np.concatenate([np.matmul(_DENSE_POWERS, coef).reshape(-1, 3), positions[-1:]])
        j = np.argmin(np.einsum("ij,ij->i", dense, dense) - 2.0 * (points @ dense.T), axis=1)  # |p - c|² - |p|²
        k = np.minimum(j // _SAMPLES_PER_SEGMENT, len(h) - 1)
        s = np.minimum(s_nodes[k] + (j - k * _SAMPLES_PER_SEGMENT) * (h[k] / _SAMPLES_PER_SEGMENT), hi)
        steps = 2
    inner = s_nodes[1:-1]
    for _ in range(steps):
        k = np.searchsorted(inner, s, side="right")
        a, hk = coef[k], h[k]
        t = ((s - s_nodes[k]) / hk)[:, None]
        c, d1, d2 = _cubic_at(a, t, 2)
        diff = c - points
        grad = np.einsum("ij,ij->i", diff, d1)
        curv = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", diff, d2)
        step = np.where(curv > 1e-12 * hk * hk, -grad / np.maximum(curv, 1e-300), 0.0) * hk   # Newton in t
        s = np.minimum(np.maximum(s + step, lo), hi)
    k = np.searchsorted(inner, s, side="right")
    t1 = (s - s_nodes[k]) / h[k]
    c, d1 = _cubic_at(coef[k], t1[:, None], 1)
    t2, t3 = t1 * t1, t1 * t1 * t1
    w = np.stack([2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t1, -2 * t3 + 3 * t2, t3 - t2], axis=1)
    tan = d1 / np.maximum(np.sqrt(np.einsum("ij,ij->i", d1, d1)), 1e-300)[:, None]
    span = hi - lo
    interior = (s > lo + 1e-9 * span) & (s < hi - 1e-9 * span)
    return Match(s=s, points=c, tangents=tan, segment=k, weights=w, interior=interior)


def _cubic_at(a, t, order):
    """Curve point and its first ``order`` derivatives with respect to t (Horner) of per-point cubics a (M, 4, 3)
    at local coordinates t (M, 1)."""
    a1, a2, a3 = a[:, 1], a[:, 2], a[:, 3]
    c = a[:, 0] + t * (a1 + t * (a2 + t * a3))
    d1 = a1 + t * (2.0 * a2 + 3.0 * t * a3)
    if order == 1:
        return c, d1
    return c, d1, 2.0 * a2 + 6.0 * t * a3


_DENSE_FRAC = np.linspace(0.0, 1.0, _SAMPLES_PER_SEGMENT, endpoint=False)
_DENSE_POWERS = _DENSE_FRAC[:, None] ** np.arange(4.0)[None, :]       # (samples, 4): 1, f, f², f³


def _segment_cubics(s_nodes, positions, tangents):
    """Per-segment coefficients (K-1, 4, 3) of c = a0 + a1 t + a2 t² + a3 t³ (t in [0, 1]) and lengths h."""
    h = np.diff(s_nodes)
    p0, p1 = positions[:-1], positions[1:]
    m0, m1 = h[:, None] * tangents[:-1], h[:, None] * tangents[1:]
    d = p1 - p0
    coef = np.empty((len(h), 4, 3))
    coef[:, 0], coef[:, 1] = p0, m0
    coef[:, 2] = 3.0 * d - 2.0 * m0 - m1
    coef[:, 3] = m0 + m1 - 2.0 * d
    return coef, h


def points_at(s_nodes: np.ndarray, positions: np.ndarray, tangents: np.ndarray, s: np.ndarray) -> Match:
    """Curve points at given arc lengths s (M,) m: fixed correspondences, matched point to line (the
    tangential offset is left out, so a guess that ignores the rod's extension does not bias the fit)."""
    s = np.clip(np.asarray(s, dtype=float), s_nodes[0], s_nodes[-1])
    c, dc, k, w, _ = hermite(s_nodes, positions, tangents, s)
    t = dc / np.maximum(np.linalg.norm(dc, axis=1, keepdims=True), 1e-15)
    return Match(s=s, points=c, tangents=t, segment=k, weights=w, interior=np.ones(len(s), bool))


def chord_arclength(points: np.ndarray, length: float) -> np.ndarray:
    """Arc-length guess (M,) m for ordered points (M, 3): cumulative chord from the first point, capped at length."""
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    return np.minimum(chord + np.linalg.norm(points[0]), length)


def matched_jacobian(match: Match, s_nodes: np.ndarray, dP: np.ndarray, dT: np.ndarray) -> np.ndarray:
    """Jacobian (M, 3, n) of the matched curve points at fixed arc length, from node Jacobians (K, 3, n)."""
    k, w = match.segment, match.weights
    h = (s_nodes[k + 1] - s_nodes[k])[:, None, None]
    return (w[:, 0, None, None] * dP[k] + w[:, 1, None, None] * h * dT[k]
            + w[:, 2, None, None] * dP[k + 1] + w[:, 3, None, None] * h * dT[k + 1])
