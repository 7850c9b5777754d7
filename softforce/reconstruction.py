"""One camera frame -> the centreline points the estimators take: segmentation, depth alignment, reconstruction.

A frame's depth is either metric z-depth (m) or relative inverse depth (larger = nearer, an unknown
monotone map per frame, e.g. a monocular depth network's output); relative depth is aligned to metres on
the rig's known geometry (plate, base, rod radius) by ``shape.align_relative_depth``. Without a mask the rod
is segmented by ``shape.segment_classical`` (colour threshold + morphology).
"""
from __future__ import annotations

import numpy as np

import shape

from .rig import Rig

N_POINTS = 30                     # reconstructed centreline points handed to the inverse
DEPTH_KINDS = ("metric", "relative_inverse")


class FrameError(ValueError):
    """A frame mapping that lacks a key or holds arrays of the wrong shape (bad input, not a failed frame)."""


def alignment_anchors(meta: dict) -> dict:
    """Keyword arguments of shape.align_relative_depth from a dataset's calibration (K, plate, base pose, radius);
    compare.run's depth views use the same (``softforce.views``)."""
    cam = meta["camera"]
    K, R, t = (np.asarray(cam[k], float) for k in ("K", "R_CB", "t_CB"))
    plane = meta.get("plane")
    plane_C = None
    if plane and "point" in plane and "normal" in plane:
        plane_C = shape.plane_to_camera(plane["point"], plane["normal"], R, t)
    return {"K": K, "plane": plane_C, "R_CB": R, "t_CB": t.reshape(3), "rod_radius": float(meta["robot"]["radius"])}


def reconstruct_points(mask, depth, rig: Rig, n_points: int = N_POINTS):
    """One frame's mask (H,W) bool and z-depth (H,W) m -> (points (M,3) m in B base→tip, tip_observed, Reconstruction).

    Uses the rig's rod length, tip cap and plate; keeps the points that depth supports. ``tip_observed`` is
    True when the last point is the visible tip centre (not cut by the image border, an occluder or the
    plate). Raises ValueError when the rod cannot be reconstructed.
    """
    rec = shape.reconstruct(np.asarray(mask, bool), np.asarray(depth, float), rig.K, rig.base_uv,
                            rod_radius=rig.robot.radius, n_points=n_points, rod_length=rig.robot.length,
                            tip_cap=rig.tip_cap, plane=rig.plane_C)
    pts = rec.to_base(rig.R_CB, rig.t_CB)
    if rec.valid.sum() >= max(4, n_points // 3):
        pts = pts[rec.valid]
    gap = float(np.linalg.norm(pts[0]))
    if gap > 0.2 * rig.robot.length:
        raise ValueError(f"the reconstructed rod starts {gap * 1e3:.1f} mm from the calibrated base (a failed "
                         "segmentation or depth alignment)")
    tip_observed = not (rec.tip_occluded or rec.tip_on_plane) and bool(rec.valid[-1])
    return pts, tip_observed, rec


def check_frame(frame, depth_kind: str) -> None:
    """Raise FrameError when a frame mapping lacks what a reconstruction needs ("depth", and "mask" or "rgb") or
    ``depth_kind`` is not one of DEPTH_KINDS."""
    if depth_kind not in DEPTH_KINDS:
        raise FrameError(f"depth_kind must be one of {DEPTH_KINDS}, got {depth_kind!r}")
    if "depth" not in frame:
        raise FrameError("frame needs 'depth' ((H,W) metric z-depth in m, or the relative depth the rig records)")
    if frame.get("mask") is None and "rgb" not in frame:
        raise FrameError("frame needs 'mask' ((H,W) bool) or 'rgb' ((H,W,3) uint8) to segment the rod in")


def frame_mask_depth(frame, depth_kind: str, anchors: dict, seed: int = 0):
    """A frame mapping ("rgb", optional "mask", "depth") -> (mask (H,W) bool, metric depth (H,W) m).

    ``depth_kind`` "relative_inverse": frame["depth"] is aligned to metres (``anchors`` from
    :func:`alignment_anchors`, RANSAC seeded by ``seed``); "metric": used as is. FrameError names a missing key
    or a wrong shape; ValueError says why a valid frame could not be aligned.
    """
    check_frame(frame, depth_kind)
    if frame.get("mask") is not None:
        mask = np.asarray(frame["mask"], bool)
    else:
        mask = shape.segment_classical(np.asarray(frame["rgb"]))
    depth = np.asarray(frame["depth"], float)
    if depth.shape != mask.shape:
        raise FrameError(f"frame['depth'] has shape {depth.shape}, the mask {mask.shape}: they must match")
    if depth_kind == "relative_inverse":
        depth = shape.align_relative_depth(depth, mask, seed=seed, **anchors)
    return mask, np.asarray(depth, np.float32)     # as compare.run's views hold them
