"""Mask + metric depth + K -> metric 3-D centreline in the camera frame (the package's main entry point)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigdata.geometry import as_tip_cap

from . import spline
from ._checks import as_count, as_intrinsics, as_mask, as_positive, as_vector, check_depth, check_field_of_view
from .camera import camera_to_base, pixel_rays, project
from .skeleton import SkeletonPath, trace_skeleton
from .tip import EndFace, fit_end_face, locate_tip

_BAND = np.linspace(-0.6, 0.6, 7)   # lateral depth samples, in units of the silhouette half-width
_CUT_IN = 0.5     # a cut edge's inside pixel lies within this many radii of the plane
_CUT_COUNT = 2    # cut stations near the tip needed to call the tip touching the plane
_MIN_SIN = 0.3                      # cap of the 1/sin(view angle) radius correction
# stations this many half-widths before the silhouette's tip end are not used: their normals may meet the end
# face's rim, whose chords lie off the axis when the face is seen obliquely under perspective. A round cap's
# outline is a circle about the tip centre (symmetric chords): no guard. docs/shape.md has the measurements.
_TIP_GUARD = {"flat": 1.0, "round": 0.0, "open": 0.0}
# an end face turned less than this |cos| towards the camera is thin (b < a / 2) and a rim rounded by a pixel or two
# (a real edge, lens blur, a splatting renderer) reads as a tilt: the cap model (locate_tip) places such tips
FACE_MIN_COS = 0.5
_FACE_MARGIN = 1.5  # px inside the end face's rim: pixels there see the face, not its edge or the tube
_FACE_GAP = 1.0     # radii: a face centre hidden by the tube is measured only this close to the curve's cut
_EDGE_PX = 0.25   # px from the farthest mask-pixel centre to the silhouette edge it stands for
MAX_POINTS = 100_000                # centreline samples: far more than pixels along any rod
MAX_DEPTH_M = 50.0                  # m: a rod seen farther away than this is a units error (millimetres)
DEPTH_SCALE_FACTOR = 30.0           # silhouette-implied radius vs rod_radius beyond this factor: wrong depth units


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
    plane = None if plane is None else _as_plane(plane)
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
    _check_depth_on_rod(depth, path, K, r)
    curve = _ImageCurve.from_path(path)
    tip_occ_seed = _end_occlusion(curve, path, occ)[1]
    curve = curve.refined(path, depth, K, r, plane, occ, "open" if tip_occ_seed else tip_cap)
    base_occ, tip_occ = _end_occlusion(curve, path, occ)
    caps = ("open" if base_occ else "flat", "open" if tip_occ else tip_cap)
    fit = _fit_axis_depth(curve, depth, K, r, caps)
    # the silhouette overshoots the centreline ends (end face or cap): pull the visible ends back
    tq = np.linspace(curve.t0 + fit.ext[0], curve.t1, len(fit.tq))
    Pq = fit.points(tq)
    on_plane, face, tip, tip_seen = False, None, None, False
    if not tip_occ and r > 0:
        k = locate_tip(Pq, tq, _far_end(curve, path), curve.db, r, tip_cap, K,
                       plane if curve.cut_tail else None)
        Pq, tq = Pq[:k + 1], tq[:k + 1]
        on_plane = plane is not None and curve.cut_tail
        if on_plane:                       # seen touching: the tip centre lies on the plane
            Pq, tq = _onto_plane(Pq, tq, plane, r)
        elif tip_cap == "flat":            # the end face's outline, where resolved, places the tip centre
            Pq, tq, face, tip, tip_seen = _onto_end_face(Pq, tq, path, depth, K, r)
    P_all = Pq if tip is None else np.vstack([Pq, tip])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P_all, axis=0), axis=1))])
    end_len = float(cum[-1])
    s_out = np.linspace(0.0, end_len, n)
    points = np.stack([np.interp(s_out, cum, P_all[:, i]) for i in range(3)], axis=1)
    on_curve = s_out <= cum[len(Pq) - 1] + 1e-12      # not on the chord from the curve's cut to the face centre
    t_out = np.interp(np.minimum(s_out, cum[len(Pq) - 1]), cum[:len(Pq)], tq)
    valid = _supported(t_out, fit.t_used, 2.0 * curve.hw + 1.0) & on_curve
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


@dataclass(frozen=True)
class _DepthFit:
    """The fitted axis depth z(t) along an image curve, and what it was fitted on."""

    curve: "_ImageCurve"
    K: np.ndarray
    knots: np.ndarray
    coef: np.ndarray
    tq: np.ndarray          # dense curve parameters of the fit domain
    t_used: np.ndarray      # station parameters that carried the fit
    ext: np.ndarray         # (2,) pixels by which the silhouette overshoots the base and tip centres
    depth_rms: float        # robust RMS residual, m

    def points(self, t) -> np.ndarray:
        """Return (len(t), 3) camera-frame centreline points at curve parameters t."""
        return spline.evaluate(t, self.knots, self.coef)[:, 0:1] * pixel_rays(self.curve(t), self.K)


def _fit_axis_depth(curve: "_ImageCurve", depth: np.ndarray, K: np.ndarray, r: float, caps) -> _DepthFit:
    """Fit the axis z-depth along the curve (P-spline, Huber), iterating the view angle and end extents."""
    f = float(np.sqrt(K[0, 0] * K[1, 1]))
    ts, z_band, x_band = _sample_depth(curve, depth, f)
    finite = np.isfinite(z_band).sum(axis=1) >= 3
    if finite.sum() < 4:
        raise ValueError("depth has too few finite values along the rod (need at least 4 stations)")
    tq = np.linspace(curve.t0, curve.t1, int(np.clip(curve.t1 - curve.t0, 100, 300)))
    rays_q, rays_s = pixel_rays(curve(tq), K), pixel_rays(curve(ts), K)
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
    return _DepthFit(curve, K, knots, coef, tq, ts[sel], ext, float(1.4826 * np.median(np.abs(res))))


class _ImageCurve:
    """Smooth image-plane curve through ordered centre samples, extended along its end tangents to the silhouette."""

    def __init__(self, t: np.ndarray, uv: np.ndarray, hw: float, path: SkeletonPath):
        self.hw = hw
        self._path_inside = path.inside
        self.a, self.b = float(t[0]), float(t[-1])
        self.knots = spline.knot_vector(self.a, self.b, int(np.clip((self.b - self.a) / 12.0, 1, 40)))
        self.coef = spline.fit(t, uv, self.knots, lam=1e-3)
        pa, pb = spline.evaluate([self.a, self.b], self.knots, self.coef)
        # end directions from chords over ~2 half-widths: robust to a stray last station
        span = min(1.0 * hw, 0.25 * (self.b - self.a))
        qa, qb = spline.evaluate([self.a + span, self.b - span], self.knots, self.coef)
        da, db = pa - qa, pb - qb
        da = -da
        self.pa, self.pb = pa, pb
        self.da, self.db = da / np.linalg.norm(da), db / np.linalg.norm(db)
        self.ea = _march_to_edge(path, pa, -self.da, 3.0 * hw + 4.0)
        self.eb = _march_to_edge(path, pb, self.db, 3.0 * hw + 4.0)
        self.t0, self.t1 = self.a - self.ea, self.b + self.eb
        self.cut_tail = False      # the silhouette near the tip is cut by the contact plane

    @classmethod
    def from_path(cls, path: SkeletonPath) -> "_ImageCurve":
        """Fit the curve to the skeleton pixels, trimming one half-width at each end (skeleton spurs)."""
        uv = path.uv
        t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=1))])
        T = t[-1]
        if T < 3.0:
            raise ValueError("mask is too small to hold a rod: its skeleton is shorter than 3 pixels")
        trim = min(2.0 * path.half_width, 0.25 * T)
        keep = (t >= trim) & (t <= T - trim)
        return cls(t[keep], uv[keep], path.half_width, path)

    def refined(self, path: SkeletonPath, depth: np.ndarray, K: np.ndarray, r: float,
                plane=None, occluder=None, tip_cap: str = "flat") -> "_ImageCurve":
        """Return the curve refit through sub-pixel silhouette centres.

        At each station the two silhouette edges are found along the normal. An edge that is not a
        contour (the rod dips into the contact plane, which hides the rest of it, or meets the occluder
        mask) is not used: there the centre is put one projected radius in from the other edge. Two-sided stations narrower than 3/4 of the
        median (ends cut by the clamp or the cap) are left out, and so are the stations within
        ``_TIP_GUARD[tip_cap]`` half-widths of the tip end (an occluded tip: "open", none).
        """
        ts = np.arange(self.t0, self.t1 + 1e-9, max(1.0, self.hw / 8.0))
        p = self(ts)
        nrm = _normals(self.tangent(ts))
        delta = max(1.5, 0.25 * self.hw)
        edges, contour = [], []
        for sign in (1.0, -1.0):
            e = _edge_distance(self._path_inside, p, sign * nrm, 2.0 * self.hw + 4.0)
            edges.append(e)
            contour.append(~_cut_edge(depth, K, p + (sign * np.nan_to_num(e))[:, None] * nrm,
                                      sign * nrm, delta, r, plane, occluder))
        (e_pos, e_neg), (c_pos, c_neg) = edges, contour
        width = e_pos + e_neg
        both = np.isfinite(width) & (e_pos > 0) & (e_neg > 0)
        if both.sum() < 4:
            return self
        two = both & c_pos & c_neg
        if two.sum() >= 4:
            med = np.median(width[two])
            two &= (width >= 0.75 * med) & (width <= 1.25 * med)   # ends cut or normals tilted by spurs
        # near the base, normals may meet the end cut (the clamp edge) instead of a side
        two &= ts >= self.t0 + 1.2 * self.hw
        near_tip = ts > self.t1 - _TIP_GUARD[tip_cap] * self.hw
        centre = p + (0.5 * (e_pos - e_neg))[:, None] * nrm
        hw = float(np.median(0.5 * width[two])) if two.sum() >= 4 else self.hw
        if r > 0:
            z_axis = _lookup(depth, p) + r
            hw_loc = r * float(np.sqrt(K[0, 0] * K[1, 1])) / z_axis
            for e, c_this, c_other, sign in ((e_pos, c_pos, c_neg, 1.0), (e_neg, c_neg, c_pos, -1.0)):
                one = both & c_this & ~c_other & np.isfinite(hw_loc) & ~two & ~near_tip
                centre[one] = p[one] + (sign * (e[one] - hw_loc[one]))[:, None] * nrm[one]
                H, W = depth.shape                        # a centre beyond the image border is not seen
                one &= (centre[:, 0] >= 0) & (centre[:, 1] >= 0) & (centre[:, 0] <= W - 1) & (centre[:, 1] <= H - 1)
                two |= one
        two &= ~near_tip
        if two.sum() < 4:
            return self
        out = _ImageCurve(ts[two], centre[two], hw, path)
        cut = both & ~(c_pos & c_neg)
        out.cut_tail = bool(cut[ts >= self.t1 - 3.0 * hw].sum() >= _CUT_COUNT)
        return out

    def __call__(self, tq) -> np.ndarray:
        """Return (len(tq), 2) pixel positions at curve parameters tq (pixels of path length)."""
        tq = np.asarray(tq, dtype=float)
        out = spline.evaluate(tq, self.knots, self.coef)
        lo, hi = tq < self.a, tq > self.b
        out[lo] = self.pa + (tq[lo] - self.a)[:, None] * self.da
        out[hi] = self.pb + (tq[hi] - self.b)[:, None] * self.db
        return out

    def tangent(self, tq) -> np.ndarray:
        """Return (len(tq), 2) unit image tangents at curve parameters tq."""
        tq = np.asarray(tq, dtype=float)
        d = spline.derivative(np.clip(tq, self.a, self.b), self.knots, self.coef)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def _lookup(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Return image values at the nearest pixels of (N, 2) positions (NaN outside the image)."""
    c = np.rint(uv[:, 0]).astype(int)
    r = np.rint(uv[:, 1]).astype(int)
    H, W = image.shape
    ok = (r >= 0) & (r < H) & (c >= 0) & (c < W)
    out = np.full(len(uv), np.nan)
    out[ok] = image[r[ok], c[ok]]
    out[~(out > 0) | ~np.isfinite(out)] = np.nan       # depth: non-positive or non-finite is missing
    return out


