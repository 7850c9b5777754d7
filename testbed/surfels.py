"""Surfels of the rod for the splatting renderer: parallel-transport frames along a centreline and the
oriented discs sampled on the camera-facing half of the tube and its end (flat face or round cap).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from rigdata.geometry import as_tip_cap

from .splat_scene import _vec

__all__ = ["Surfels", "transport_frames", "rod_surfels"]


def _normalise(a: np.ndarray) -> np.ndarray:
    return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)



def transport_frames(tangents) -> np.ndarray:
    """Parallel-transport (rotation-minimising) normals (N, 3) along unit tangents (N, 3).

    The first normal is B's +x made orthogonal to the first tangent (or +y if the tangent is along x);
    each next one is the previous rotated by the smallest rotation taking one tangent to the next.

    Example
    -------
    >>> t = np.array([[0.0, 0, 1], [0.0, 0, 1]])
    >>> transport_frames(t).tolist()
    [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    """
    T = np.asarray(tangents, dtype=float)
    if T.ndim != 2 or T.shape[1] != 3 or len(T) < 1 or not np.all(np.isfinite(T)):
        raise ValueError("tangents must be a finite (N, 3) array with N >= 1")
    T = _normalise(T)
    ref = np.array([1.0, 0.0, 0.0]) if abs(T[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e = ref - (ref @ T[0]) * T[0]
    e = e / np.linalg.norm(e)
    ex, ey, ez = float(e[0]), float(e[1]), float(e[2])
    out = [(ex, ey, ez)]
    Tl = T.tolist()
    for k in range(1, len(Tl)):                      # plain floats: ~50x faster than small NumPy ops
        (ax_, ay_, az_), (bx, by_, bz) = Tl[k - 1], Tl[k]
        wx, wy, wz = ay_ * bz - az_ * by_, az_ * bx - ax_ * bz, ax_ * by_ - ay_ * bx
        sn = math.sqrt(wx * wx + wy * wy + wz * wz)
        c = ax_ * bx + ay_ * by_ + az_ * bz
        if sn > 1e-12:                               # Rodrigues rotation about a x b by angle atan2(sn, c)
            wx, wy, wz = wx / sn, wy / sn, wz / sn
            cx_, cy_, cz_ = wy * ez - wz * ey, wz * ex - wx * ez, wx * ey - wy * ex
            we = (wx * ex + wy * ey + wz * ez) * (1.0 - c)
            ex, ey, ez = ex * c + cx_ * sn + wx * we, ey * c + cy_ * sn + wy * we, ez * c + cz_ * sn + wz * we
        d = ex * bx + ey * by_ + ez * bz
        ex, ey, ez = ex - d * bx, ey - d * by_, ez - d * bz
        nrm = math.sqrt(ex * ex + ey * ey + ez * ez)
        ex, ey, ez = ex / nrm, ey / nrm, ez / nrm
        out.append((ex, ey, ez))
    return np.asarray(out)


@dataclass
class Surfels:
    """Oriented surface discs of one frame, in B.

    position (N, 3) m, normal (N, 3) unit, albedo (N, 3) linear RGB, curvature (N,) 1/m (1/r on the tube
    and cap, 0 on a flat face: used to bend the normal across a disc for smooth shading), rho the common
    disc radius (m), clip (N,) int8 index into ``clips`` (0: none): a clip is (m (3,), c, centre (3,), r2)
    and keeps hits X with m . X <= c and |X - centre|^2 <= r2.
    """

    position: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    curvature: np.ndarray
    rho: float
    clip: np.ndarray
    clips: tuple = ()

    def __len__(self) -> int:
        return len(self.position)


def _centreline_spline(centreline: np.ndarray) -> tuple[CubicSpline, float]:
    """Cubic spline through the samples parametrised by chord length; returns (spline, total length m)."""
    seg = np.linalg.norm(np.diff(centreline, axis=0), axis=1)
    if np.any(seg < 1e-9):
        raise ValueError("centreline samples must be distinct consecutive points")
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return CubicSpline(s, centreline, axis=0), float(s[-1])


def _ring_angles(m: int, k: int) -> np.ndarray:
    """m angles (rad) evenly around a circle, every other ring shifted by half a step."""
    return 2 * np.pi * (np.arange(m) + 0.5 * (k % 2)) / m


def rod_surfels(centreline_B, radius: float, spacing: float, eye_B, tip_cap: str = "flat",
                tendon_offset: float = 0.0, n_tendons: int = 0, albedo=(0.5, 0.7, 0.84),
                texture_seed: int = 0) -> Surfels:
    """Surfels on the camera-facing part of the rod: tube around centreline_B (K, 3) m (base -> tip) of
    radius (m), tip end face ("flat") or hemispherical cap ("round"), sampled every `spacing` m, seen
    from eye_B (3,) m; albedo carries the texture (tendon channels, tendon holes on a flat face).

    Example
    -------
    >>> c = np.stack([np.zeros(11), np.zeros(11), np.linspace(0, 0.1, 11)], 1)
    >>> sf = rod_surfels(c, 0.01, 0.002, (0.0, 0.5, 0.05))
    >>> bool(np.all(sf.normal @ np.array([0, 1.0, 0]) > -0.25)), round(sf.rho / 0.002, 2)
    (True, 0.81)
    """
    P = np.asarray(centreline_B, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2 or not np.all(np.isfinite(P)):
        raise ValueError(f"centreline_B must be a finite (K, 3) array with K >= 2, got shape {P.shape}")
    r = float(radius)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"radius must be a positive number of metres, got {radius!r}")
    h = float(spacing)
    if not (math.isfinite(h) and 0 < h <= r):
        raise ValueError(f"spacing must be a positive number of metres <= radius, got {spacing!r}")
    as_tip_cap(tip_cap)
    eye = _vec("eye_B", eye_B)
    spl, L = _centreline_spline(P)
    n_st = max(int(math.ceil(L / h)), 2) + 1
    s = np.linspace(0.0, L, n_st)
    C = spl(s)
    D1 = spl(s, 1)
    T = _normalise(D1)
    D2 = spl(s, 2)
    kappa = np.linalg.norm(np.cross(D1, D2), axis=1) / np.maximum(np.linalg.norm(D1, axis=1) ** 3, 1e-300)
    ds = L / (n_st - 1)
    # angular step: arc between samples <= h, with the silhouette generators (+-pi/2) sampled exactly
    margin = 1
    n_half = int(math.ceil(0.5 * math.pi * r / h))
    dth = 0.5 * math.pi / n_half
    k_ang = np.arange(-(n_half + margin), n_half + margin + 1)
    # discs cover the sample grid (cell diagonal, stretched on the outside of bends) with 15 % overlap
    rho = 0.5 * math.hypot(ds * (1.0 + float(kappa.max()) * r), r * dth) * 1.15

    E1 = transport_frames(T)
    E2 = np.cross(T, E1)
    V = eye - C
    Vp = V - np.sum(V * T, axis=1, keepdims=True) * T
    phi = np.arctan2(np.sum(Vp * E2, axis=1), np.sum(Vp * E1, axis=1))   # transported angle facing the eye
    th = phi[:, None] + dth * k_ang[None, :]                            # (n_st, n_ang)
    cth, sth = np.cos(th), np.sin(th)
    Nrm = cth[..., None] * E1[:, None, :] + sth[..., None] * E2[:, None, :]
    pos = C[:, None, :] + r * Nrm
    # texture: faint darker tendon channels at angles 2 pi i / n, slow mottling along the rod
    shade = np.ones(th.shape)
    if n_tendons > 0 and tendon_offset > 0:
        w = 0.9e-3 / r                                                  # ~0.9 mm wide lines
        for i in range(n_tendons):
            dang = np.angle(np.exp(1j * (th - 2 * np.pi * i / n_tendons)))
            shade -= 0.10 * np.exp(-0.5 * (dang / w) ** 2)
    rng = np.random.default_rng(texture_seed)
    shade *= (1.0 + 0.04 * np.interp(s, np.linspace(0, L, 24), rng.standard_normal(24)))[:, None]
    alb = np.asarray(albedo, dtype=float)
    positions, normals = [pos.reshape(-1, 3)], [Nrm.reshape(-1, 3)]
    albedos = [(shade[..., None] * alb).reshape(-1, 3)]
    n_tube = len(positions[0])
    curv = [np.full(n_tube, 1.0 / r)]
    tip, t_tip, e1, e2 = C[-1], T[-1], E1[-1], E2[-1]
    # the tube is cut at its end planes where a disc would reach past them
    st = np.repeat(np.arange(n_st), len(k_ang))
    clip = np.zeros(n_tube, np.int8)
    clip[s[st] > L - 3.0 * rho] = 1
    clip[s[st] < 3.0 * rho] = 2
    # planar discs bulge out of the curved tube by <= rho^2 / 2r: the clips allow twice that, so that the
    # seam between the tube and the end face stays closed
    eps = rho * rho / r
    clip_list = [(t_tip, float(t_tip @ tip) + eps, np.zeros(3), np.inf),
                 (-T[0], float(-(T[0] @ C[0])) + eps, np.zeros(3), np.inf)]
    clips_ = [clip]
    if tip_cap == "flat":
        if t_tip @ (eye - tip) > 0:                                     # end face seen from its front
            n_ring = int(math.ceil(r / h))
            pts, face_shade = [tip[None]], [np.full(1, 0.93)]
            holes = [tip + tendon_offset * (math.cos(2 * math.pi * i / n_tendons) * e1
                                            + math.sin(2 * math.pi * i / n_tendons) * e2)
                     for i in range(n_tendons)] if (n_tendons > 0 and tendon_offset > 0) else []
            for k in range(1, n_ring + 1):
                rk = r * k / n_ring
                a = _ring_angles(int(math.ceil(2 * math.pi * rk / h)), k)
                ring = tip + rk * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
                fs = np.full(len(a), 0.93)                              # the cut face: a little darker
                for hole in holes:                                      # tendon exits: dark dots
                    fs = np.where(np.linalg.norm(ring - hole, axis=1) < 0.8e-3, 0.3, fs)
                pts.append(ring)
                face_shade.append(fs)
            face = np.vstack(pts)
            nf = len(face)
            positions.append(face)
            normals.append(np.tile(t_tip, (nf, 1)))
            albedos.append(np.concatenate(face_shade)[:, None] * alb)
            curv.append(np.zeros(nf))
            clip_list.append((np.zeros(3), 1.0, tip, (r + eps) ** 2))   # the face ends at its rim
            clips_.append(np.full(nf, 3, np.int8))
    else:
        n_pol = int(math.ceil(0.5 * math.pi * r / h))
        nrms = []
        for k in range(n_pol + 1):
            al = 0.5 * math.pi * k / n_pol
            a = _ring_angles(max(int(math.ceil(2 * math.pi * r * math.sin(al) / h)), 1), k)
            nrms.append(np.atleast_2d(math.cos(al) * t_tip + math.sin(al) * (np.cos(a)[:, None] * e1
                                                                          + np.sin(a)[:, None] * e2)))
        Ncap = np.vstack(nrms)
        Pcap = tip + r * Ncap
        keep = np.sum(Ncap * _normalise(eye - Pcap), axis=1) > -0.3     # the far side is never seen
        nc = int(keep.sum())
        positions.append(Pcap[keep])
        normals.append(Ncap[keep])
        albedos.append(np.tile(alb, (nc, 1)))
        curv.append(np.full(nc, 1.0 / r))
        clips_.append(np.zeros(nc, np.int8))
    return Surfels(np.vstack(positions), np.vstack(normals), np.vstack(albedos), np.concatenate(curv), rho,
                   np.concatenate(clips_), tuple(clip_list))
