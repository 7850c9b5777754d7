"""Vectorised NumPy ray caster for the rig: the rod as a swept tube, the plate, the sensor, the mount and a
textured back wall; Lambertian shading plus sensor noise.

The static scene (wall, plate, sensor block, base mount) is ray cast once per renderer; each frame only
casts the rays inside the screen-space bounding boxes of the rod's capsules (cylinders between centreline
samples, spheres at the samples) and z-buffers them over the static scene. Outputs per frame: RGB uint8
(H, W, 3), metric z-depth float32 (H, W) in metres (camera-frame z) and the rod mask bool (H, W).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rigdata.geometry import ray_capsule

from .camera import Camera

__all__ = ["Box", "Scene", "Renderer", "wall_texture"]

_INF = np.float64(np.inf)


@dataclass(frozen=True)
class Box:
    """Oriented box: centre (3,) m, axes (3, 3) rows = unit box axes in B, half extents (3,) m, albedo RGB."""

    centre: tuple
    axes: tuple
    half: tuple
    albedo: tuple


@dataclass(frozen=True)
class Scene:
    """Static rig geometry in B: back wall plane, boxes (plate, sensor, mount), light and materials.

    The wall is the plane through ``wall_point`` with normal ``wall_normal`` (facing the camera); its
    texture is indexed by the two in-plane axes ``wall_axes`` (2, 3) at ``texel`` metres per texel.
    """

    wall_point: tuple
    wall_normal: tuple
    wall_axes: tuple
    boxes: tuple
    rod_albedo: tuple = (0.92, 0.62, 0.52)
    light_dir_B: tuple = (0.35, 0.6, -0.7)     # direction towards the light
    ambient: float = 0.32
    texel: float = 0.002
    ring_pitch: float = 0.015                  # m, faint moulding rings along the rod
    noise_sigma: float = 2.5                   # RGB sensor noise (8-bit levels)


def wall_texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """Procedural wall texture (size, size, 3) float in [0, 1]: smooth blotches, fine grain and tile seams."""
    tex = np.zeros((size, size, 3), np.float32)
    base = np.array([0.55, 0.57, 0.6], np.float32)
    for cells, amp in ((4, 0.12), (16, 0.07), (64, 0.04)):
        coarse = rng.standard_normal((cells, cells, 3)).astype(np.float32)
        tex += amp * cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC)
    grey = tex.mean(axis=2, keepdims=True)
    tex = base + 0.8 * grey + 0.25 * tex
    tex += 0.03 * rng.standard_normal((size, size, 1)).astype(np.float32)
    seam = np.zeros(size, bool)
    seam[::64] = True
    seam[1::64] = True
    tex[seam, :, :] *= 0.7
    tex[:, seam, :] *= 0.7
    return np.clip(tex, 0.0, 1.0)


def _ray_plane(d: np.ndarray, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Ray parameter t of rays 0 + t d (.., 3) against the plane (p, n) in C; inf if parallel/behind."""
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p @ n) / denom
    return np.where((np.abs(denom) > 1e-12) & (t > 0), t, _INF)


def _ray_box(d: np.ndarray, box_c: np.ndarray, axes: np.ndarray, half: np.ndarray):
    """Nearest hit t (N,) and outward normals (N, 3) of rays from the origin against an oriented box in C."""
    o = -axes @ box_c                      # origin in box coordinates
    dl = d @ axes.T                        # directions in box coordinates
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dl
        t1 = (-half - o) * inv
        t2 = (half - o) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    tmin = np.where(np.isnan(tmin), -_INF, tmin)
    tmax = np.where(np.isnan(tmax), _INF, tmax)
    tn = tmin.max(axis=1)
    tf = tmax.min(axis=1)
    hit = (tn <= tf) & (tn > 0)
    t = np.where(hit, tn, _INF)
    face = tmin.argmax(axis=1)
    sign = -np.sign(np.take_along_axis(dl, face[:, None], axis=1)[:, 0])
    normal = axes[face] * sign[:, None]
    return t, normal


