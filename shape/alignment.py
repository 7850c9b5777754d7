"""Relative inverse depth (DPT-like, affine-invariant) -> metric z-depth, from the rig's known anchors.

Model: 1 / z = a * rel + b. Anchors: pixels of the calibrated plate plane (RANSAC finds which pixels
really are the plate), the rod's first few millimetres at the calibrated base, and optionally the
rod-length prior. The fit is a robust (Huber) weighted least-squares.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from rigdata.geometry import ray_capsule

from cosserat.validation import as_positive, as_vector

from ._checks import as_depth, as_intrinsics, as_mask, as_rotation
from ._stats import median, percentiles
from .camera import rays_of


@dataclass(frozen=True)
class DepthAlignment:
    """Fitted affine map of relative inverse depth to metric inverse depth: 1/z = scale * rel + shift."""

    scale: float
    shift: float
    n_plane: int      # plate pixels used (RANSAC inliers)
    n_base: int       # rod pixels at the base used
    rms: float        # weighted RMS residual in inverse depth (1/m)

    def apply(self, rel: np.ndarray) -> np.ndarray:
        """Return metric z-depth (m) for a relative inverse-depth image (NaN where 1/z <= 0)."""
        inv = self.scale * np.asarray(rel, dtype=float) + self.shift
        with np.errstate(divide="ignore", invalid="ignore"):
            z = 1.0 / inv
        z[~(inv > 0)] = np.nan
        return z


def align_relative_depth(rel_inv_depth, mask, K, *, plane=None, R_CB=None, t_CB=None, rod_radius=0.01,
                         plane_mask=None, rod_length=None, base_uv=None, seed=0, reach=0.3) -> np.ndarray:
    """Return metric z-depth (H, W) in metres from relative inverse depth, fitted on the rig's anchors.

    rel_inv_depth (H, W) (larger = nearer); mask (H, W) rod mask; K (3, 3); plane (point_C, normal_C)
    of the plate; R_CB, t_CB the base pose (x_C = R_CB x_B + t_CB) for the base anchor; optional
    plane_mask restricts the plate pixels; rod_length (m) refines the scale with the length prior;
    reach (m): only plane points this close to the base count as plate candidates.
    """
    fit = fit_depth_alignment(rel_inv_depth, mask, K, plane=plane, R_CB=R_CB, t_CB=t_CB, rod_radius=rod_radius,
                              plane_mask=plane_mask, rod_length=rod_length, base_uv=base_uv, seed=seed,
                              reach=reach)
    if not fit.scale > 0:
        raise ValueError(f"rel_inv_depth must grow towards the camera (larger = nearer, as inverse depth): on the "
                         f"anchors it falls (1/z = {fit.scale:.3g} rel + {fit.shift:.3g}); negated, or a depth "
                         f"instead of an inverse depth?")
    return fit.apply(rel_inv_depth)


def fit_depth_alignment(rel_inv_depth, mask, K, *, plane=None, R_CB=None, t_CB=None, rod_radius=0.01,
                        plane_mask=None, rod_length=None, base_uv=None, seed=0,
                        reach=0.3) -> DepthAlignment:
    """Fit 1/z = a * rel + b on the plate and base anchors; returns a DepthAlignment (see align_relative_depth)."""
    mask = as_mask("mask", mask)
    rel = as_depth("rel_inv_depth", np.where(np.isfinite(rel_inv_depth), rel_inv_depth, np.nan) + 0.0,
                   mask.shape) if np.ndim(rel_inv_depth) == 2 else None
    if rel is None:
        raise ValueError(f"rel_inv_depth must be a 2-D (H, W) array, got shape {np.shape(rel_inv_depth)}")
    rel = np.asarray(rel_inv_depth, dtype=float)          # keep negative values: relative, not metric
    K = as_intrinsics("K", K)
    r = as_positive("rod_radius", rod_radius, allow_zero=True)
    xs, ys, ws, uvs = [], [], [], []
    n_plane = n_base = 0
    base = None
    if R_CB is not None and t_CB is not None:
        xb, yb, ub = _base_samples(rel, mask, K, as_rotation("R_CB", R_CB), as_vector("t_CB", t_CB, 3), r)
        if xb.size:
            base = (median(xb), median(yb))
    if plane is not None:
        centre = None if t_CB is None else as_vector("t_CB", t_CB, 3)
        xp, yp, up = _plane_samples(rel, mask, K, plane, plane_mask, seed, centre, reach)
        if xp.size:
            finite = rel[np.isfinite(rel)]
            x_ref = finite[::max(1, finite.size // 5000)]
            keep, n_down = _ransac_affine(xp, yp, np.random.default_rng(seed), x_all=x_ref, uv=up, anchor=base)
            _check_order(int(keep.sum()), n_down)
            xs.append(xp[keep]); ys.append(yp[keep]); uvs.append(up[keep])
            wp = _proximity(mask, up[keep])
            ws.append(wp / max(wp.sum(), 1e-300))
            n_plane = int(keep.sum())
    if base is not None:
        xs.append(xb); ys.append(yb); uvs.append(ub); ws.append(np.full(xb.size, 1.0 / xb.size))
        n_base = int(xb.size)
    if plane is not None and n_plane == 0 and n_base == 0:
        raise ValueError("relative depth alignment found no plate pixels consistent with the plane and no base "
                         "anchor: check plane, plane_mask and the base pose")
    if n_plane + n_base < 2 or (n_plane == 0 and n_base < 2) or (n_plane == 0 and np.ptp(np.concatenate(xs)) == 0):
        raise ValueError("relative depth alignment needs anchors: give plane=(point_C, normal_C) with the plate "
                         "in view and/or R_CB, t_CB with the rod's base visible in mask")
    x, y, w = np.concatenate(xs), np.concatenate(ys), np.concatenate(ws)
    A = np.stack([x, np.ones_like(x)], axis=1)
    a, b = _huber_lstsq(A, y, w)
    if rod_length is not None:
        a, b = _length_refine(a, b, rel, mask, K, r, as_positive("rod_length", rod_length), base_uv, x, y, w)
    if not a > 0:
        raise ValueError("relative depth alignment: the plate and base anchors disagree (the fitted map would make "
                         "larger values farther, not nearer): the frame's depth cannot be aligned")
    res = y - (a * x + b)
    return DepthAlignment(float(a), float(b), n_plane, n_base, float(np.sqrt(np.sum(w * res ** 2) / np.sum(w))))


#: a plate whose samples follow a decreasing map of their known inverse depth better than an increasing one,
#: by this ratio of RANSAC consensus (and at least MIN_ORDER_SAMPLES samples), is refused as negated depth
ORDER_RATIO = 1.2
MIN_ORDER_SAMPLES = 20


def _check_order(n_up: int, n_down: int) -> None:
    """Raise ValueError when the plate's samples follow a *decreasing* map of their known inverse depth.

    ``n_up`` and ``n_down`` are the RANSAC consensus of the increasing map and of the decreasing one (the
    consensus that a negated relative depth, or a depth stored in place of an inverse depth, would have). On the
    testbed's frames the decreasing consensus is 0.5-0.8 of the increasing one; negated, 1.3-2.2 of it.
    """
    if n_down >= max(MIN_ORDER_SAMPLES, ORDER_RATIO * n_up):
        raise ValueError(f"rel_inv_depth must grow towards the camera (larger = nearer, as inverse depth): on the "
                         f"plate it falls ({n_down} plate samples follow a decreasing map, {n_up} an increasing "
                         f"one); negated, or a depth instead of an inverse depth?")


def _proximity(mask: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Return weights (N,) favouring pixels near the rod (the network's distortion is smooth in the image)."""
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)
    d = dist[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    sigma = 0.1 * max(mask.shape)
    return np.exp(-0.5 * (d / sigma) ** 2) + 1e-6


def _plane_samples(rel, mask, K, plane, plane_mask, seed, centre=None, reach=0.3, max_samples=2000):
    """Return (rel, plane inverse depth, uv) at up to max_samples non-rod pixels whose rays meet the plane
    (within `reach` m of the base `centre` when given: the plate is where the tip can reach)."""
    p = as_vector("plane point", plane[0], 3)
    n = as_vector("plane normal", plane[1], 3)
    n = n / np.linalg.norm(n)
    H, W = rel.shape
    away = ~cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    if plane_mask is not None:
        pm = as_mask("plane_mask", plane_mask)
        if pm.shape != mask.shape:
            raise ValueError(f"plane_mask shape {pm.shape} does not match mask shape {mask.shape}")
        away &= pm
    away &= np.isfinite(rel)
    inv_all = _plane_inverse_depth(K.tobytes(), p.tobytes(), n.tobytes(), H, W,
                                   None if centre is None else np.asarray(centre, float).tobytes(), float(reach))
    idx = np.flatnonzero(away.ravel() & np.isfinite(inv_all))
    if idx.size > max_samples:                 # subsample the candidates (the plate's reach only)
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_samples, replace=False))
    uv = np.stack([idx % W, idx // W], axis=1).astype(float)
    return rel.ravel()[idx], inv_all[idx], uv


@lru_cache(maxsize=8)
def _plane_inverse_depth(K_b: bytes, p_b: bytes, n_b: bytes, H: int, W: int, centre_b, reach: float) -> np.ndarray:
    """Per-pixel (H*W,) inverse z-depth (1/m) of a plane, NaN where the ray misses it or lands farther than
    ``reach`` from ``centre``: the camera and the plate are fixed, so this is computed once per rig."""
    K = np.frombuffer(K_b).reshape(3, 3)
    p, n = np.frombuffer(p_b), np.frombuffer(n_b)
    vv, uu = np.mgrid[0:H, 0:W]
    rays = rays_of(np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float), K)
    inv = (rays @ n) / (p @ n)                 # 1 / z of the plane along each ray
    ok = inv > 0
    if centre_b is not None:
        centre = np.frombuffer(centre_b)
        with np.errstate(divide="ignore", invalid="ignore"):
            X = rays / inv[:, None]
        ok &= np.linalg.norm(X - centre, axis=1) <= reach
    return np.where(ok, inv, np.nan)


def _base_samples(rel, mask, K, R, t, r):
    """Return (rel values, predicted inverse depths) on rod pixels near the base (straight first 2.5 radii)."""
    axis = R[:, 2]
    seg = 2.5 * max(r, 1e-3)
    pts = t[None, :] + np.linspace(0.0, seg, 6)[:, None] * axis[None, :]
    uvw = pts @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    rad_px = K[0, 0] * max(r, 1e-3) / pts[:, 2].min() + 2
    H, W = mask.shape
    u0, v0 = np.floor(uv.min(0) - rad_px).astype(int)
    u1, v1 = np.ceil(uv.max(0) + rad_px).astype(int)
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W - 1), min(v1, H - 1)
    if u1 < u0 or v1 < v0:
        return np.empty(0), np.empty(0), np.empty((0, 2))
    vv, uu = np.mgrid[v0:v1 + 1, u0:u1 + 1]
    sel = mask[vv, uu] & np.isfinite(rel[vv, uu])
    uvs = np.stack([uu[sel], vv[sel]], axis=1).astype(float)
    d = rays_of(uvs, K)
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    tz = ray_capsule(dn, t, t + seg * axis, r, ends=False) * dn[:, 2]   # z-depth on the straight base cylinder
    ok = np.isfinite(tz)
    # keep the pixels well inside the silhouette (blurred relative depth mixes in the background)
    ok &= _interior(d, t, axis, r, 0.6)
    return rel[vv[sel][ok], uu[sel][ok]], 1.0 / tz[ok], uvs[ok]


