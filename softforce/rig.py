"""The rig as a dataset describes it: the declared robot (datasheet), camera, contact plate and tip geometry.

Nothing here assumes a particular rig: every value comes from the dataset's meta (docs/conventions.md: ``robot``,
``camera``, ``plane``, ``tip_cap``). What the datasheet gets wrong is measured by :mod:`softforce.calibration`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import cosserat
import shape
from rigdata.geometry import DEFAULT_TIP_CAP, as_tip_cap

PLATE_POSITION_STD = 5e-4         # m: the calibrated plate's position uncertainty (the rig's calibration)
RESOLUTION_PX = 0.1               # the floor of the measured point noise, in pixels at the rod (resolution)
#: the keys of a dataset's meta that describe the rig (what a saved sensor keeps of it)
RIG_KEYS = ("robot", "camera", "plane", "tip_cap", "pwm_max", "pwm_hold", "actuation", "depth_kind", "format")


@dataclass(frozen=True)
class Rig:
    """The rig as a dataset declares it: robot (datasheet), camera, plate and tip geometry (SI, frames of B/C)."""

    robot: cosserat.TendonRobot
    K: np.ndarray
    R_CB: np.ndarray
    t_CB: np.ndarray
    base_uv: np.ndarray
    camera_B: np.ndarray
    plate: cosserat.Plate | None
    plane_C: tuple | None
    tip_cap: str

    @classmethod
    def from_meta(cls, meta: dict) -> "Rig":
        """The Rig of a dataset's meta (robot, camera, optional plane, tip_cap); ValueError names what is missing."""
        if "robot" not in meta:
            raise ValueError("meta must hold 'robot' (TendonRobot keyword arguments)")
        robot = cosserat.TendonRobot.from_dict(dict(meta["robot"]))
        cam = meta.get("camera")
        if not cam or any(k not in cam for k in ("K", "R_CB", "t_CB")):
            raise ValueError("meta must hold 'camera' with K, R_CB and t_CB")
        K, R, t = (np.asarray(cam[k], dtype=float) for k in ("K", "R_CB", "t_CB"))
        t = t.reshape(3)
        tip_cap = as_tip_cap(meta.get("tip_cap", DEFAULT_TIP_CAP), "meta['tip_cap']")
        plate = cosserat.Plate.from_meta(meta.get("plane"), PLATE_POSITION_STD)
        plane_C = None if plate is None else shape.plane_to_camera(plate.point, plate.normal, R, t)
        return cls(robot, K, R, t, shape.base_pixel(K, R, t), -R.T @ t, plate, plane_C, tip_cap)


def robot_from_meta(meta: dict) -> cosserat.TendonRobot:
    """The declared TendonRobot of meta["robot"] (keyword arguments, SI)."""
    return Rig.from_meta(meta).robot


def rig_meta(meta: dict) -> dict:
    """The part of a dataset's meta that describes the rig (RIG_KEYS present in it), as plain JSON values."""
    def plain(v):
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple, np.ndarray)):
            return [plain(x) for x in np.asarray(v, dtype=object).tolist()] if np.ndim(v) else plain(np.asarray(v).item())
        if isinstance(v, (np.floating, np.integer, np.bool_)):
            return v.item()
        return v
    return {k: plain(meta[k]) for k in RIG_KEYS if k in meta}


def resolution(rig: Rig) -> float:
    """The reconstruction's resolution (m): RESOLUTION_PX pixels' footprint at the rod's mid-length.

    The floor of every measured noise std: a few training frames whose errors happen to be smooth must not
    yield a white noise of microns, under which any later frame's sub-pixel kink reads as a misfit of tens of σ.
    """
    mid = np.array([0.0, 0.0, 0.5 * rig.robot.length])
    f = float(np.sqrt(rig.K[0, 0] * rig.K[1, 1]))
    return RESOLUTION_PX * float(np.linalg.norm(np.asarray(rig.camera_B, float) - mid)) / f