class Renderer:
    """Renders frames of the rig for one camera and scene; ``render(centreline_B)`` -> (rgb, depth, mask).

    Example
    -------
    >>> from testbed.rig import default_rig
    >>> rig = default_rig()
    >>> r = Renderer(rig.camera, rig.scene(), rod_radius=0.01, rng=np.random.default_rng(0))
    >>> s = np.linspace(0, 0.15, 41)
    >>> rgb, depth, mask = r.render(np.stack([0 * s, 0 * s, s], 1), np.random.default_rng(1))
    >>> rgb.shape, depth.dtype, bool(mask.any())
    ((120, 160, 3), dtype('float32'), True)
    """

    def __init__(self, camera: Camera, scene: Scene, rod_radius: float, rng: np.random.Generator,
                 render_segments: int = 24):
        if not (np.isfinite(rod_radius) and rod_radius > 0):
            raise ValueError(f"rod_radius must be a positive number of metres, got {rod_radius!r}")
        self.camera = camera
        self.scene = scene
        self.radius = float(rod_radius)
        self.render_segments = int(render_segments)
        self.rays = camera.rays()                                  # (H, W, 3) in C
        R = camera.R_CB
        self.light_C = R @ np.asarray(scene.light_dir_B, float)
        self.light_C /= np.linalg.norm(self.light_C)
        self._static(rng)

    # --- static scene ---------------------------------------------------------------------------------
    def _static(self, rng: np.random.Generator) -> None:
        cam, sc = self.camera, self.scene
        H, W = cam.height, cam.width
        d = self.rays.reshape(-1, 3)
        R, tt = cam.R_CB, cam.t_CB
        wall_p = R @ np.asarray(sc.wall_point, float) + tt
        wall_n = R @ np.asarray(sc.wall_normal, float)
        t = _ray_plane(d, wall_p, wall_n)
        normal = np.broadcast_to(wall_n, d.shape).copy()
        # wall texture from in-plane coordinates
        tex = wall_texture(rng)
        hit_B = (t[:, None] * d - tt) @ R                          # back to B
        axes = np.asarray(sc.wall_axes, float)
        uv = (hit_B - np.asarray(sc.wall_point, float)) @ axes.T / sc.texel
        idx = np.mod(np.floor(uv).astype(np.int64), tex.shape[0])
        albedo = tex[idx[:, 1], idx[:, 0]].astype(np.float64)
        finite = np.isfinite(t)
        albedo[~finite] = 0.5
        for box in sc.boxes:
            bc = R @ np.asarray(box.centre, float) + tt
            bax = np.asarray(box.axes, float) @ R.T                # box axes in C (rows)
            tb, nb = _ray_box(d, bc, bax, np.asarray(box.half, float))
            closer = tb < t
            t = np.where(closer, tb, t)
            normal[closer] = nb[closer]
            albedo[closer] = np.asarray(box.albedo, float)
        if not np.all(np.isfinite(t)):
            raise ValueError("the back wall must fill the camera's view (some rays hit nothing)")
        shade = self._shade(normal, d)
        self.static_depth = (t * d[:, 2]).reshape(H, W).astype(np.float32)
        self.static_rgb = (albedo * shade[:, None]).reshape(H, W, 3)
        yy, xx = np.mgrid[0:H, 0:W]
        rr = ((xx - W / 2) / W) ** 2 + ((yy - H / 2) / H) ** 2
        self.vignette = (1.0 - 0.35 * rr)[..., None]

    def _shade(self, normal: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Lambertian + weak Blinn-Phong intensity for unit normals (N, 3) seen along rays d (N, 3)."""
        n = normal * np.where(np.einsum("ij,ij->i", normal, d) > 0, -1.0, 1.0)[:, None]
        lam = np.clip(n @ self.light_C, 0.0, None)
        half = self.light_C[None, :] - d
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        spec = np.clip(np.einsum("ij,ij->i", n, half), 0.0, None) ** 24
        return self.scene.ambient + (1.0 - self.scene.ambient) * lam + 0.15 * spec

    # --- per frame ------------------------------------------------------------------------------------
    def _resample(self, centreline_B: np.ndarray) -> np.ndarray:
        p = np.asarray(centreline_B, float)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
            raise ValueError(f"centreline_B must be a finite (K, 3) array with K >= 2, got shape {p.shape}")
        n = self.render_segments + 1
        if p.shape[0] <= n:
            return p
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        q = np.linspace(0.0, s[-1], n)
        return np.stack([np.interp(q, s, p[:, k]) for k in range(3)], axis=1)

    def _rod_pixels(self, P: np.ndarray):
        """Pixel (v, u) lists and capsule ids of every rod capsule's screen bounding box."""
        cam = self.camera
        H, W = cam.height, cam.width
        uvw = P @ cam.K.T
        z = P[:, 2]
        if np.any(z <= self.radius):
            raise ValueError("the rod comes closer to the camera than its radius (camera inside the rod?)")
        uv = uvw[:, :2] / z[:, None]
        rpx = cam.K[0, 0] * self.radius / (z - self.radius) + 1.5
        A, B = slice(0, -1), slice(1, None)
        pad = np.maximum(rpx[A], rpx[B])
        u0 = np.floor(np.minimum(uv[A, 0], uv[B, 0]) - pad).clip(0, W - 1).astype(np.int64)
        u1 = np.ceil(np.maximum(uv[A, 0], uv[B, 0]) + pad).clip(0, W - 1).astype(np.int64)
        v0 = np.floor(np.minimum(uv[A, 1], uv[B, 1]) - pad).clip(0, H - 1).astype(np.int64)
        v1 = np.ceil(np.maximum(uv[A, 1], uv[B, 1]) + pad).clip(0, H - 1).astype(np.int64)
        w = u1 - u0 + 1
        n = w * (v1 - v0 + 1)
        seg = np.repeat(np.arange(len(n)), n)
        start = np.concatenate([[0], np.cumsum(n)[:-1]])
        k = np.arange(seg.size) - start[seg]
        return v0[seg] + k // w[seg], u0[seg] + k % w[seg], seg

    def render(self, centreline_B, rng: np.random.Generator):
        """Centreline (K, 3) in B (m) -> rgb (H, W, 3) uint8, depth (H, W) float32 m, mask (H, W) bool."""
        cam, sc = self.camera, self.scene
        H, W = cam.height, cam.width
        P_B = self._resample(centreline_B)
        P = cam.to_camera(P_B)
        v, u, seg = self._rod_pixels(P)
        d = self.rays[v, u]
        t = ray_capsule(d, P[seg], P[seg + 1], self.radius)
        z = t * d[:, 2]
        hit = np.isfinite(z)
        v, u, seg, d, t, z = v[hit], u[hit], seg[hit], d[hit], t[hit], z[hit]
        pix = v * W + u
        zbuf = self.static_depth.reshape(-1).astype(np.float64).copy()
        np.minimum.at(zbuf, pix, z)
        win = z <= zbuf[pix]
        pix, seg, d, t = pix[win], seg[win], d[win], t[win]
        pix, first = np.unique(pix, return_index=True)
        seg, d, t = seg[first], d[first], t[first]
        X = t[:, None] * d
        A, ba = P[seg], P[seg + 1] - P[seg]
        lam = np.clip(np.einsum("ij,ij->i", X - A, ba) / np.einsum("ij,ij->i", ba, ba), 0.0, 1.0)
        normal = X - (A + lam[:, None] * ba)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        seg_len = np.linalg.norm(np.diff(P_B, axis=0), axis=1)
        s_hit = np.concatenate([[0.0], np.cumsum(seg_len)])[seg] + lam * seg_len[seg]
        ring = 1.0 - 0.12 * np.exp(-0.5 * ((np.mod(s_hit, sc.ring_pitch) - 0.5 * sc.ring_pitch) / 0.0012) ** 2)
        colour = np.asarray(sc.rod_albedo)[None, :] * (self._shade(normal, d) * ring)[:, None]

        rgb = self.static_rgb.reshape(-1, 3).copy()
        rgb[pix] = colour
        depth = zbuf.astype(np.float32)
        mask = np.zeros(H * W, bool)
        mask[pix] = True
        gain = 1.0 + 0.02 * rng.standard_normal()
        img = rgb.reshape(H, W, 3) * self.vignette * (255.0 * gain)
        img += sc.noise_sigma * rng.standard_normal((H, W, 3))
        return (np.clip(img, 0, 255).astype(np.uint8), depth.reshape(H, W), mask.reshape(H, W))
