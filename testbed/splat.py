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

The pieces: ``testbed.splat_scene`` (Rect, box_faces, SplatScene: what is drawn), ``testbed.surfels``
(the rod's discs), ``testbed.splat_raster`` (z-buffering the discs); this module casts the static scene,
shades and finishes the image (SplatRenderer).
"""
from __future__ import annotations

import cv2
import numpy as np

from .camera import Camera
from .splat_raster import _ray_grid, splat_surfels, supersampled_intrinsics
from .splat_scene import TIP_CAPS, Rect, SplatScene, box_faces
from .surfels import Surfels, rod_surfels, transport_frames

__all__ = ["Rect", "box_faces", "SplatScene", "SplatRenderer", "Surfels", "supersampled_intrinsics",
           "transport_frames", "rod_surfels", "splat_surfels", "TIP_CAPS"]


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