def _edge_distance(inside_fn, p: np.ndarray, direction: np.ndarray, max_len: float) -> np.ndarray:
    """Return the distance (px, ~1/8 px resolution) from each p (N, 2) along direction (N, 2) to the silhouette edge.

    NaN where p itself is outside or no edge is met within max_len. Coarse 1-px march, then bisection.
    """
    steps = np.arange(0.0, max_len, 1.0)
    Q = p[:, None, :] + steps[None, :, None] * direction[:, None, :]
    inside = inside_fn(Q.reshape(-1, 2)).reshape(Q.shape[:-1])
    k = np.argmax(~inside, axis=1).astype(float)
    bad = inside.all(axis=1) | ~inside[:, 0]
    lo, hi = k - 1.0, k
    for _ in range(3):
        mid = 0.5 * (lo + hi)
        ins = inside_fn(p + mid[:, None] * direction)
        lo = np.where(ins, mid, lo)
        hi = np.where(ins, hi, mid)
    e = 0.5 * (lo + hi)
    e[bad] = np.nan
    return e


def _cut_edge(depth, K, edge_uv, outward, delta, r, plane, occluder) -> np.ndarray:
    """Return whether silhouette edge points (N, 2) are cut edges rather than contours.

    Cut: the edge lies on the image border, the pixel just outside is in the occluder mask, or both
    sides lie on the contact plane (the rod dips into the plate there).
    """
    out_uv = edge_uv + delta * outward
    H, W = depth.shape
    cut = ((edge_uv[:, 0] < 1.0) | (edge_uv[:, 1] < 1.0) |          # the image border hides the rest
           (edge_uv[:, 0] > W - 2.0) | (edge_uv[:, 1] > H - 2.0))
    if occluder is not None:
        cut |= _lookup(occluder.astype(float), out_uv) > 0.5
    if plane is not None:
        in_uv = edge_uv - delta * outward
        rays_out, rays_in = pixel_rays(out_uv, K), pixel_rays(in_uv, K)
        with np.errstate(divide="ignore", invalid="ignore"):
            zp_out = (plane[0] @ plane[1]) / (rays_out @ plane[1])
            zp_in = (plane[0] @ plane[1]) / (rays_in @ plane[1])
        cut |= (np.abs(_lookup(depth, out_uv) - zp_out) < 0.25 * r) & (np.abs(_lookup(depth, in_uv) - zp_in) < _CUT_IN * r)
    return cut


