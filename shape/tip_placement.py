"""Placing the rod's tip end in 3-D: onto the flat end face's fitted outline, or onto the contact plane the tip
is seen dipping into (camera frame C, metres; the last stage of shape.centreline.reconstruct)."""

from __future__ import annotations

import numpy as np

from cosserat.validation import as_vector
from .camera import pixel_rays, project
from .image_curve import ImageCurve
from .skeleton import SkeletonPath
from .tip import EndFace, fit_end_face

__all__ = ["far_end", "onto_end_face", "as_plane", "onto_plane", "FACE_MIN_COS"]

# an end face turned less than this |cos| towards the camera is thin (b < a / 2) and a rim rounded by a pixel or two
# (a real edge, lens blur, a splatting renderer) reads as a tilt: the cap model (locate_tip) places such tips
FACE_MIN_COS = 0.5
_FACE_MARGIN = 1.5  # px inside the end face's rim: pixels there see the face, not its edge or the tube
_FACE_GAP = 1.0     # radii: a face centre hidden by the tube is measured only this close to the curve's cut
_EDGE_PX = 0.25   # px from the farthest mask-pixel centre to the silhouette edge it stands for


def far_end(curve: "ImageCurve", path: SkeletonPath) -> np.ndarray:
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


def onto_end_face(Pq, tq, path: SkeletonPath, depth, K, r: float):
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


def as_plane(plane) -> tuple[np.ndarray, np.ndarray]:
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


def onto_plane(P: np.ndarray, t: np.ndarray, plane, r: float):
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