def _interior(d, c, axis, r, frac):
    """Return whether rays pass within frac * r of the cylinder axis (pixels well inside the silhouette)."""
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    cross = np.cross(dn, axis)
    nrm = np.linalg.norm(cross, axis=1)
    dist = np.abs((cross @ c)) / np.maximum(nrm, 1e-12)
    return dist <= frac * r


def _ransac_affine(x, y, rng, iters=200, tol=0.01, min_spread=0.03, x_all=None, uv=None, anchor=None,
                   anchor_tol=0.1):
    """Return (the inlier mask of the best 2-point affine fit y ~ a x + b with a > 0 (relative tolerance tol on
    y), the consensus of the best fit with a < 0: the same search on -x).

    Degenerate consensus is rejected: sets whose y values hardly vary (under min_spread relative, e.g.
    a band of a flat wall that happens to match the plane's depth), and models that would give
    non-positive inverse depth to more than 2 % of the image's relative values x_all. With pixel
    positions uv, pairs are drawn from neighbouring pixels (likely the same surface). Models must increase
    (larger = nearer) and, with an ``anchor`` (x, y) (the rod's base: its median relative value and known
    inverse depth), predict it within ``anchor_tol`` relative: a background that happens to line up with the
    infinite plane beyond the plate's edge is not the plate. The decreasing search mirrors x and the anchor's
    x and draws the same pairs. All hypotheses are scored at once (one (iters, N) comparison), best consensus
    first.
    """
    if len(x) < 2:
        return np.ones(len(x), dtype=bool), len(x)
    ref = x if x_all is None else x_all
    i = rng.integers(0, len(x), iters)
    j = rng.integers(0, len(x), iters)
    if uv is not None and len(x) > 10:
        j = _same_cell(uv, i, j, max(0.08 * float(np.ptp(uv, axis=0).max()), 5.0), rng)
    models = []
    for sign in (1.0, -1.0):
        xs = sign * x
        dx = xs[i] - xs[j]
        ok = dx != 0
        a = np.where(ok, (y[i] - y[j]) / np.where(ok, dx, 1.0), 0.0)
        b = y[i] - a * xs[i]
        ok &= a > 0                             # larger = nearer: a relative inverse depth's map increases
        x_ref = percentiles(sign * ref, [1, 99])
        ok &= np.all(a[:, None] * x_ref[None, :] + b[:, None] > 0, axis=1)
        if anchor is not None:
            ok &= np.abs(a * sign * anchor[0] + b - anchor[1]) <= anchor_tol * abs(anchor[1])
        models.append((xs, a[ok], b[ok]))
    if all(a.size == 0 for _, a, _ in models):
        return np.zeros(len(x), dtype=bool), 0
    sub = rng.choice(len(x), min(len(x), 300), replace=False)
    keep = [_consensus(xs, y, a, b, sub, tol, min_spread) for xs, a, b in models]
    return keep[0], int(keep[1].sum())