def _normals(tangents: np.ndarray) -> np.ndarray:
    """Return image normals (rotated +90 degrees) of (N, 2) unit tangents."""
    return np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)


def _far_end(curve: "_ImageCurve", path: SkeletonPath) -> np.ndarray:
    """Return (2,) px: the silhouette's farthest reach along the tip direction, near the curve's tip end.

    The cap model's projection is compared with this (locate_tip): an end face seen obliquely reaches
    farthest at a rim corner, off the centre line along which the curve's end t1 was marched.
    """
    reach_px = int(np.ceil(max(curve.eb, 0.0) + 3.0 * curve.hw + 2.0))          # a window around the tip end
    c0, r0 = (np.floor(curve.pb).astype(int) - reach_px) - (path.offset[1], path.offset[0])
    c0, r0 = max(c0, 0), max(r0, 0)
    window = path.component[r0:r0 + 2 * reach_px + 1, c0:c0 + 2 * reach_px + 1]
    rows, cols = np.nonzero(window)
    uv = np.stack([cols + c0 + path.offset[1], rows + r0 + path.offset[0]], axis=1).astype(float) - curve.pb
    along = uv @ curve.db
    lateral = np.abs(uv @ np.array([-curve.db[1], curve.db[0]]))
    near = (along > -2.0 * curve.hw) & (lateral <= 1.25 * curve.hw + 1.0)
    reach = max(float(along[near].max()) + _EDGE_PX, curve.eb) if near.any() else curve.eb
    return curve.pb + reach * curve.db


