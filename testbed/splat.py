"""Second renderer of the rig: surface-point splatting of the rod over an analytically cast static scene.

Independent of ``testbed/render.py`` (no shared code, other geometry and shading assumptions), so that
tests and benchmarks can see images the pipeline's own renderer did not make.

* **Rod**: oriented discs ("surfels") sampled densely on the rod surface: a tube of radius r around the
  centreline (cubic spline through the given samples, parallel-transport frames), only its half facing the
  camera, plus the end geometry: a flat end face (disc, ``tip_cap="flat"``) or a hemispherical cap of
  radius r beyond the tip centre (``tip_cap="round"``). The base end sits at the clamp and is not drawn.
  Each surfel is splatted into a supersampled z-buffer: every subpixel of a stencil around its projection
  whose ray meets the surfel's disc gets that ray's exact depth on the disc plane, so the footprint covers
  the projected area (no holes) and silhouettes are exact to ~rho^2 / 2r. Surfels at the ends are clipped
  against the end plane / end face rim, so a flat tip ends exactly at its end face.
* **Static scene** (cast once per renderer, per subpixel): a background wall (tilted plane, checker x value
  noise x gradient texture), the plate (a box whose front face is the contact plane), a sensor block, the
  clamp and its mount bar; all are lists of oriented rectangles.
* **Shading**: one point light, Lambert diffuse + Blinn-Phong specular + ambient, in linear RGB; then
  box-filter downsampling (anti-aliasing), gamma 2.2, Gaussian lens blur, vignetting and sensor noise
  (read + shot) quantised to 8 bits.

Pixel convention (OpenCV): pixel (u, v) = (column, row) is the ray through K^-1 (u, v, 1); a point that
projects to u = 10.4 lies in column 10. Depth is camera-frame z in metres, finite everywhere (the wall
closes the scene). The mask is the rod's anti-aliased coverage > 0.5.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import CubicSpline

from rigdata.geometry import TIP_CAPS

from .camera import Camera

__all__ = ["Rect", "box_faces", "SplatScene", "SplatRenderer", "Surfels", "supersampled_intrinsics",
           "transport_frames", "rod_surfels", "splat_surfels", "TIP_CAPS"]


def _vec(name: str, v, n: int = 3) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {v!r}")
    return a


def _unit(name: str, v) -> np.ndarray:
    a = _vec(name, v)
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise ValueError(f"{name} must be a non-zero vector, got {v!r}")
    return a / n


def _normalise(a: np.ndarray) -> np.ndarray:
    return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)


# --- static geometry --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rect:
    """Oriented rectangle in B: centre (3,) m, in-plane unit axes u, v (3,), half sizes (2,) m; its
    outward normal is u x v. Material: albedo (linear RGB in [0, 1]), specular weight, shininess,
    texture "plain" or "brushed" (fine streaks along u).

    Example
    -------
    >>> r = Rect((0, 0, 0.1), (1, 0, 0), (0, 1, 0), (0.05, 0.05), (0.5, 0.5, 0.5))
    >>> r.normal.tolist()
    [0.0, 0.0, 1.0]
    """

    centre: tuple
    u: tuple
    v: tuple
    half: tuple
    albedo: tuple
    specular: float = 0.1
    shininess: float = 20.0
    texture: str = "plain"

    def __post_init__(self) -> None:
        c = _vec("Rect centre", self.centre)
        u = _unit("Rect u", self.u)
        v = _vec("Rect v", self.v)
        v = v - (v @ u) * u
        v = _unit("Rect v (orthogonal part)", v)
        h = _vec("Rect half", self.half, 2)
        if np.any(h <= 0):
            raise ValueError(f"Rect half sizes must be positive metres, got {self.half!r}")
        alb = _vec("Rect albedo", self.albedo)
        if np.any(alb < 0) or np.any(alb > 1):
            raise ValueError(f"Rect albedo must lie in [0, 1], got {self.albedo!r}")
        if self.texture not in ("plain", "brushed"):
            raise ValueError(f"Rect texture must be 'plain' or 'brushed', got {self.texture!r}")
        for k, val in (("centre", c), ("u", u), ("v", v), ("half", h), ("albedo", alb)):
            object.__setattr__(self, k, tuple(val.tolist()))

    @property
    def normal(self) -> np.ndarray:
        """Outward unit normal u x v, (3,)."""
        return np.cross(self.u, self.v)


def box_faces(centre, axes, half, albedo, specular: float = 0.1, shininess: float = 20.0,
              texture: str = "plain") -> tuple:
    """Six outward-facing Rects of a box: centre (3,) m, axes (3, 3) rows = unit box axes in B, half (3,) m.

    Example
    -------
    >>> faces = box_faces((0, 0, 0), np.eye(3), (0.01, 0.02, 0.03), (0.2, 0.2, 0.2))
    >>> len(faces), sorted(round(float(f.normal @ f.centre), 3) for f in faces)
    (6, [0.01, 0.01, 0.02, 0.02, 0.03, 0.03])
    """
    c = _vec("box centre", centre)
    A = np.asarray(axes, dtype=float)
    if A.shape != (3, 3) or not np.allclose(A @ A.T, np.eye(3), atol=1e-6):
        raise ValueError("box axes must be 3 orthonormal rows")
    h = _vec("box half", half)
    if np.any(h <= 0):
        raise ValueError(f"box half extents must be positive metres, got {half!r}")
    faces = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        for sgn in (1.0, -1.0):
            # u x v must equal sgn * A[k]: A[i] x A[j] = +/- A[k] depending on handedness
            u, v = A[i], A[j] * sgn * np.sign(np.cross(A[i], A[j]) @ A[k])
            faces.append(Rect(tuple(c + sgn * h[k] * A[k]), tuple(u), tuple(v), (h[i], h[j]), albedo,
                              specular, shininess, texture))
    return tuple(faces)


@dataclass(frozen=True)
class SplatScene:
    """Everything the splatting renderer draws besides the rod's centreline (SI units, frame B).

    rod_radius (m), tip_cap "flat" | "round", rod albedo (linear RGB), tendon_offset (m) and n_tendons for
    the faint tendon channels seen through the silicone (and the tendon holes on a flat end face), rects:
    static Rects (plate, sensor, clamp ...), wall: a plane (point, normal facing the camera, up axis) that
    every pixel ray must hit, textured with a checker of ``wall_checker`` m, light: point light position (m)
    and RGB power, ambient level, rod specular weight / shininess, sensor: blur_sigma (output pixels),
    read_noise (8-bit levels), shot_noise (levels^2 per level), vignetting (relative fall-off at the
    corners), supersample (odd integer >= 1, subpixels per pixel side).

    Example
    -------
    >>> SplatScene(rod_radius=0.01).tip_cap
    'flat'
    """

    rod_radius: float
    tip_cap: str = "flat"
    rod_albedo: tuple = (0.50, 0.70, 0.84)
    tendon_offset: float = 0.007
    n_tendons: int = 4
    rects: tuple = ()
    wall_point: tuple = (0.0, -0.25, 0.1)
    wall_normal: tuple = (0.0, 1.0, 0.0)
    wall_up: tuple = (0.0, 0.0, -1.0)
    wall_albedo: tuple = (0.62, 0.58, 0.50)
    wall_checker: float = 0.03
    light_B: tuple = (-0.15, 0.25, -0.10)
    light_rgb: tuple = (1.0, 0.97, 0.92)
    ambient: float = 0.22
    rod_specular: float = 0.35
    rod_shininess: float = 40.0
    blur_sigma: float = 0.6
    read_noise: float = 1.8
    shot_noise: float = 0.05
    vignetting: float = 0.18
    supersample: int = 3
    texture_seed: int = 7

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass idiom
        r = float(self.rod_radius)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"rod_radius must be a positive number of metres, got {self.rod_radius!r}")
        set_("rod_radius", r)
        if self.tip_cap not in TIP_CAPS:
            raise ValueError(f"tip_cap must be one of {TIP_CAPS}, got {self.tip_cap!r}")
        d = float(self.tendon_offset)
        if not (math.isfinite(d) and 0 <= d < r):
            raise ValueError(f"tendon_offset must lie in [0, rod_radius) m, got {self.tendon_offset!r}")
        set_("tendon_offset", d)
        if int(self.n_tendons) != self.n_tendons or self.n_tendons < 0:
            raise ValueError(f"n_tendons must be an integer >= 0, got {self.n_tendons!r}")
        if not all(isinstance(x, Rect) for x in self.rects):
            raise ValueError("rects must be a sequence of testbed.splat.Rect")
        set_("rects", tuple(self.rects))
        set_("wall_point", tuple(_vec("wall_point", self.wall_point).tolist()))
        set_("wall_normal", tuple(_unit("wall_normal", self.wall_normal).tolist()))
        up = _vec("wall_up", self.wall_up)
        n = np.asarray(self.wall_normal)
        up = up - (up @ n) * n
        set_("wall_up", tuple(_unit("wall_up (in-plane part)", up).tolist()))
        for k in ("rod_albedo", "wall_albedo", "light_rgb"):
            a = _vec(k, getattr(self, k))
            if np.any(a < 0) or (k != "light_rgb" and np.any(a > 1)):
                raise ValueError(f"{k} must be non-negative (albedo <= 1), got {getattr(self, k)!r}")
            set_(k, tuple(a.tolist()))
        set_("light_B", tuple(_vec("light_B", self.light_B).tolist()))
        for k in ("wall_checker",):
            v = float(getattr(self, k))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be a positive number of metres, got {v!r}")
            set_(k, v)
        for k in ("ambient", "rod_specular", "rod_shininess", "blur_sigma", "read_noise", "shot_noise",
                  "vignetting"):
            v = float(getattr(self, k))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a finite number >= 0, got {v!r}")
            set_(k, v)
        if self.vignetting >= 1:
            raise ValueError(f"vignetting must be < 1 (relative fall-off), got {self.vignetting!r}")
        ss = self.supersample
        if int(ss) != ss or ss < 1 or int(ss) % 2 == 0:
            raise ValueError(f"supersample must be an odd integer >= 1 (a subpixel at each pixel centre), got {ss!r}")
        set_("supersample", int(ss))


# --- cameras ----------------------------------------------------------------------------------------------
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


# --- rod surface ------------------------------------------------------------------------------------------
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
    if tip_cap not in TIP_CAPS:
        raise ValueError(f"tip_cap must be one of {TIP_CAPS}, got {tip_cap!r}")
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


# --- the renderer -----------------------------------------------------------------------------------------
def _value_noise(x: np.ndarray, y: np.ndarray, cell: float, rng: np.random.Generator, n: int = 64) -> np.ndarray:
    """Smooth value noise in [-1, 1] at plane coordinates x, y (m) with lattice cell size `cell` (m)."""
    g = rng.uniform(-1.0, 1.0, (n, n))
    fx, fy = x / cell, y / cell
    ix, iy = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    tx, ty = fx - ix, fy - iy
    tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
    i0, i1, j0, j1 = ix % n, (ix + 1) % n, iy % n, (iy + 1) % n
    top = g[j0, i0] * (1 - tx) + g[j0, i1] * tx
    bot = g[j1, i0] * (1 - tx) + g[j1, i1] * tx
    return top * (1 - ty) + bot * ty


class SplatRenderer:
    """Renders frames of the rig from centrelines by surfel splatting (see the module docstring).

    camera: a testbed.camera.Camera (K, R_CB, t_CB, width, height); scene: a SplatScene. The static scene is
    cast once here (supersampled); ``render`` splats a centreline's rod over it.

    Example
    -------
    >>> from testbed.camera import look_at
    >>> cam = look_at((0.0, 0.35, 0.08), (0.0, 0.0, 0.08), width=80, height=60, hfov=0.7)
    >>> ren = SplatRenderer(cam, SplatScene(rod_radius=0.01))
    >>> line = np.stack([np.zeros(21), np.zeros(21), np.linspace(0, 0.15, 21)], 1)
    >>> out = ren.render(line, np.random.default_rng(0))
    >>> out["rgb"].shape, out["depth"].dtype.name, bool(out["mask"].any()), bool(np.isfinite(out["depth"]).all())
    ((60, 80, 3), 'float32', True, True)
    """

    #: surfel spacing in supersampled pixels at the rod's nearest point
    SPACING_PX = 3.0

    def __init__(self, camera: Camera, scene: SplatScene):
        if not isinstance(camera, Camera):
            raise ValueError("camera must be a testbed.camera.Camera")
        if not isinstance(scene, SplatScene):
            raise ValueError("scene must be a testbed.splat.SplatScene")
        if abs(camera.K[0, 1]) > 1e-12 or abs(camera.K[1, 0]) > 1e-12:
            raise ValueError("camera K must have no skew")
        self.camera, self.scene = camera, scene
        ss = scene.supersample
        self.ss = ss
        self.W, self.H = camera.width, camera.height
        self.Ws, self.Hs = self.W * ss, self.H * ss
        self.K_s = supersampled_intrinsics(camera.K, ss)
        self.R, self.t = camera.R_CB, camera.t_CB
        self.eye_B = -self.R.T @ self.t
        self.light_C = self.R @ np.asarray(scene.light_B) + self.t
        self._rays = _ray_grid(self.K_s, self.Ws, self.Hs)                # (Hs, Ws, 3), z = 1
        self._static()

    # -- static scene --
    def _window(self, rect: Rect):
        """Subpixel window (r0, r1, c0, c1) holding a Rect's projection (the whole image if unsure)."""
        c, u, v = (np.asarray(x) for x in (rect.centre, rect.u, rect.v))
        corners = np.array([c + su * rect.half[0] * u + sv * rect.half[1] * v for su in (-1, 1) for sv in (-1, 1)])
        pc = corners @ self.R.T + self.t
        if np.any(pc[:, 2] <= 1e-6):
            return 0, self.Hs, 0, self.Ws
        uv = pc[:, :2] / pc[:, 2:3] * np.diag(self.K_s)[:2] + self.K_s[:2, 2]
        c0, r0 = np.floor(uv.min(axis=0)).astype(int) - 1
        c1, r1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        return max(r0, 0), min(r1, self.Hs), max(c0, 0), min(c1, self.Ws)

    def _static(self) -> None:
        sc = self.scene
        d = self._rays
        R, t = self.R, self.t
        # wall: every ray must meet it in front of the camera
        n_w = R @ np.asarray(sc.wall_normal)
        p_w = R @ np.asarray(sc.wall_point) + t
        dn = d @ n_w
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (p_w @ n_w) / dn
        if not np.all(np.isfinite(depth) & (depth > 0)):
            raise ValueError("the wall plane must be hit by every pixel ray in front of the camera: move or "
                             "turn wall_point / wall_normal so that it closes the whole view")
        up = R @ np.asarray(sc.wall_up)
        side = np.cross(n_w, up)
        X = depth[..., None] * d - p_w
        a, b = X @ side, X @ up
        # texture: a soft checker (exact at subpixels) times smooth value noise (computed at pixel
        # resolution and resized) and a vertical gradient
        chk = ((np.floor(a / sc.wall_checker) + np.floor(b / sc.wall_checker)) % 2) * 2.0 - 1.0
        rng = np.random.default_rng(sc.texture_seed)
        ss = self.ss
        ac, bc = a[ss // 2::ss, ss // 2::ss], b[ss // 2::ss, ss // 2::ss]
        noise = 0.12 * _value_noise(ac, bc, 0.04, rng) + 0.05 * _value_noise(ac, bc, 0.006, rng)
        noise = cv2.resize(noise.astype(np.float32), (self.Ws, self.Hs), interpolation=cv2.INTER_LINEAR)
        tex = 1.0 + 0.10 * chk + noise + 0.15 * np.tanh(b / 0.3)
        albedo = np.clip(tex[..., None] * np.asarray(sc.wall_albedo), 0, 1).astype(np.float32)
        nrm = np.empty(d.shape, np.float32)
        nrm[:] = n_w if (p_w @ n_w) < 0 else -n_w                         # facing the camera
        spec = np.zeros(depth.shape, np.float32)
        shin = np.full(depth.shape, 10.0, np.float32)
        # rectangles: nearer hits replace what is behind them
        for rect in sc.rects:
            n_r = R @ rect.normal
            c_r = R @ np.asarray(rect.centre) + t
            if n_r @ (-c_r) <= 0:                                         # seen from behind: never visible
                continue
            r0, r1, c0, c1 = self._window(rect)
            if r0 >= r1 or c0 >= c1:
                continue
            dw = d[r0:r1, c0:c1]
            u_r, v_r = R @ np.asarray(rect.u), R @ np.asarray(rect.v)
            with np.errstate(divide="ignore", invalid="ignore"):
                zr = (c_r @ n_r) / (dw @ n_r)
            Xr = zr[..., None] * dw - c_r
            xu, xv = Xr @ u_r, Xr @ v_r
            win = depth[r0:r1, c0:c1]
            hit = (zr > 1e-6) & (zr < win) & (np.abs(xu) <= rect.half[0]) & (np.abs(xv) <= rect.half[1])
            if not hit.any():
                continue
            win[hit] = zr[hit]
            ra = np.broadcast_to(np.asarray(rect.albedo, np.float32), hit.shape + (3,))
            if rect.texture == "brushed":                                 # fine streaks along u
                streak = 1.0 + 0.06 * _value_noise(xv * 40.0, xu, 0.05, rng)
                ra = np.clip(streak[..., None] * ra, 0, 1)
            albedo[r0:r1, c0:c1][hit] = ra[hit]
            nrm[r0:r1, c0:c1][hit] = n_r
            spec[r0:r1, c0:c1][hit] = rect.specular
            shin[r0:r1, c0:c1][hit] = rect.shininess
        self._static_depth = depth                                         # (Hs, Ws) z-depth, m (float64)
        X = (depth[..., None] * d).astype(np.float32)
        self._static_rgb = self._shade(X, nrm, albedo, spec, shin)         # linear RGB, float32

    def _shade(self, X, nrm, albedo, spec, shin) -> np.ndarray:
        """Linear RGB (..., 3) of surface points X (..., 3) in C: normals, albedo (..., 3), specular, shininess."""
        sc = self.scene
        to_l = self.light_C.astype(np.float32) - X
        dist2 = np.sum(to_l * to_l, axis=-1)
        l = to_l / np.sqrt(dist2)[..., None]
        w = -X / np.linalg.norm(X, axis=-1, keepdims=True)
        nrm = np.where(np.sum(nrm * w, axis=-1, keepdims=True) < 0, -nrm, nrm)   # face the viewer
        ndl = np.clip(np.sum(nrm * l, axis=-1), 0, None)
        hv = l + w
        hv /= np.linalg.norm(hv, axis=-1, keepdims=True)
        ndh = np.clip(np.sum(nrm * hv, axis=-1), 0, None)
        falloff = 2.0 * 0.09 / (0.09 + dist2)                              # soft inverse-square fall-off
        light = np.asarray(sc.light_rgb, np.float32) * falloff[..., None]
        diffuse = albedo * (sc.ambient + ndl[..., None] * light)
        specular = (np.asarray(spec, np.float32)[..., None] * (ndh ** np.asarray(shin, np.float32))[..., None]) * light
        return (diffuse + specular).astype(np.float32)

    def background_depth(self) -> np.ndarray:
        """(H, W) float32 z-depth (m) of the static scene (wall, plate, clamp ...) at the pixel centres."""
        c = self.ss // 2
        return self._static_depth[c::self.ss, c::self.ss].astype(np.float32)

    # -- frames --
    def surfel_spacing(self, centreline_B) -> float:
        """Surfel spacing (m) for a centreline (K, 3) in B: SPACING_PX supersampled pixels at its nearest point."""
        pc = np.asarray(centreline_B, float) @ self.R.T + self.t
        z_near = float(pc[:, 2].min()) - self.scene.rod_radius
        if z_near <= 2e-3:
            raise ValueError(f"the rod reaches behind or within 2 mm of the camera (nearest z = {z_near:.4f} m)")
        f = max(self.K_s[0, 0], self.K_s[1, 1])
        return min(self.SPACING_PX * z_near / f, 0.25 * self.scene.rod_radius)

    def render(self, centreline_B, rng: np.random.Generator) -> dict:
        """One frame of the rod with centreline (K, 3) in B (m), base -> tip; rng draws the sensor noise.

        Returns {"rgb": (H, W, 3) uint8, "depth": (H, W) float32 z-depth m (finite), "mask": (H, W) bool}.
        """
        sc = self.scene
        P = np.asarray(centreline_B, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 4 or not np.all(np.isfinite(P)):
            raise ValueError(f"centreline_B must be a finite (K, 3) array with K >= 4, got shape {P.shape}")
        sf = rod_surfels(P, sc.rod_radius, self.surfel_spacing(P), self.eye_B, sc.tip_cap, sc.tendon_offset,
                         sc.n_tendons, sc.rod_albedo, sc.texture_seed + 1)
        R, t = self.R, self.t
        pos = sf.position @ R.T + t
        nrm = sf.normal @ R.T
        clips = []
        for m, c, centre, r2 in sf.clips:                                  # m.x_B <= c  <=>  (R m).x_C <= c + (R m).t
            mc = R @ m
            clips.append((mc, c + mc @ t, R @ centre + t, r2))
        zbuf = self._static_depth.copy()
        win = splat_surfels(pos, nrm, sf.rho, self.K_s, self.Ws, self.Hs, zbuf, sf.clip, clips)
        rod = win >= 0
        # smooth shading per covered subpixel: the normal bends across a disc with the surface curvature
        wid = win[rod]
        X = zbuf[rod][:, None] * self._rays[rod]
        n_hit = nrm[wid] + (X - pos[wid]) * sf.curvature[wid][:, None]
        n_hit /= np.linalg.norm(n_hit, axis=1, keepdims=True)
        rgb_s = self._static_rgb.copy()
        rgb_s[rod] = self._shade(X.astype(np.float32), n_hit.astype(np.float32), sf.albedo[wid].astype(np.float32),
                                 sc.rod_specular, sc.rod_shininess)
        return self._finish(rgb_s, zbuf, rod, rng)

    def _finish(self, rgb_s, depth_s, rod_s, rng) -> dict:
        """Downsample (box filter), pick per-pixel depth by the mask, then gamma, blur, vignetting, noise."""
        sc, ss, H, W = self.scene, self.ss, self.H, self.W
        box = lambda a: cv2.resize(a, (W, H), interpolation=cv2.INTER_AREA)  # noqa: E731 - exact block means
        rgb = box(rgb_s)
        rod_f = rod_s.astype(np.float32)
        cover = box(rod_f)
        mask = cover > 0.5
        c = ss // 2
        z_rod = box((depth_s * rod_s).astype(np.float32)) / np.maximum(cover, 1e-6)   # mean rod depth in a pixel
        z_centre = depth_s[c::ss, c::ss]                                   # the subpixel at the pixel centre
        depth = np.where(mask, np.where(rod_s[c::ss, c::ss], z_centre, z_rod), self._static_depth[c::ss, c::ss])
        img = np.clip(rgb, 0, 1) ** (1 / 2.2)
        if sc.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), sc.blur_sigma)
        if sc.vignetting > 0:
            yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
            rr = ((xx - 0.5 * (W - 1)) / (0.5 * W)) ** 2 + ((yy - 0.5 * (H - 1)) / (0.5 * H)) ** 2
            img = img * (1.0 - 0.5 * sc.vignetting * rr)[..., None]
        lv = 255.0 * img
        sigma = np.sqrt(sc.read_noise ** 2 + sc.shot_noise * np.clip(lv, 0, None))
        lv = lv + sigma * rng.standard_normal(lv.shape, dtype=np.float32)
        out = np.clip(np.rint(lv), 0, 255).astype(np.uint8)
        return {"rgb": out, "depth": depth.astype(np.float32), "mask": mask}
