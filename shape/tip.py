"""Locate the tip centre from where the silhouette ends: a model of the visible end cap (flat disc or
hemisphere of the rod radius), optionally cut by a contact plane, is slid along the curve until its
projected far end meets the observed silhouette end (locate_tip); a flat end face turned towards the viewer
has its projected outline fitted to the silhouette's edge instead (fit_end_face)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosserat.newton import damped_step


def _unit_sphere(n: int = 192) -> np.ndarray:
    """Return (n, 3) nearly uniform unit vectors (Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = np.pi * (1 + 5 ** 0.5) * k
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


_SPHERE = _unit_sphere()
_RING = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
_RING_S = np.array([0.0, 0.5, 1.0, 1.5, 2.0])     # ring positions behind the end, in radii
_HEMI = _SPHERE[_SPHERE[:, 2] >= 0]                # hemisphere towards +z (the tangent)


def cap_points(centres: np.ndarray, tangents: np.ndarray, r: float, cap: str) -> np.ndarray:
    """Return (C, M, 3) surface points of the last two radii of rods ending at centres (C, 3) with tangents (C, 3)."""
    t = tangents / np.linalg.norm(tangents, axis=1, keepdims=True)
    helper = np.where(np.abs(t[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    a = np.cross(t, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(t, a)
    cos, sin = np.cos(_RING), np.sin(_RING)
    circle = cos[None, :, None] * a[:, None, :] + sin[None, :, None] * b[:, None, :]        # (C, 48, 3)
    rings = (centres[:, None, None, :] - (_RING_S[None, :, None, None] * r) * t[:, None, None, :]
             + r * circle[:, None, :, :]).reshape(len(centres), -1, 3)
    if cap != "round":
        return rings
    h = _HEMI
    hemi = centres[:, None, :] + r * (h[None, :, 0:1] * a[:, None, :] + h[None, :, 1:2] * b[:, None, :]
                                      + h[None, :, 2:3] * t[:, None, :])
    return np.concatenate([rings, hemi], axis=1)


def overshoot(centres, tangents, r, cap, K, direction_uv, plane=None) -> np.ndarray:
    """Return (C,) pixels by which each visible cap's projection reaches past its centre's along direction_uv.

    Points behind the plane (point, unit normal) are hidden; NaN where nothing of a cap is visible.
    """
    centres = np.atleast_2d(np.asarray(centres, dtype=float))
    tangents = np.atleast_2d(np.asarray(tangents, dtype=float))
    X = cap_points(centres, tangents, r, cap)
    uvw = X @ K.T
    uv = uvw[..., :2] / uvw[..., 2:3]
    cw = centres @ K.T
    cuv = cw[:, :2] / cw[:, 2:3]
    reach = (uv - cuv[:, None, :]) @ direction_uv
    if plane is not None:
        reach = np.where((X - plane[0]) @ plane[1] >= 0.0, reach, -np.inf)
    out = reach.max(axis=1)
    out[~np.isfinite(out)] = np.nan
    return out


def locate_tip(P: np.ndarray, t: np.ndarray, uv_end: np.ndarray, direction_uv: np.ndarray, r: float,
               cap: str, K: np.ndarray, plane=None) -> int:
    """Return the index into the dense curve (P (N, 3) in C at parameters t, px) of the tip centre.

    The centre is the last curve point whose cap model, projected, does not reach past the observed
    silhouette end uv_end along direction_uv (unit image tangent at the end). With a plane (pass it
    only when the tip is seen touching it) the cap is cut by the plane and may not lie behind it.
    """
    uvw = P @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    along = (uv - uv_end) @ direction_uv          # <= 0 on the curve before the end
    reach_px = 3.0 * r * K[0, 0] / P[-1, 2] + 3.0
    cand = np.flatnonzero(along >= -reach_px)
    if cand.size < 2:
        return len(P) - 1
    idx = cand[:: max(1, cand.size // 24)]
    if plane is None:
        free = _gaps(P, idx, along, r, cap, K, direction_uv, None)
        return _interpolate(idx, free, _last_crossing(free))
    cut = _gaps(P, idx, along, r, cap, K, direction_uv, plane)
    cut[(P[idx] - plane[0]) @ plane[1] < -1e-4] = np.inf     # the tip cannot be inside the plate
    return _interpolate(idx, cut, _last_crossing(cut))


def _gaps(P, idx, along, r, cap, K, direction_uv, plane) -> np.ndarray:
    """Return, per candidate centre P[idx], how far (px) its projected cap reaches past the observed end."""
    tan = P[np.minimum(idx + 1, len(P) - 1)] - P[np.maximum(idx - 1, 0)]
    ov = overshoot(P[idx], tan, r, cap, K, direction_uv, plane)
    return np.where(np.isfinite(ov), along[idx] + ov, np.inf)


def _last_crossing(gaps: np.ndarray) -> int:
    """Return the index of the last candidate whose cap does not reach past the end (0 if none)."""
    ok = np.flatnonzero(gaps <= 0.0)
    return int(ok[-1]) if ok.size else 0


def _interpolate(idx: np.ndarray, gaps: np.ndarray, j: int) -> int:
    """Return the dense-curve index where the gap crosses zero between candidates j and j + 1."""
    if j + 1 < len(idx) and np.isfinite(gaps[j + 1]) and gaps[j] <= 0.0 < gaps[j + 1]:
        w = -gaps[j] / (gaps[j + 1] - gaps[j])
        return int(round(idx[j] + w * (idx[j + 1] - idx[j])))
    return int(idx[j])


# ---- the flat end face's outline -------------------------------------------------------------------------------
# A flat end face of radius r seen at angle phi to its axis projects to an ellipse about the tip centre: semi-major
# a = r f / z across the projected axis, semi-minor a |cos phi| along it. The silhouette's end is the union of that
# ellipse and the tube behind it, a strip of half-width a along the projected axis, whose sides touch the ellipse at
# its major vertices. Fitting that outline to the silhouette's edge reads the projected tip centre and |cos phi| from
# the image alone; the near-head-on face, where the skeleton runs through the disc instead of turning to its centre,
# is where it matters most.

FACE_MIN_PX = 8.0          # px: a face of smaller projected radius is not fitted (its 0.3 px edge steps leave the tilt open)
FACE_MAJOR_TOL = 0.15      # the semi-major may move this fraction from the rod radius projected at the tip's depth
FACE_RMS_PX = 0.5          # px: a fit whose robust (MAD) RMS residual on the rim exceeds this does not describe it
_FACE_SCALE = 0.5          # px: scale of the robust losses of the edge residuals (pixel quantisation ~0.3 px)
_FACE_STARTS = ([(k * np.pi / 4, q) for k in range(8) for q in (0.3, 0.8)]      # (axis turn rad, b / a)
                + [(0.0, 0.05), (np.pi, 0.05)])                                 # a face seen edge-on
_FACE_ITER = 30
_FACE_RTOL = 1e-4    # a step that lowers the cost by less than this fraction ends the fit (sub-0.01 px moves)
_FACE_PRUNE, _FACE_KEEP = 3, 3     # after this many steps only the best few starts go on


@dataclass(frozen=True)
class EndFace:
    """A flat end face's projected outline: centre (2,) px, unit image axis (2,) (the projected rod tangent,
    pointing out of the rod), semi-minor and semi-major axes px, and the robust RMS residual px of the rim's edge
    points (the far half, beyond the major axis)."""

    centre: np.ndarray
    axis: np.ndarray
    minor: float
    major: float
    rms: float

    @property
    def cos_view(self) -> float:
        """|cos| of the angle between the rod axis and the viewing ray at the tip (1: seen head-on)."""
        return self.minor / self.major

    def inside(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Return whether each (..., 2) pixel position lies inside the face ellipse with both semi-axes shrunk
        by margin px (all False when that leaves none)."""
        b, a = self.minor - margin, self.major - margin
        d = np.asarray(uv, dtype=float) - self.centre
        if b <= 0.0 or a <= 0.0:
            return np.zeros(d.shape[:-1], dtype=bool)
        x = d @ self.axis
        y = d @ np.array([-self.axis[1], self.axis[0]])
        return (x / b) ** 2 + (y / a) ** 2 <= 1.0


def outline_distance(P: np.ndarray, params: np.ndarray, jacobian: bool = False):
    """Return (S, M) signed distances px (negative inside) of edge points P (M, 2) from the outlines of S faces,
    and with jacobian=True also their (S, M, 5) derivatives by the parameters.

    params (S, 5): centre u, v px, axis angle rad (the tube lies towards -axis), semi-minor b and semi-major a px.
    The ellipse's distance is first order (F / |grad F|); the tube is the half-strip |y| <= a behind the centre.
    """
    cos, sin = np.cos(params[:, 2:3]), np.sin(params[:, 2:3])
    du, dv = P[None, :, 0] - params[:, 0:1], P[None, :, 1] - params[:, 1:2]
    x, y = du * cos + dv * sin, dv * cos - du * sin
    b, a = params[:, 3:4], params[:, 4:5]
    ib2, ia2 = 1.0 / (b * b), 1.0 / (a * a)
    Fx, Fy = x * ib2, y * ia2                                   # half the gradient of F = x²/b² + y²/a² - 1
    ig = 0.5 / (np.sqrt(Fx * Fx + Fy * Fy) + 1e-12)             # 1 / |grad F|
    F = x * Fx + y * Fy - 1.0
    ell = F * ig
    side = np.abs(y) - a
    strip = np.maximum(side, x)
    r = np.minimum(ell, strip)
    if not jacobian:
        return r
    on_ell, on_side = ell <= strip, side > x
    ig3 = 4.0 * ig ** 3                                          # d ig = -ig3 (Fx dFx + Fy dFy)
    gx = np.where(on_ell, 2.0 * Fx * ig - F * ig3 * Fx * ib2, ~on_side)            # d r / d x
    gy = np.where(on_ell, 2.0 * Fy * ig - F * ig3 * Fy * ia2, on_side * np.sign(y))
    gb = np.where(on_ell, (2.0 * F * ig3 * ib2 - 2.0 * ig) * x * Fx / b, 0.0)
    ga = np.where(on_ell, (2.0 * F * ig3 * ia2 - 2.0 * ig) * y * Fy / a, -1.0 * on_side)
    return r, np.stack([-gx * cos + gy * sin, -gx * sin - gy * cos, gx * y - gy * x, gb, ga], axis=-1)


def fit_end_face(edge_uv, centre_uv, direction_uv, major_px: float) -> EndFace | None:
    """Fit a flat end face's outline (an ellipse and the tube behind it) to the silhouette edge points edge_uv
    (M, 2) px near the tip; return the EndFace, or None when no outline fits.

    centre_uv (2,) px and direction_uv (2,) (image tangent at the tip) start the fit, major_px (the rod radius
    projected at the tip's depth) the semi-major axis, which may move within FACE_MAJOR_TOL of it (that depth is
    uncertain); 18 starts over the axis angle and the face's tilt (a head-on face is nearly a circle whose axis
    the curve's tangent may miss).

    >>> t = np.linspace(0, np.pi, 60); a, b = 10.0, 6.0                   # far half of a face tilted |cos| 0.6
    >>> rim = np.stack([50 + b * np.sin(t), 40 + a * np.cos(t)], 1)       # axis +u, centre (50, 40)
    >>> sides = np.concatenate([np.stack([50 - s, 40 + k * a + 0 * s], 1) for k in (-1, 1) for s in [np.linspace(0.5, 8, 16)]])
    >>> face = fit_end_face(np.concatenate([rim, sides]), (47.0, 42.0), (1.0, 0.3), 10.5)
    >>> np.round(face.centre, 2).tolist(), round(face.cos_view, 2), round(face.major, 2)
    ([50.0, 40.0], 0.6, 10.0)
    """
    P = np.asarray(edge_uv, dtype=float).reshape(-1, 2)
    a0 = float(major_px)
    if a0 < FACE_MIN_PX or len(P) < 12:
        return None
    c0, d0 = np.asarray(centre_uv, dtype=float), np.asarray(direction_uv, dtype=float)
    th0 = float(np.arctan2(d0[1], d0[0]))
    p = np.array([[c0[0], c0[1], th0 + dth, q * a0, a0] for dth, q in _FACE_STARTS])
    a_range = ((1.0 - FACE_MAJOR_TOL) * a0, (1.0 + FACE_MAJOR_TOL) * a0)
    cost = _face_cost(outline_distance(P, p))
    lam = np.full(len(p), 1e-2)
    for _ in range(_FACE_PRUNE):
        p, cost, lam = _face_step(P, p, cost, lam, a_range)
    keep = np.argsort(cost)[:_FACE_KEEP]                        # the most promising starts go on
    p, cost = _face_descend(P, p[keep], cost[keep], lam[keep], a_range, "huber")
    # the tube's outline is only straight behind a face seen obliquely: refine the best start under a redescending
    # (Cauchy) loss, which lets the face's rim, not a bent tube sticking out beside it, place the ellipse
    p = p[[int(np.argmin(cost))]]
    p, _ = _face_descend(P, p, _face_cost(outline_distance(P, p), "cauchy"), np.full(1, 1e-2), a_range, "cauchy")
    best = p[0]
    axis = np.array([np.cos(best[2]), np.sin(best[2])])
    rim = (P - best[:2]) @ axis >= 0.0                  # the rim's far half; the tube beside it may be bent
    if rim.sum() < 8:
        return None
    rms = 1.4826 * float(np.median(np.abs(outline_distance(P[rim], best[None])[0])))
    if rms > FACE_RMS_PX:
        return None
    return EndFace(centre=best[:2].copy(), axis=axis, minor=float(best[3]), major=float(best[4]), rms=rms)


def _face_descend(P, p, cost, lam, a_range, loss: str):
    """Run _face_step on every start until it settles (an accepted step gains less than _FACE_RTOL of the cost, or
    the damping exceeds 1e6) or _FACE_ITER steps; return (p, cost)."""
    active = np.ones(len(p), dtype=bool)
    for _ in range(_FACE_ITER):
        i = np.flatnonzero(active)
        if i.size == 0:
            break
        p_new, c_new, lam[i] = _face_step(P, p[i], cost[i], lam[i], a_range, loss)
        settled = ((c_new < cost[i]) & (cost[i] - c_new <= _FACE_RTOL * cost[i])) | (lam[i] > 1e6)
        p[i], cost[i] = p_new, c_new
        active[i[settled]] = False
    return p, cost


def _face_step(P, p, cost, lam, a_range, loss: str = "huber"):
    """One Levenberg-Marquardt step (IRLS under `loss`, Marquardt's scaling: cosserat.newton.damped_step) of every
    start; a start whose cost does not drop keeps its parameters and raises its damping. The semi-major stays in a_range, the semi-minor in [0.02, 1] of it."""
    r, J = outline_distance(P, p, jacobian=True)
    JWt = (J * _face_weights(r, loss)[..., None]).transpose(0, 2, 1)
    trial = p - damped_step(JWt @ J, JWt @ r[..., None], lam, jitter=1e-9)[..., 0]
    trial[:, 4] = np.clip(trial[:, 4], *a_range)
    trial[:, 3] = np.clip(trial[:, 3], 0.02 * trial[:, 4], trial[:, 4])
    c_new = _face_cost(outline_distance(P, trial), loss)
    better = c_new < cost
    p, cost = np.where(better[:, None], trial, p), np.where(better, c_new, cost)
    return p, cost, np.where(better, lam * 0.3, lam * 10.0)


def _face_weights(r: np.ndarray, loss: str) -> np.ndarray:
    """Return IRLS weights of residuals r px under the Huber or Cauchy loss of scale _FACE_SCALE px."""
    if loss == "cauchy":
        return 1.0 / (1.0 + (r / _FACE_SCALE) ** 2)
    return np.minimum(1.0, _FACE_SCALE / np.maximum(np.abs(r), 1e-12))


def _face_cost(r: np.ndarray, loss: str = "huber") -> np.ndarray:
    """Return (S,) costs of (S, M) residuals px under the Huber or Cauchy loss of scale _FACE_SCALE px."""
    c = _FACE_SCALE
    if loss == "cauchy":
        return (0.5 * c * c * np.log1p((r / c) ** 2)).sum(axis=1)
    s = np.abs(r)
    return np.where(s <= c, 0.5 * s * s, c * (s - 0.5 * c)).sum(axis=1)