def _onto_end_face(Pq, tq, path: SkeletonPath, depth, K, r: float):
    """Return (Pq, tq, face, tip, seen): the dense curve cut where it enters the flat end face's projected ellipse,
    the fitted EndFace, the tip centre (3,) in C and whether its depth is measured; or the inputs, None, None,
    False when no face outline fits.

    The face centre's depth: where the rod points towards the camera the face itself is seen, a plane through
    the centre, and its median depth near the centre is the centre's. Pointing away, the face's far rim is the
    outline but the tube hides the centre (its surface there lies r / sin(phi) before the axis, too sensitive to
    phi near head-on to use), and so does a face seen edge-on: there the curve's depth where it passes the centre,
    an extrapolation, taken as measured only within _FACE_GAP radii of the curve's cut.
    """
    uv = project(Pq, K)
    f = float(np.sqrt(K[0, 0] * K[1, 1]))
    a = r * f / Pq[-1, 2]
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Pq, axis=0), axis=1))])
    back = int(np.searchsorted(cum, cum[-1] - 2.0 * r))            # two radii of rod behind the tip
    direction = uv[-1] - uv[min(back, len(uv) - 2)]
    if np.linalg.norm(direction) < 1e-9:
        return Pq, tq, None, None, False
    face = fit_end_face(_edge_points(path, uv[-1], 2.0 * a), uv[-1], direction / np.linalg.norm(direction), a)
    if face is None or face.cos_view < FACE_MIN_COS or np.linalg.norm(face.centre - uv[-1]) > a:
        return Pq, tq, None, None, False
    inside = face.inside(uv)
    cut = int(np.argmax(inside)) if inside.any() else len(Pq)
    if cut < 2 or cum[cut - 1] < 0.5 * cum[-1]:
        return Pq, tq, None, None, False
    ray = pixel_rays(face.centre, K)[0]
    z = np.nan
    if (Pq[-1] - Pq[min(back, len(Pq) - 2)]) @ Pq[-1] < 0.0:         # the rod ends towards the camera
        z = _face_depth(face, depth, path)
    seen = bool(np.isfinite(z))
    if not seen:
        z = float(Pq[int(np.argmin(np.linalg.norm(uv - face.centre, axis=1))), 2])
    tip = z * ray
    seen = seen or bool(np.linalg.norm(tip - Pq[cut - 1]) <= _FACE_GAP * r)
    return Pq[:cut], tq[:cut], face, tip, seen


