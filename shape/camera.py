"""Pinhole camera helpers: frame changes between C and B, projection and back-projection (OpenCV convention)."""

from __future__ import annotations

import numpy as np

from cosserat.validation import as_count, as_float_array, as_point_array, as_vector

from ._checks import as_intrinsics, as_rotation


def camera_to_base(points_C, R_CB, t_CB) -> np.ndarray:
    """Map (N, 3) points from camera frame C to base frame B (m), inverting x_C = R_CB x_B + t_CB.

    >>> camera_to_base([[0.0, 0.0, 0.5]], np.eye(3), [0.0, 0.0, 0.5])
    array([[0., 0., 0.]])
    """
    P = as_point_array("points_C", points_C)
    R = as_rotation("R_CB", R_CB)
    t = as_vector("t_CB", t_CB, 3)
    return (P - t) @ R


def base_to_camera(points_B, R_CB, t_CB) -> np.ndarray:
    """Map (N, 3) points from base frame B to camera frame C (m): x_C = R_CB x_B + t_CB."""
    P = as_point_array("points_B", points_B)
    R = as_rotation("R_CB", R_CB)
    t = as_vector("t_CB", t_CB, 3)
    return P @ R.T + t


def project(points_C, K) -> np.ndarray:
    """Project (N, 3) camera-frame points (m, z > 0) to (N, 2) pixel coordinates (u, v)."""
    P = as_point_array("points_C", points_C)
    K = as_intrinsics("K", K)
    if np.any(P[:, 2] <= 0):
        raise ValueError("points_C must lie in front of the camera (z > 0)")
    uvw = P @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def pixel_rays(uv, K) -> np.ndarray:
    """Return (N, 3) ray directions (x/z, y/z, 1) for pixels (N, 2): a point at z-depth z is z * ray."""
    uv = as_float_array("uv", uv)
    if uv.ndim not in (1, 2) or uv.shape[-1] != 2:
        raise ValueError(f"uv must be pixels of shape (N, 2), got shape {uv.shape}")
    uv = uv.reshape(-1, 2)
    if not np.all(np.isfinite(uv)):
        raise ValueError("uv must be finite pixel coordinates (no NaN or inf)")
    return rays_of(uv, as_intrinsics("K", K))


def rays_of(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """pixel_rays without the argument checks, for callers whose pixels (N, 2) and K are already valid."""
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * (uv[:, 1] - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=1)


def backproject(uv, z, K) -> np.ndarray:
    """Back-project pixels (N, 2) with z-depths (N,) in metres (finite, > 0: in front of the camera) to (N, 3)
    camera-frame points."""
    rays = pixel_rays(uv, K)
    z = as_float_array("z", z).reshape(-1)
    if z.shape != (len(rays),):
        raise ValueError(f"z must hold one depth per pixel: {len(rays)} pixels in uv, {z.size} depths in z")
    bad = ~(np.isfinite(z) & (z > 0))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"z must be finite z-depths > 0 m (in front of the camera): z[{k}] = {z[k]}")
    return rays * z[:, None]


def base_pixel(K, R_CB, t_CB) -> np.ndarray:
    """Return the (2,) pixel (u, v) where the base frame origin (the rod's base centre) projects."""
    return project(as_vector("t_CB", t_CB, 3)[None, :], K)[0]


def plane_to_camera(point_B, normal_B, R_CB, t_CB) -> tuple[np.ndarray, np.ndarray]:
    """Return (point_C, unit normal_C) of a plane given in B by a point and a normal."""
    R = as_rotation("R_CB", R_CB)
    p = as_vector("plane point", point_B, 3)
    n = as_vector("plane normal", normal_B, 3)
    norm = np.linalg.norm(n)
    if norm == 0:
        raise ValueError("plane normal must be non-zero")
    return R @ p + as_vector("t_CB", t_CB, 3), R @ (n / norm)


def plane_depth(shape_hw, K, point_C, normal_C) -> np.ndarray:
    """Return the (H, W) z-depth (m) of a plane in C at every pixel (NaN where the ray misses it)."""
    hw = as_float_array("shape_hw", shape_hw).reshape(-1)
    if hw.shape != (2,):
        raise ValueError(f"shape_hw must be (H, W), got {shape_hw!r}")
    H, W = as_count("shape_hw[0] (H)", hw[0], 1, 100_000), as_count("shape_hw[1] (W)", hw[1], 1, 100_000)
    K = as_intrinsics("K", K)
    p = as_vector("point_C", point_C, 3)
    n = as_vector("normal_C", normal_C, 3)
    if not np.linalg.norm(n) > 0:
        raise ValueError("normal_C must be non-zero (a plane's normal)")
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = pixel_rays(np.stack([u.ravel(), v.ravel()], 1), K)
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (p @ n) / denom
    z[(np.abs(denom) < 1e-12) | ~(z > 0)] = np.nan
    return z.reshape(H, W)
