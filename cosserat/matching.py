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
        s, steps = np.clip(np.asarray(s0, float), lo, hi), 3
    else:
        dense = np.vstack([np.matmul(_DENSE_POWERS, coef).reshape(-1, 3), positions[-1:]])
        dense_s = np.append((s_nodes[:-1, None] + _DENSE_FRAC[None, :] * h[:, None]).ravel(), s_nodes[-1])
        d2 = np.einsum("ij,ij->i", dense, dense)[None, :] - 2.0 * (points @ dense.T)   # |p - c|² - |p|²
        s, steps = dense_s[np.argmin(d2, axis=1)], 2
    for _ in range(steps):
        k, hk, t = _segment_coordinates(s_nodes, h, s)
        E = _cubic_derivatives(coef, k, hk, t, 2)
        diff = E[:, 0] - points
        grad = np.einsum("ij,ij->i", diff, E[:, 1])
        curv = np.einsum("ij,ij->i", E[:, 1], E[:, 1]) + np.einsum("ij,ij->i", diff, E[:, 2])
        step = np.where(curv > 1e-12, -grad / np.maximum(curv, 1e-12), 0.0)
        s = np.minimum(np.maximum(s + step, lo), hi)
    k, hk, t = _segment_coordinates(s_nodes, h, s)
    E = _cubic_derivatives(coef, k, hk, t, 1)
    t2, t3 = t * t, t * t * t
    w = np.stack([2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2], axis=1)
    dc = E[:, 1]
    tan = dc / np.maximum(np.sqrt(np.einsum("ij,ij->i", dc, dc)), 1e-15)[:, None]
    span = hi - lo
    interior = (s > lo + 1e-9 * span) & (s < hi - 1e-9 * span)
    return Match(s=s, points=E[:, 0], tangents=tan, segment=k, weights=w, interior=interior)


_DENSE_FRAC = np.linspace(0.0, 1.0, _SAMPLES_PER_SEGMENT, endpoint=False)
_DENSE_POWERS = _DENSE_FRAC[:, None] ** np.arange(4.0)[None, :]       # (samples, 4): 1, f, f², f³
_POWERS = np.arange(4.0)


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


def _segment_coordinates(s_nodes, h, s):
    """Segment index k, its length and the local coordinate t in [0, 1] of arc lengths s (inside the curve)."""
    k = np.minimum(np.maximum(np.searchsorted(s_nodes, s, side="right") - 1, 0), len(h) - 1)
    hk = h[k]
    return k, hk, (s - s_nodes[k]) / hk


def _cubic_derivatives(coef, k, hk, t, order):
    """(M, order+1, 3): curve point and its first ``order`` arc-length derivatives at (k, t)."""
    B = np.zeros((len(t), order + 1, 4))
    tp = t[:, None] ** _POWERS
    B[:, 0] = tp
    ih = 1.0 / hk
    B[:, 1, 1:] = tp[:, :3] * _POWERS[1:] * ih[:, None]
    if order > 1:
        B[:, 2, 2] = 2.0 * ih * ih
        B[:, 2, 3] = 6.0 * t * ih * ih
    return np.matmul(B, coef[k])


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
