"""Tiny analytic ray-caster for the shape tests: a tube of radius r around a 3-D curve, a plate, a pinhole camera.

Pixel centres sit at integer (u, v) (OpenCV). Rays are (x/z, y/z, 1), so the ray parameter equals z-depth.
Cylinders and spheres are hit with rigdata.geometry's ray_capsule / ray_sphere (the one ray-capsule
intersection of the code base), on unit rays scaled back to z-depth.
"""

from __future__ import annotations

import numpy as np

from rigdata.geometry import ray_capsule, ray_sphere


def arc_B(length=0.15, curvature=0.0, azimuth=0.0, n=61, out_of_plane=0.0):
    """Return (n, 3) points in B of a circular arc from the origin along +z bending toward azimuth (rad).

    out_of_plane adds a small quadratic sideways sag (m at the tip) to make a non-planar curve.
    """
    s = np.linspace(0.0, length, n)
    if abs(curvature) < 1e-9:
        x, z = np.zeros_like(s), s
    else:
        x, z = (1 - np.cos(curvature * s)) / curvature, np.sin(curvature * s) / curvature
    c, si = np.cos(azimuth), np.sin(azimuth)
    side = out_of_plane * (s / length) ** 2
    return np.stack([c * x - si * side, si * x + c * side, z], axis=1)


def side_camera(f=600.0, width=640, height=480, distance=0.45, lift=0.075, yaw=0.0):
    """Return (K, R_CB, t_CB) of a camera looking at the rod from the side (along +y_B, image up = +z_B)."""
    K = np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1.0]])
    R0 = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])   # rotate the rig about z_B
    R = R0 @ Rz
    t = np.array([0.0, lift, distance])
    return K, R, t


def to_C(points_B, R, t):
    """Map (N, 3) points from B to C."""
    return np.asarray(points_B) @ R.T + t


def _rays(width, height, K):
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def _unit(D):
    """Unit rays and their z components (1/|D| for rays (x/z, y/z, 1)): a unit-ray hit t is at z-depth t dz."""
    Dn = D / np.linalg.norm(D, axis=1, keepdims=True)
    return Dn, Dn[:, 2]


def _cyl_hit(D, A, B, r):
    Dn, dz = _unit(D)
    return ray_capsule(Dn, A, B, r, ends=False) * dz


def _sphere_hit(D, C, r):
    Dn, dz = _unit(D)
    return ray_sphere(Dn, C, r) * dz


def _disc_hit(D, E, nrm, r):
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (E @ nrm) / (D @ nrm)
    P = t[:, None] * D - E
    t[~((np.einsum("ij,ij->i", P, P) <= r * r) & (t > 0))] = np.inf
    return t


