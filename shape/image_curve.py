"""The rod's silhouette as a smooth image-plane curve: skeleton fit, sub-pixel edge refinement, cut edges and
end occlusion (pixels; the first stage of shape.centreline.reconstruct)."""

from __future__ import annotations

import numpy as np

from . import spline
from ._stats import median
from .camera import rays_of
from .skeleton import SkeletonPath

__all__ = ["ImageCurve", "lookup", "normals", "curve_inside", "end_occlusion"]

_CUT_IN = 0.5     # a cut edge's inside pixel lies within this many radii of the plane
_CUT_COUNT = 2    # cut stations near the tip needed to call the tip touching the plane
# stations this many half-widths before the silhouette's tip end are not used: their normals may meet the end
# face's rim, whose chords lie off the axis when the face is seen obliquely under perspective. A round cap's
# outline is a circle about the tip centre (symmetric chords): no guard. docs/shape.md has the measurements.
_TIP_GUARD = {"flat": 1.0, "round": 0.0, "open": 0.0}


class ImageCurve:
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
    def from_path(cls, path: SkeletonPath) -> "ImageCurve":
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
                plane=None, occluder=None, tip_cap: str = "flat") -> "ImageCurve":
        """Return the curve refit through sub-pixel silhouette centres.

        At each station the two silhouette edges are found along the normal. An edge that is not a
        contour (the rod dips into the contact plane, which hides the rest of it, or meets the occluder
        mask) is not used: there the centre is put one projected radius in from the other edge. Two-sided stations narrower than 3/4 of the
        median (ends cut by the clamp or the cap) are left out, and so are the stations within
        ``_TIP_GUARD[tip_cap]`` half-widths of the tip end (an occluded tip: "open", none).
        """
        ts = np.arange(self.t0, self.t1 + 1e-9, max(1.0, self.hw / 8.0))
        p = self(ts)
        nrm = normals(self.tangent(ts))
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
            med = median(width[two])
            two &= (width >= 0.75 * med) & (width <= 1.25 * med)   # ends cut or normals tilted by spurs
        # near the base, normals may meet the end cut (the clamp edge) instead of a side
        two &= ts >= self.t0 + 1.2 * self.hw
        near_tip = ts > self.t1 - _TIP_GUARD[tip_cap] * self.hw
        centre = p + (0.5 * (e_pos - e_neg))[:, None] * nrm
        hw = median(0.5 * width[two]) if two.sum() >= 4 else self.hw
        if r > 0:
            z_axis = lookup(depth, p) + r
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
        out = ImageCurve(ts[two], centre[two], hw, path)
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


def lookup(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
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
        cut |= lookup(occluder.astype(float), out_uv) > 0.5
    if plane is not None:
        in_uv = edge_uv - delta * outward
        rays_out, rays_in = rays_of(out_uv, K), rays_of(in_uv, K)
        with np.errstate(divide="ignore", invalid="ignore"):
            zp_out = (plane[0] @ plane[1]) / (rays_out @ plane[1])
            zp_in = (plane[0] @ plane[1]) / (rays_in @ plane[1])
        cut |= (np.abs(lookup(depth, out_uv) - zp_out) < 0.25 * r) & (np.abs(lookup(depth, in_uv) - zp_in) < _CUT_IN * r)
    return cut


def normals(tangents: np.ndarray) -> np.ndarray:
    """Return image normals (rotated +90 degrees) of (N, 2) unit tangents."""
    return np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)


def _march_to_edge(path: SkeletonPath, start, direction, max_len: float) -> float:
    """Return the distance (px) from `start` along `direction` to the edge of the kept component."""
    steps = np.arange(0.0, max_len, 0.5)
    inside = path.inside(start[None, :] + steps[:, None] * direction[None, :])
    out = np.flatnonzero(~inside)
    if out.size == 0:
        return float(max_len)
    return float(max(steps[out[0]] - 0.25, 0.0))


def curve_inside(curve: ImageCurve, Q: np.ndarray) -> np.ndarray:
    """Return whether each sample position of Q (..., 2) lies in the kept silhouette component."""
    return curve._path_inside(Q.reshape(-1, 2)).reshape(Q.shape[:-1])


def end_occlusion(curve: ImageCurve, path: SkeletonPath, occluder) -> tuple[bool, bool]:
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
