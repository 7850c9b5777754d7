"""The rod's axis depth along its image curve: band samples of the depth image, the tube's lift in front of
the axis, a robust P-spline fit of the axis z-depth (metres), and the checks that the depth is metric."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import spline
from ._stats import median
from .camera import rays_of
from .image_curve import ImageCurve, curve_inside, lookup, normals
from .skeleton import SkeletonPath

__all__ = ["AxisDepthFit", "fit_axis_depth", "supported", "check_depth_on_rod", "MAX_DEPTH_M", "DEPTH_SCALE_FACTOR"]

_BAND = np.linspace(-0.6, 0.6, 7)   # lateral depth samples, in units of the silhouette half-width
_MIN_SIN = 0.3                      # cap of the 1/sin(view angle) radius correction
MAX_DEPTH_M = 50.0                  # m: a rod seen farther away than this is a units error (millimetres)
DEPTH_SCALE_FACTOR = 30.0           # silhouette-implied radius vs rod_radius beyond this factor: wrong depth units


@dataclass(frozen=True)
class AxisDepthFit:
    """The fitted axis depth z(t) along an image curve, and what it was fitted on."""

    curve: "ImageCurve"
    K: np.ndarray
    knots: np.ndarray
    coef: np.ndarray
    tq: np.ndarray          # dense curve parameters of the fit domain
    t_used: np.ndarray      # station parameters that carried the fit
    ext: np.ndarray         # (2,) pixels by which the silhouette overshoots the base and tip centres
    depth_rms: float        # robust RMS residual, m

    def points(self, t) -> np.ndarray:
        """Return (len(t), 3) camera-frame centreline points at curve parameters t."""
        return spline.evaluate(t, self.knots, self.coef)[:, 0:1] * rays_of(self.curve(t), self.K)


def fit_axis_depth(curve: "ImageCurve", depth: np.ndarray, K: np.ndarray, r: float, caps) -> AxisDepthFit:
    """Fit the axis z-depth along the curve (P-spline, Huber), iterating the view angle and end extents."""
    f = float(np.sqrt(K[0, 0] * K[1, 1]))
    ts, z_band, x_band = _sample_depth(curve, depth, f)
    finite = np.isfinite(z_band).sum(axis=1) >= 3
    if finite.sum() < 4:
        raise ValueError("depth has too few finite values along the rod (need at least 4 stations)")
    tq = np.linspace(curve.t0, curve.t1, int(np.clip(curve.t1 - curve.t0, 100, 300)))
    rays_q, rays_s = rays_of(curve(tq), K), rays_of(curve(ts), K)
    ray_norm = np.linalg.norm(rays_s, axis=1)
    sin_phi = np.ones(len(ts))
    knots = spline.knot_vector(curve.t0, curve.t1, int(np.clip((curve.t1 - curve.t0) / (2 * curve.hw), 4, 16)))
    ext = np.array([curve.hw, curve.hw])
    B_s, B_q = spline.design(ts, knots), spline.design(tq, knots)
    for _ in range(3):
        sel = finite & (ts >= curve.t0 + ext[0] + 1.0) & (ts <= curve.t1 - ext[1] - 1.0)
        if sel.sum() < 4:
            sel = finite
        z_c = _axis_depth(z_band, x_band, r, sin_phi, ray_norm)
        coef = spline.fit(ts[sel], z_c[sel], knots, lam=1e-2, huber=1.5, B=B_s[sel])
        Pq = (B_q @ coef)[:, 0:1] * rays_q
        tangent = np.gradient(Pq, tq, axis=0)
        T_s = np.stack([np.interp(ts, tq, tangent[:, i]) for i in range(3)], axis=1)
        sin_phi = _sin_angle(rays_s, T_s)
        ext = _end_extents(rays_q, tangent, Pq, r, f, caps, 0.25 * (curve.t1 - curve.t0))
    res = (z_c - (B_s @ coef)[:, 0])[sel]
    return AxisDepthFit(curve, K, knots, coef, tq, ts[sel], ext, 1.4826 * median(np.abs(res)))


def check_depth_on_rod(depth: np.ndarray, path: SkeletonPath, K=None, r: float = 0.0) -> None:
    """Raise ValueError when the depth image holds no finite positive value on the rod's pixels, or (given K and
    the rod radius r) when its scale cannot be metres: the silhouette width then implies an absurd radius."""
    r0, c0 = path.offset
    h, w = path.component.shape
    crop = depth[r0:r0 + h, c0:c0 + w]
    vals = crop[path.component]
    ok = np.isfinite(vals) & (vals > 0)
    if not ok.any():
        raise ValueError("depth has no finite positive values on the rod pixels (all NaN, inf or <= 0)")
    if K is None:
        return
    z = median(vals[ok])
    if z > MAX_DEPTH_M:
        raise ValueError(f"depth on the rod is {z:.4g} (median), more than {MAX_DEPTH_M:g} m: depth must be metres "
                         "(millimetres? divide by 1000)")
    if r > 0:
        implied = path.half_width * z / float(K[0, 0])          # radius the silhouette width implies at that depth
        ratio = implied / r
        if not 1.0 / DEPTH_SCALE_FACTOR < ratio < DEPTH_SCALE_FACTOR:
            raise ValueError(f"depth scale does not fit the rod: at the median depth {z:.4g} m on the rod the "
                             f"silhouette ({2 * path.half_width:.1f} px wide) implies a radius of {implied:.3g} m, "
                             f"{ratio:.3g} x rod_radius = {r:g} m with K's focal length fx = {float(K[0, 0]):.4g} px: "
                             "depth must be metric z-depth in metres (millimetres, or relative depth not aligned?), "
                             "K this camera's intrinsics and rod_radius the rod's")


def _sample_depth(curve: ImageCurve, depth: np.ndarray, f: float):
    """Return station parameters ts (M,), band depths z (M, B) (m, NaN off the rod) and lateral offsets x (M, B) (m)."""
    ts = np.arange(curve.t0 + 1.0, curve.t1 - 1.0 + 1e-9, max(1.0, curve.hw / 8.0))
    p = curve(ts)
    nrm = normals(curve.tangent(ts))
    k = _BAND * curve.hw
    Q = p[:, None, :] + k[None, :, None] * nrm[:, None, :]
    z = lookup(depth, Q.reshape(-1, 2)).reshape(Q.shape[:-1])
    z[~curve_inside(curve, Q)] = np.nan
    return ts, z, k[None, :] * z / f


def _axis_depth(z: np.ndarray, x: np.ndarray, r: float, sin_phi: np.ndarray, ray_norm: np.ndarray) -> np.ndarray:
    """Return the robust z-depth (M,) of the axis behind each station from its band samples (NaN if < 3).

    The rod's surface seen at lateral offset x lies (r / sin phi) sqrt(1 - x^2 / r^2) in front of the
    axis along the viewing ray (an elliptical section for an axis at angle phi to the ray).
    """
    if r > 0:
        lift = (r / sin_phi)[:, None] * np.sqrt(np.clip(1.0 - (x / r) ** 2, 0.0, 1.0)) / ray_norm[:, None]
    else:
        lift = 0.0
    zc = np.sort(z + lift, axis=1)                     # NaNs sort last
    count = np.isfinite(zc).sum(axis=1)
    rows = np.arange(len(zc))
    lo = np.clip((count - 1) // 2, 0, zc.shape[1] - 1)
    hi = np.clip(count // 2, 0, zc.shape[1] - 1)
    med = 0.5 * (zc[rows, lo] + zc[rows, hi])
    med[count < 3] = np.nan
    return med


def _end_extents(rays, tangent, P, r, f, caps, cap_px) -> np.ndarray:
    """Return (2,) pixels by which the silhouette overshoots the base and tip centres.

    A flat end face of radius r seen at angle phi to its axis reaches r|cos(phi)| past its centre, a
    hemispherical cap r; an occluded ("open") end none.
    """
    out = np.zeros(2)
    for k, end in enumerate((0, -1)):
        if caps[k] == "open":
            continue
        ray = rays[end] / np.linalg.norm(rays[end])
        tan = tangent[end] / max(np.linalg.norm(tangent[end]), 1e-300)
        extent = r * (abs(ray @ tan) if caps[k] == "flat" else 1.0)
        out[k] = min(extent * f / P[end, 2], cap_px)
    return out


def _sin_angle(rays: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Return sin of the angle between viewing rays and curve tangents, clipped below at _MIN_SIN."""
    a = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    b = tangents / np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-300)
    return np.clip(np.linalg.norm(np.cross(a, b), axis=1), _MIN_SIN, 1.0)


def supported(t_out: np.ndarray, t_valid: np.ndarray, reach: float) -> np.ndarray:
    """Return whether each parameter in t_out lies within `reach` of a valid depth station."""
    idx = np.clip(np.searchsorted(t_valid, t_out), 1, len(t_valid) - 1)
    gap = np.minimum(np.abs(t_out - t_valid[idx - 1]), np.abs(t_out - t_valid[idx]))
    return gap <= reach