def _edge_points(path: SkeletonPath, centre, radius: float) -> np.ndarray:
    """Return (M, 2) px points on the kept component's edge (midway between 4-neighbour inside and outside pixel
    centres) within radius px of centre (2,)."""
    comp = path.component
    r0, c0 = path.offset
    cu, cv = float(centre[0]) - c0, float(centre[1]) - r0
    rows = slice(max(int(cv - radius) - 1, 0), max(int(cv + radius) + 2, 0))
    cols = slice(max(int(cu - radius) - 1, 0), max(int(cu + radius) + 2, 0))
    win = np.pad(comp, 1)[rows.start:rows.stop + 2, cols.start:cols.stop + 2]     # outside beyond the crop
    rr, cc = np.nonzero(win[:, 1:] != win[:, :-1])
    horiz = np.stack([cc - 0.5, rr - 1.0], axis=1)
    rr, cc = np.nonzero(win[1:, :] != win[:-1, :])
    vert = np.stack([cc - 1.0, rr - 0.5], axis=1)
    P = np.concatenate([horiz, vert]).astype(float) + (cols.start + c0, rows.start + r0)
    return P[np.hypot(P[:, 0] - centre[0], P[:, 1] - centre[1]) <= radius]


def _face_depth(face: EndFace, depth: np.ndarray, path: SkeletonPath) -> float:
    """Return the median depth (m) of the rod's pixels at least _FACE_MARGIN px inside the face ellipse and within
    0.3 semi-major of its minor axis (NaN when fewer than 5: a face seen nearly edge-on has no pixels of its own)."""
    R = face.major
    H, W = depth.shape
    u0, u1 = max(int(face.centre[0] - R), 0), min(int(face.centre[0] + R) + 2, W)
    v0, v1 = max(int(face.centre[1] - R), 0), min(int(face.centre[1] + R) + 2, H)
    if u1 <= u0 or v1 <= v0:
        return float("nan")
    vv, uu = np.mgrid[v0:v1, u0:u1]
    grid = np.stack([uu, vv], axis=-1).astype(float)
    lateral = np.abs((grid - face.centre) @ np.array([-face.axis[1], face.axis[0]]))
    sel = (face.inside(grid, _FACE_MARGIN) & (lateral <= 0.3 * face.major)
           & path.inside(grid.reshape(-1, 2)).reshape(grid.shape[:2]))
    vals = depth[v0:v1, u0:u1][sel]
    vals = vals[np.isfinite(vals) & (vals > 0)]
    return float(np.median(vals)) if len(vals) >= 5 else float("nan")


def _march_to_edge(path: SkeletonPath, start, direction, max_len: float) -> float:
    """Return the distance (px) from `start` along `direction` to the edge of the kept component."""
    steps = np.arange(0.0, max_len, 0.5)
    inside = path.inside(start[None, :] + steps[:, None] * direction[None, :])
    out = np.flatnonzero(~inside)
    if out.size == 0:
        return float(max_len)
    return float(max(steps[out[0]] - 0.25, 0.0))


def _check_depth_on_rod(depth: np.ndarray, path: SkeletonPath, K=None, r: float = 0.0) -> None:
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
    z = float(np.median(vals[ok]))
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


