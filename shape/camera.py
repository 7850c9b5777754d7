"""Pinhole camera helpers: frame changes between C and B, projection and back-projection (OpenCV convention)."""

from __future__ import annotations

import numpy as np

from ._checks import as_intrinsics, as_points, as_rotation, as_vector


def camera_to_base(points_C, R_CB, t_CB) -> np.ndarray:
    """Map (N, 3) points from camera frame C to base frame B (m), inverting x_C = R_CB x_B + t_CB.

    >>> camera_to_base([[0.0, 0.0, 0.5]], np.eye(3), [0.0, 0.0, 0.5])
    array([[0., 0., 0.]])
    """
    P = as_points("points_C", points_C)
    R = as_rotation("R_CB", R_CB)
    t = as_vector("t_CB", t_CB, 3)
    return (P - t) @ R


def base_to_camera(points_B, R_CB, t_CB) -> np.ndarray:
    """Map (N, 3) points from base frame B to camera frame C (m): x_C = R_CB x_B + t_CB."""
    P = as_points("points_B", points_B)
    R = as_rotation("R_CB", R_CB)
    t = as_vector("t_CB", t_CB, 3)
    return P @ R.T + t


def project(points_C, K) -> np.ndarray:
    """Project (N, 3) camera-frame points (m, z > 0) to (N, 2) pixel coordinates (u, v)."""
    P = as_points("points_C", points_C)
    K = as_intrinsics("K", K)
    if np.any(P[:, 2] <= 0):
        raise ValueError("points_C must lie in front of the camera (z > 0)")
    uvw = P @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def pixel_rays(uv, K) -> np.ndarray:
    """Return (N, 3) ray directions (x/z, y/z, 1) for pixels (N, 2): a point at z-depth z is z * ray."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    K = as_intrinsics("K", K)
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * (uv[:, 1] - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=1)


def backproject(uv, z, K) -> np.ndarray:
    """Back-project pixels (N, 2) with z-depths (N,) in metres to (N, 3) camera-frame points."""
    z = np.asarray(z, dtype=float).reshape(-1, 1)
    return pixel_rays(uv, K) * z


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
    H, W = int(shape_hw[0]), int(shape_hw[1])
    K = as_intrinsics("K", K)
    p = as_vector("point_C", point_C, 3)
    n = as_vector("normal_C", normal_C, 3)
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = pixel_rays(np.stack([u.ravel(), v.ravel()], 1), K)
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (p @ n) / denom
    z[(np.abs(denom) < 1e-12) | ~(z > 0)] = np.nan
    return z.reshape(H, W)