def _consensus(x, y, a, b, sub, tol, min_spread) -> np.ndarray:
    """The inlier mask of the best of the models y ~ a x + b (preemptive: ranked on the samples ``sub``, the best
    few scored on all), skipping degenerate ones (see _ransac_affine); all False when none is left."""
    if a.size == 0:
        return np.zeros(len(x), dtype=bool)
    pre = (np.abs(y[sub][None, :] - (a[:, None] * x[sub][None, :] + b[:, None]))
           <= tol * np.abs(y[sub])[None, :]).sum(axis=1)
    top = np.argsort(-pre, kind="stable")[:24]
    a, b = a[top], b[top]
    inl = np.abs(y[None, :] - (a[:, None] * x[None, :] + b[:, None])) <= tol * np.abs(y)[None, :]
    counts = inl.sum(axis=1)
    for k in np.argsort(-counts, kind="stable"):
        if counts[k] < 2:
            break
        lo, hi = percentiles(y[inl[k]], [5, 95])
        if hi - lo >= min_spread * median(y[inl[k]]):
            return inl[k]
    return np.zeros(len(x), dtype=bool)


def _same_cell(uv, i, j, cell, rng):
    """Partners of the drawn samples i: a random other sample in the same square cell (side ``cell`` px) of
    the pixel positions uv (N, 2), else the fallback j. Vectorised: samples sorted by cell, one draw each."""
    c = np.floor((uv - uv.min(axis=0)) / cell).astype(np.int64)
    cid = c[:, 0] * (int(c[:, 1].max()) + 1) + c[:, 1]
    order = np.argsort(cid, kind="stable")
    sorted_id = cid[order]
    lo = np.searchsorted(sorted_id, cid[i], side="left")
    count = np.searchsorted(sorted_id, cid[i], side="right") - lo
    pick = order[lo + np.minimum((rng.random(len(i)) * count).astype(np.int64), count - 1)]
    return np.where((count > 1) & (pick != i), pick, j)