def _sample_depth(curve: _ImageCurve, depth: np.ndarray, f: float):
    """Return station parameters ts (M,), band depths z (M, B) (m, NaN off the rod) and lateral offsets x (M, B) (m)."""
    ts = np.arange(curve.t0 + 1.0, curve.t1 - 1.0 + 1e-9, max(1.0, curve.hw / 8.0))
    p = curve(ts)
    nrm = _normals(curve.tangent(ts))
    k = _BAND * curve.hw
    Q = p[:, None, :] + k[None, :, None] * nrm[:, None, :]
    z = _lookup(depth, Q.reshape(-1, 2)).reshape(Q.shape[:-1])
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


def curve_inside(curve: _ImageCurve, Q: np.ndarray) -> np.ndarray:
    """Return whether each sample position of Q (..., 2) lies in the kept silhouette component."""
    return curve._path_inside(Q.reshape(-1, 2)).reshape(Q.shape[:-1])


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


def _as_plane(plane) -> tuple[np.ndarray, np.ndarray]:
    """Return (point, unit normal) of a plane given as a (point, normal) pair or a dict with those keys."""
    if isinstance(plane, dict):
        plane = (plane.get("point"), plane.get("normal"))
    try:
        p, nrm = plane
        p, nrm = as_vector("plane point", p, 3), as_vector("plane normal", nrm, 3)
    except (TypeError, ValueError) as e:
        raise ValueError(f"plane must be (point_C, normal_C) with 3 finite numbers each: {e}") from None
    if np.linalg.norm(nrm) == 0:
        raise ValueError("plane normal must be non-zero")
    return p, nrm / np.linalg.norm(nrm)


def _onto_plane(P: np.ndarray, t: np.ndarray, plane, r: float):
    """Return the curve (P, t) cut where it crosses the plane, or extended along its end tangent onto it
    (at most 2 r); unchanged if it leaves the plane behind."""
    p0, nrm = plane
    h = (P - p0) @ nrm
    below = np.flatnonzero(h <= 0.0)
    if below.size and below[0] > 0:
        k = below[0]
        w = h[k - 1] / (h[k - 1] - h[k])
        return (np.vstack([P[:k], P[k - 1] + w * (P[k] - P[k - 1])]),
                np.append(t[:k], t[k - 1] + w * (t[k] - t[k - 1])))
    if len(P) < 3:
        return P, t
    tan = P[-1] - P[-3]
    tan /= max(np.linalg.norm(tan), 1e-300)
    approach = -(tan @ nrm)
    if approach < 0.2:
        return P, t
    lam = min(h[-1] / approach, 2.0 * r)
    n_add = 5
    ext = P[-1] + (lam * np.arange(1, n_add + 1) / n_add)[:, None] * tan
    return np.vstack([P, ext]), np.append(t, t[-1] + 1e-6 * np.arange(1, n_add + 1))


def _sin_angle(rays: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Return sin of the angle between viewing rays and curve tangents, clipped below at _MIN_SIN."""
    a = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    b = tangents / np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-300)
    return np.clip(np.linalg.norm(np.cross(a, b), axis=1), _MIN_SIN, 1.0)


def _supported(t_out: np.ndarray, t_valid: np.ndarray, reach: float) -> np.ndarray:
    """Return whether each parameter in t_out lies within `reach` of a valid depth station."""
    idx = np.clip(np.searchsorted(t_valid, t_out), 1, len(t_valid) - 1)
    gap = np.minimum(np.abs(t_out - t_valid[idx - 1]), np.abs(t_out - t_valid[idx]))
    return gap <= reach


def _end_occlusion(curve: _ImageCurve, path: SkeletonPath, occluder) -> tuple[bool, bool]:
    """Return (base_occluded, tip_occluded): an end pixel touches the image border or a given occluder."""
    H, W = path.image_shape
    ends = curve(np.array([curve.t0, curve.t1]))
    flags = [bool(u < 1.5 or v < 1.5 or u > W - 2.5 or v > H - 2.5) for u, v in ends]
    if occluder is not None:
        occ = occluder
        for i, (u, v) in enumerate(ends):
            r0, r1 = int(max(v - 3, 0)), int(min(v + 4, H))
            c0, c1 = int(max(u - 3, 0)), int(min(u + 4, W))
            flags[i] = flags[i] or bool(occ[r0:r1, c0:c1].any())
    return flags[0], flags[1]
