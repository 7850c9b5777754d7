"""The splatting renderer's rasteriser: supersampled intrinsics, pixel rays and the z-buffering of
oriented discs (surfels) with exact per-ray depth on each disc plane.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["supersampled_intrinsics", "splat_surfels"]


def supersampled_intrinsics(K, factor: int) -> np.ndarray:
    """K (3, 3) of an image with `factor` x more pixels per side covering the same field (pixel-centre
    convention): u_s + 0.5 = factor (u + 0.5).

    Example
    -------
    >>> supersampled_intrinsics(np.array([[100.0, 0, 9.5], [0, 100.0, 7.5], [0, 0, 1]]), 3)[0].tolist()
    [300.0, 0.0, 29.5]
    """
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got shape {K.shape}")
    if int(factor) != factor or factor < 1:
        raise ValueError(f"factor must be a positive integer, got {factor!r}")
    S = np.diag([factor, factor, 1.0])
    Ks = S @ K
    Ks[0, 2] = factor * (K[0, 2] + 0.5) - 0.5
    Ks[1, 2] = factor * (K[1, 2] + 0.5) - 0.5
    return Ks


def _ray_grid(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Rays (height, width, 3) = K^-1 (u, v, 1) through every pixel centre (z component 1: t = z-depth)."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ np.linalg.inv(K).T



def splat_surfels(pos_C, nrm_C, rho: float, K_s, width: int, height: int, zbuf: np.ndarray,
                  clip=None, clips=()) -> np.ndarray:
    """Z-buffer surfels (camera frame, m) into zbuf (height, width) float in place; returns the (height,
    width) int index of the winning surfel per pixel (-1 where zbuf kept its value).

    Each surfel is a disc of radius rho (m) through pos_C (N, 3) with normal nrm_C (N, 3); every pixel of a
    square stencil around its projection (intrinsics K_s, no skew) whose ray meets the disc is a candidate
    with the ray's exact z-depth on the disc plane. The stencil is sized from a bound on the disc's
    projection. clip (N,) int indexes clips (0: none); clip j is (m (3,), c, centre (3,), r2) in C and
    keeps hits X with m . X <= c and |X - centre|^2 <= r2.

    Example
    -------
    >>> K = np.array([[100.0, 0, 4.5], [0, 100.0, 4.5], [0, 0, 1]])
    >>> z = np.full((10, 10), 9.0)
    >>> idx = splat_surfels(np.array([[0.0, 0, 1.0]]), np.array([[0.0, 0, -1]]), 0.012, K, 10, 10, z)
    >>> int((idx == 0).sum()), float(z[4, 4])
    (4, 1.0)
    """
    P = np.asarray(pos_C, dtype=float)
    Nn = np.asarray(nrm_C, dtype=float)
    K_s = np.asarray(K_s, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or Nn.shape != P.shape:
        raise ValueError(f"pos_C and nrm_C must be (N, 3) arrays of equal shape, got {P.shape} and {Nn.shape}")
    if K_s.shape != (3, 3) or abs(K_s[0, 1]) > 1e-12:
        raise ValueError("K_s must be a 3x3 intrinsic matrix without skew")
    if zbuf.shape != (height, width):
        raise ValueError(f"zbuf must be (height, width) = {(height, width)}, got {zbuf.shape}")
    if not (math.isfinite(rho) and rho > 0):
        raise ValueError(f"rho must be a positive number of metres, got {rho!r}")
    winner = np.full(height * width, -1, dtype=np.int64)
    npv = np.sum(Nn * P, axis=1)
    # in front of the camera, and the disc plane not through the camera centre (edge-on: invisible)
    keep = (P[:, 2] > rho + 1e-6) & (np.abs(npv) > 1e-9 * np.linalg.norm(P, axis=1))
    if not keep.any():
        return winner.reshape(height, width)
    ids = np.flatnonzero(keep)
    P, Nn, npv = P[ids], Nn[ids], npv[ids]
    fx, fy, cx, cy = K_s[0, 0], K_s[1, 1], K_s[0, 2], K_s[1, 2]
    pz = P[:, 2]
    ax, by = P[:, 0] / pz, P[:, 1] / pz                               # ray of the centre: (ax, by, 1)
    u, v = fx * ax + cx, fy * by + cy
    # |proj(X) - proj(p)| <= f rho sqrt(1 + tan^2) / (z - rho) for any disc point X
    tan2 = float(np.max(ax * ax + by * by))
    bound = rho * max(fx, fy) * math.sqrt(1.0 + tan2) / float(np.min(pz - rho))
    hw = int(math.ceil(bound + 0.5))
    off = np.arange(-hw, hw + 1)
    oc, orow = (g.ravel() for g in np.meshgrid(off, off))
    ui, vi = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
    f32 = np.float32
    # candidate ray minus centre ray, delta = (da, db, 0); with k = 1 / (n . p) and g = k (n . delta) the
    # hit lies at z = 1 / (g + 1/pz) and |X - p| <= rho  <=>  |delta - g p| <= rho (g + 1/pz): no
    # cancellation, so float32 is enough
    da = ((ui - u) / fx).astype(f32)[:, None] + (oc / fx).astype(f32)[None, :]
    db = ((vi - v) / fy).astype(f32)[:, None] + (orow / fy).astype(f32)[None, :]
    g = (1.0 / npv).astype(f32)[:, None] * (Nn[:, 0].astype(f32)[:, None] * da + Nn[:, 1].astype(f32)[:, None] * db)
    sinv = g + (1.0 / pz).astype(f32)[:, None]
    ex = da - g * P[:, 0].astype(f32)[:, None]
    ey = db - g * P[:, 1].astype(f32)[:, None]
    ez = g * pz.astype(f32)[:, None]
    ok = (sinv > 0) & (ex * ex + ey * ey + ez * ez <= f32(rho * rho) * sinv * sinv)
    U = ui[:, None] + oc[None, :]
    V = vi[:, None] + orow[None, :]
    ok &= (U >= 0) & (U < width) & (V >= 0) & (V < height)
    rows, cols = np.nonzero(ok)
    z = 1.0 / sinv[rows, cols].astype(float)
    good = np.ones(len(rows), bool)
    if clip is not None and len(clips):
        grp = np.asarray(clip)[ids][rows]
        for j, (m, c, centre, r2) in enumerate(clips, start=1):
            sel = np.flatnonzero(grp == j)
            if not sel.size:
                continue
            X = z[sel, None] * np.stack([ax[rows[sel]] + da[rows[sel], cols[sel]],
                                         by[rows[sel]] + db[rows[sel], cols[sel]], np.ones(sel.size)], axis=1)
            fine = X @ np.asarray(m, float) <= c + 1e-12
            if math.isfinite(r2):
                fine &= np.sum((X - np.asarray(centre, float)) ** 2, axis=1) <= r2
            good[sel] = fine
    pix = (V[rows, cols] * width + U[rows, cols])[good]
    zc = z[good]
    sid = ids[rows[good]]
    flat = zbuf.reshape(-1)
    before = flat[pix]
    np.minimum.at(flat, pix, zc)
    won = (zc <= flat[pix]) & (zc < before)
    winner[pix[won]] = sid[won]
    return winner.reshape(height, width)
