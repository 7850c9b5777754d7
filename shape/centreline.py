"""Mask + metric depth + K -> metric 3-D centreline in the camera frame (the package's main entry point)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosserat.validation import as_count, as_positive, as_vector
from rigdata.geometry import as_tip_cap

from ._checks import as_intrinsics, as_mask, check_depth, check_field_of_view
from .axis_depth import check_depth_on_rod, fit_axis_depth, supported
from .camera import camera_to_base, project
from .image_curve import ImageCurve, end_occlusion
from .skeleton import trace_skeleton
from .tip import EndFace, locate_tip
from .tip_placement import as_plane, far_end, onto_end_face, onto_plane

MAX_POINTS = 100_000                # centreline samples: far more than pixels along any rod


@dataclass(frozen=True)
class Reconstruction:
    """A reconstructed centreline (camera frame C, metres) with what was visible and how it was supported."""

    points: np.ndarray        # (n, 3) centreline in C, ordered base -> visible tip end, uniform in arc length
    uv: np.ndarray            # (n, 2) pixel positions of the points' projections
    valid: np.ndarray         # (n,) bool: depth data supports the point (False: extrapolated along the curve)
    length: float             # arc length of the reconstructed (visible) curve, m
    visible_fraction: float   # length / rod_length (NaN if no rod_length was given)
    tip_on_plane: bool        # the tip was seen dipping into the given contact plane (plane-cut cap model used)
    tip_occluded: bool        # the far end is cut by the image border, an occluder or is shorter than rod_length
    base_occluded: bool       # the base end is cut by the image border or an occluder
    depth_rms: float          # robust RMS of the depth fit residual, m
    end_face: EndFace | None = None   # the flat end face's fitted outline when it placed the tip centre

    @property
    def partial(self) -> bool:
        """True when part of the rod is hidden (either end occluded)."""
        return self.tip_occluded or self.base_occluded

    def to_base(self, R_CB, t_CB) -> np.ndarray:
        """Return the (n, 3) points in the base frame B (m) given the camera pose x_C = R_CB x_B + t_CB."""
        return camera_to_base(self.points, R_CB, t_CB)


def reconstruct_centreline(mask, depth, K, base_uv, rod_radius: float = 0.01, n_points: int = 50) -> np.ndarray:
    """Return (n_points, 3) centreline points in camera frame C (m), base -> tip, from a mask and metric z-depth.

    mask (H, W) bool, depth (H, W) z-depth in metres, K (3, 3), base_uv a pixel near the base end.
    A straight rod 5 pixels wide, 0.5 m away, its base at the bottom of a 30 x 40 image:

    >>> mask = np.zeros((40, 30), bool); mask[4:36, 13:18] = True
    >>> depth = np.where(mask, 0.5, np.nan)
    >>> K = np.array([[300.0, 0, 15], [0, 300.0, 20], [0, 0, 1]])
    >>> pts = reconstruct_centreline(mask, depth, K, base_uv=(15, 35), rod_radius=0.004, n_points=5)
    >>> pts.shape, bool(pts[0, 1] > pts[-1, 1])       # base -> tip runs up the image (y_C points down)
    ((5, 3), True)
    >>> round(float(pts[0, 2]), 3)                     # behind the visible surface (z = 0.5 m)
    0.504
    """
    return reconstruct(mask, depth, K, base_uv, rod_radius=rod_radius, n_points=n_points).points


def reconstruct(mask, depth, K, base_uv, rod_radius: float = 0.01, n_points: int = 50, *,
                rod_length: float | None = None, tip_cap: str = "flat", occluder=None,
                plane=None) -> Reconstruction:
    """Reconstruct the rod centreline in C (m) and report visibility; see reconstruct_centreline for inputs.

    rod_length (m) enables the length prior (visible fraction, tip occlusion); tip_cap "flat" or "round"
    (hemispherical tip: the silhouette overshoots the tip centre by one radius); occluder an optional (H, W)
    bool mask of things that may hide the rod; plane an optional (point_C, normal_C) contact plane: a tip
    seen dipping into it is modelled as cut by it and put on it (tip_on_plane).
    """
    mask = as_mask("mask", mask)
    depth = check_depth("depth", depth, mask.shape)
    K = as_intrinsics("K", K)
    r = as_positive("rod_radius", rod_radius, allow_zero=True)
    n = as_count("n_points", n_points, minimum=2, maximum=MAX_POINTS)
    if rod_length is not None:
        rod_length = as_positive("rod_length", rod_length)
    as_tip_cap(tip_cap)
    plane = None if plane is None else as_plane(plane)
    occ = None
    if occluder is not None:
        occ = as_mask("occluder", occluder)
        if occ.shape != mask.shape:
            raise ValueError(f"occluder shape {occ.shape} does not match mask shape {mask.shape}")
    base = as_vector("base_uv", base_uv, 2)
    h, w = mask.shape
    check_field_of_view("K", K, (h, w))
    if not (-w <= base[0] <= 2 * w and -h <= base[1] <= 2 * h):
        raise ValueError(f"base_uv {tuple(base.tolist())} px is far outside the {w}x{h} image (more than one image "
                         "size beyond its border): it cannot tell which end of the rod is the base")
    path = trace_skeleton(mask, base)
    check_depth_on_rod(depth, path, K, r)
    curve = ImageCurve.from_path(path)
    tip_occ_seed = end_occlusion(curve, path, occ)[1]
    curve = curve.refined(path, depth, K, r, plane, occ, "open" if tip_occ_seed else tip_cap)
    base_occ, tip_occ = end_occlusion(curve, path, occ)
    caps = ("open" if base_occ else "flat", "open" if tip_occ else tip_cap)
    fit = fit_axis_depth(curve, depth, K, r, caps)
    # the silhouette overshoots the centreline ends (end face or cap): pull the visible ends back
    tq = np.linspace(curve.t0 + fit.ext[0], curve.t1, len(fit.tq))
    Pq = fit.points(tq)
    on_plane, face, tip, tip_seen = False, None, None, False
    if not tip_occ and r > 0:
        k = locate_tip(Pq, tq, far_end(curve, path), curve.db, r, tip_cap, K,
                       plane if curve.cut_tail else None)
        Pq, tq = Pq[:k + 1], tq[:k + 1]
        on_plane = plane is not None and curve.cut_tail
        if on_plane:                       # seen touching: the tip centre lies on the plane
            Pq, tq = onto_plane(Pq, tq, plane, r)
        elif tip_cap == "flat":            # the end face's outline, where resolved, places the tip centre
            Pq, tq, face, tip, tip_seen = onto_end_face(Pq, tq, path, depth, K, r)
    P_all = Pq if tip is None else np.vstack([Pq, tip])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P_all, axis=0), axis=1))])
    end_len = float(cum[-1])
    s_out = np.linspace(0.0, end_len, n)
    points = np.stack([np.interp(s_out, cum, P_all[:, i]) for i in range(3)], axis=1)
    on_curve = s_out <= cum[len(Pq) - 1] + 1e-12      # not on the chord from the curve's cut to the face centre
    t_out = np.interp(np.minimum(s_out, cum[len(Pq) - 1]), cum[:len(Pq)], tq)
    valid = supported(t_out, fit.t_used, 2.0 * curve.hw + 1.0) & on_curve
    uv = curve(t_out)
    if tip is not None:
        valid[-1] = tip_seen               # the face centre's depth is measured, not extrapolated
        uv[~on_curve] = project(points[~on_curve], K)
    frac = float("nan")
    if rod_length is not None:
        frac = float(min(end_len / rod_length, 1.0))
        tip_occ = tip_occ or end_len < rod_length - max(2.0 * r, 0.05 * rod_length)
    return Reconstruction(points=points, uv=uv, valid=valid, length=end_len, visible_fraction=frac,
                          tip_on_plane=bool(on_plane), tip_occluded=bool(tip_occ), base_occluded=bool(base_occ),
                          depth_rms=fit.depth_rms, end_face=face)