def render_tube(curve_C, radius, K, width=640, height=480, plate=None, background_depth=np.nan,
                cap="flat", rod_rgb=(230, 120, 40), seed=0):
    """Ray-cast a tube (radius m) around curve_C (N, 3 in C); returns dict(mask, depth, rgb, plate_mask).

    plate: optional dict(point=(3,), normal=(3,), u_axis=(3,), half=(hu, hv)) rectangle in C.
    cap: "flat" discs or "round" hemispheres at the two ends.
    """
    curve = np.asarray(curve_C, dtype=float)
    D = _rays(width, height, K).reshape(-1, 3)
    depth = np.full(len(D), np.inf)
    uvw = curve @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    pad = radius * K[0, 0] / curve[:, 2].min() + 3
    u0, v0 = np.floor(uv.min(0) - pad).astype(int)
    u1, v1 = np.ceil(uv.max(0) + pad).astype(int)
    U, V = np.meshgrid(np.arange(width), np.arange(height))
    box = ((U >= u0) & (U <= u1) & (V >= v0) & (V <= v1)).reshape(-1)
    idx = np.flatnonzero(box)
    Db = D[idx]
    tb = np.full(len(idx), np.inf)
    for i in range(len(curve) - 1):
        tb = np.minimum(tb, _cyl_hit(Db, curve[i], curve[i + 1], radius))
    joints = range(len(curve)) if cap == "round" else range(1, len(curve) - 1)
    ends = [(curve[0], (curve[0] - curve[1]) / np.linalg.norm(curve[0] - curve[1])),
            (curve[-1], (curve[-1] - curve[-2]) / np.linalg.norm(curve[-1] - curve[-2]))]
    for i in joints:
        ts = _sphere_hit(Db, curve[i], radius)
        if cap == "flat":   # joint spheres must not bulge past the flat end faces
            hit = np.flatnonzero(np.isfinite(ts))
            for E, nrm in ends:
                with np.errstate(invalid="ignore", over="ignore"):
                    beyond = ((ts[hit, None] * Db[hit] - E) @ nrm) > 0
                ts[hit[beyond]] = np.inf
        tb = np.minimum(tb, ts)
    if cap == "flat":
        for E, F in ((curve[0], curve[1]), (curve[-1], curve[-2])):
            nrm = (E - F) / np.linalg.norm(E - F)
            tb = np.minimum(tb, _disc_hit(Db, E, nrm, radius))
    depth[idx] = tb
    rod = np.isfinite(depth)
    plate_mask = np.zeros(len(D), dtype=bool)
    if plate is not None:
        p = np.asarray(plate["point"], float)
        n = np.asarray(plate["normal"], float)
        n = n / np.linalg.norm(n)
        ua = np.asarray(plate["u_axis"], float)
        ua = ua - (ua @ n) * n
        ua /= np.linalg.norm(ua)
        va = np.cross(n, ua)
        with np.errstate(divide="ignore", invalid="ignore"):
            tp = (p @ n) / (D @ n)
        P = tp[:, None] * D - p
        hu, hv = plate["half"]
        on = (tp > 0) & (np.abs(P @ ua) <= hu) & (np.abs(P @ va) <= hv)
        front = on & (tp < depth)
        depth[front] = tp[front]
        plate_mask = front
    mask = np.isfinite(depth) & ~plate_mask
    depth[~np.isfinite(depth)] = background_depth
    depth = depth.reshape(height, width).astype(np.float32)
    mask = mask.reshape(height, width)
    plate_mask = plate_mask.reshape(height, width)
    rgb = _shade(depth, mask, plate_mask, rod_rgb, seed)
    return {"mask": mask, "depth": depth, "rgb": rgb, "plate_mask": plate_mask}


def _shade(depth, mask, plate_mask, rod_rgb, seed):
    rng = np.random.default_rng(seed)
    H, W = depth.shape
    rgb = np.empty((H, W, 3), dtype=float)
    rgb[:] = (60, 70, 80)
    rgb[plate_mask] = (170, 170, 175)
    z = np.where(mask, depth, np.nan)
    gy, gx = np.gradient(np.nan_to_num(z, nan=np.nanmax(z) if mask.any() else 0.0))
    shade = 1.0 / np.sqrt(1.0 + (gx * 300) ** 2 + (gy * 300) ** 2)
    rgb[mask] = np.asarray(rod_rgb, float)[None, :] * (0.55 + 0.45 * shade[mask])[:, None]
    rgb += rng.normal(0.0, 3.0, rgb.shape)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def scene(curvature=8.0, azimuth=0.0, length=0.15, radius=0.01, f=600.0, width=640, height=480,
          yaw=0.0, out_of_plane=0.0, plate=None, cap="flat", distance=0.45, lift=0.075):
    """Render a rod scene; returns dict with mask, depth, rgb, K, R, t, truth_B, truth_C, base_uv."""
    K, R, t = side_camera(f, width, height, distance=distance, lift=lift, yaw=yaw)
    truth_B = arc_B(length, curvature, azimuth, out_of_plane=out_of_plane)
    truth_C = to_C(truth_B, R, t)
    img = render_tube(truth_C, radius, K, width, height, plate=plate, cap=cap)
    b = K @ t
    img.update(K=K, R=R, t=t, truth_B=truth_B, truth_C=truth_C, base_uv=b[:2] / b[2])
    return img