def _huber_lstsq(A, y, w, iters=6, k=1.345):
    """Return the coefficients of the weighted Huber (IRLS) fit y ~ A c."""
    ww = w.copy()
    sol = np.zeros(A.shape[1])
    for _ in range(iters):
        Aw = A * ww[:, None]
        try:
            sol = np.linalg.solve(Aw.T @ A, Aw.T @ y)         # the weighted normal equations (2 unknowns)
        except np.linalg.LinAlgError:
            sw = np.sqrt(ww)                                    # a degenerate design: the minimum-norm solution
            sol = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)[0]
        res = y - A @ sol
        scale = 1.4826 * median(np.abs(res)) + 1e-12
        ww = w * np.minimum(1.0, k * scale / np.maximum(np.abs(res), 1e-300))
    return sol


def _length_refine(a, b, rel, mask, K, r, rod_length, base_uv, x, y, w):
    """Rescale (a, b) about the anchors' centroid so that the reconstructed rod length matches rod_length."""
    from .centreline import reconstruct   # local import: centreline does not depend on alignment
    if base_uv is None:
        raise ValueError("the rod-length prior needs base_uv (the base pixel)")
    xm = float(np.sum(w * x) / np.sum(w))
    ym = a * xm + b

    def length(kappa):
        ak = a * kappa
        inv = ak * rel + (ym - ak * xm)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(inv > 0, 1.0 / inv, np.nan)
        return reconstruct(mask, z, K, base_uv, rod_radius=r, n_points=20).length

    ks = np.linspace(0.85, 1.15, 7)
    Ls = np.array([length(k) for k in ks])
    order = np.argsort(Ls)
    kappa = float(np.interp(rod_length, Ls[order], ks[order]))
    return a * kappa, ym - a * kappa * xm
