"""The synthetic rig: robot, contact plate with force sensor, camera, actuation and PWM motion, validated.

Geometry (base frame B, docs/conventions.md): the robot hangs from a clamp at the origin, +z (= gravity) points
down along the undeformed rod. The plate is a tilted square on the +x/-y side below the tip; bending
towards it (tendon 0, +x) pushes the tip onto the plate, whose normal (pointing from the plate to the
robot) has components on all three axes so that the reaction force spans all three. The camera looks at
the rod from the +y side (image right ~ +x, image down ~ +z) with the plate in view and a textured wall
behind.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .camera import Camera, look_at
from .motors import ActuationModel
from .render import Box, Scene
from .trajectory import TrajectoryConfig

__all__ = ["Rig", "default_rig", "DEFAULT_ROBOT", "FULL_SIZE", "DEFAULT_SIZE"]

#: The default robot (docs/conventions.md), hanging: gravity along +z (down the undeformed rod).
DEFAULT_ROBOT = dict(length=0.15, radius=0.01, youngs_modulus=1.0e6, poisson_ratio=0.49, density=1100.0,
                     tendon_offset=0.007, n_tendons=4, gravity=[0.0, 0.0, 9.81])
DEFAULT_SIZE = (160, 120)
FULL_SIZE = (640, 480)


def _vec3(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return a


def _plate_axes(n: np.ndarray) -> np.ndarray:
    """Two unit in-plane axes (2, 3) of a plate with unit normal n, the first as close to +y as possible."""
    ref = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = ref - (ref @ n) * n
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1)])


@dataclass(frozen=True)
class Rig:
    """All parameters of the synthetic rig (SI units); validated on construction (ValueError if impossible)."""

    robot: dict = field(default_factory=lambda: dict(DEFAULT_ROBOT))
    plane_point: tuple = (0.024, -0.006, 0.129)
    plane_normal: tuple = (-0.60, 0.50, -0.62)     # normalised on construction; plate -> robot
    friction: float = 0.5
    plate_half: float = 0.05                       # m, half side of the square plate
    plate_thickness: float = 0.004                 # m
    camera: Camera = field(default_factory=lambda: _default_camera(*DEFAULT_SIZE))
    actuation: ActuationModel = field(default_factory=ActuationModel)
    trajectory: TrajectoryConfig = field(default_factory=lambda: TrajectoryConfig(
        low=(0.0, 0.0, 0.0, 0.0), high=(1.0, 0.8, 0.55, 0.8)))
    fps: float = 5.0
    substeps: int = 10                             # actuation sub-steps per frame
    wall_distance: float = 0.16                    # m behind the rod (towards -y)
    #: manufacturing tolerance of the robot: the true rod differs from ``robot`` (the datasheet) by up to
    #: this relative Young's modulus and this absolute tendon offset (m), drawn once per dataset (true_robot)
    tolerance: tuple = (("youngs_modulus", 0.10), ("tendon_offset", 0.5e-3))

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass idiom
        if not isinstance(self.robot, dict):
            raise ValueError(f"robot must be a dict of TendonRobot keyword arguments, got {type(self.robot)}")
        robot = dict(DEFAULT_ROBOT, **self.robot)
        robot["gravity"] = [float(g) for g in _vec3("robot gravity", robot["gravity"])]
        for k in ("length", "radius"):
            if not (isinstance(robot[k], (int, float)) and math.isfinite(robot[k]) and robot[k] > 0):
                raise ValueError(f"robot {k} must be a positive number of metres, got {robot[k]!r}")
        set_("robot", robot)
        p = _vec3("plane_point", self.plane_point)
        n = _vec3("plane_normal", self.plane_normal)
        if np.linalg.norm(n) < 1e-9:
            raise ValueError("plane_normal must be a non-zero vector")
        n = n / np.linalg.norm(n)
        set_("plane_point", tuple(p.tolist()))
        set_("plane_normal", tuple(n.tolist()))
        if p[2] <= 0.0:
            raise ValueError(f"plane_point must lie in front of the base (z > 0 along the rod), got z = {p[2]} m: "
                             "the plate is behind the base")
        if n @ (np.zeros(3) - p) <= robot["radius"]:
            raise ValueError("the robot's base lies behind (or within one radius of) the plate: the plate normal "
                             "must point from the plate towards the base")
        mu = float(self.friction)
        if not math.isfinite(mu) or mu < 0:
            raise ValueError(f"friction must be a finite Coulomb coefficient >= 0, got {self.friction!r}")
        set_("friction", mu)
        for k in ("plate_half", "plate_thickness", "wall_distance"):
            v = float(getattr(self, k))
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{k} must be a positive number of metres, got {v!r}")
            set_(k, v)
        if not isinstance(self.camera, Camera):
            raise ValueError("camera must be a testbed.camera.Camera")
        if not isinstance(self.actuation, ActuationModel):
            raise ValueError(f"actuation must be a testbed.motors.ActuationModel, got {type(self.actuation).__name__}")
        if not isinstance(self.trajectory, TrajectoryConfig):
            raise ValueError(f"trajectory must be a testbed.trajectory.TrajectoryConfig, got "
                             f"{type(self.trajectory).__name__}")
        if self.actuation.n_motors != robot["n_tendons"]:
            raise ValueError(f"actuation has {self.actuation.n_motors} motors but the robot has "
                             f"{robot['n_tendons']} tendons")
        if len(self.trajectory.low) not in (1, robot["n_tendons"]):
            raise ValueError("trajectory low/high need one entry per tendon")
        fps = float(self.fps)
        if not math.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps must be a positive frame rate (1/s), got {self.fps!r}")
        set_("fps", fps)
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, (int, float, np.integer)) \
                or not math.isfinite(self.substeps) or int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {self.substeps!r}")
        set_("substeps", int(self.substeps))
        tol = dict(self.tolerance)
        unknown = sorted(set(tol) - {"youngs_modulus", "tendon_offset"})
        if unknown:
            raise ValueError(f"tolerance names unknown robot parameters {unknown} (youngs_modulus, tendon_offset)")
        for k, v in tol.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"tolerance of {k} must be a finite number >= 0, got {v!r}")
        if tol.get("youngs_modulus", 0.0) >= 1.0:
            raise ValueError("the relative tolerance of youngs_modulus must be below 1")
        if tol.get("tendon_offset", 0.0) >= robot["tendon_offset"]:
            raise ValueError("the tendon_offset tolerance must be smaller than the tendon offset")
        set_("tolerance", tuple(sorted((k, float(v)) for k, v in tol.items())))

    # --- derived ----------------------------------------------------------------------------------------
    def with_size(self, width: int, height: int) -> "Rig":
        """The same rig rendered at width x height pixels (same field of view)."""
        return replace(self, camera=self.camera.scaled(width, height))

    def tendon_robot(self, robot: dict | None = None):
        """The cosserat.TendonRobot built from ``robot`` (default: the declared ``self.robot``)."""
        import cosserat
        robot = self.robot if robot is None else robot
        return cosserat.TendonRobot.from_dict(robot)

    def true_robot(self, rng: np.random.Generator) -> dict:
        """The robot as manufactured: ``robot`` with the toleranced parameters drawn uniformly within tolerance."""
        true = dict(self.robot)
        tol = dict(self.tolerance)
        if "youngs_modulus" in tol:
            true["youngs_modulus"] = float(true["youngs_modulus"] * (1.0 + rng.uniform(-1, 1) * tol["youngs_modulus"]))
        if "tendon_offset" in tol:
            true["tendon_offset"] = float(true["tendon_offset"] + rng.uniform(-1, 1) * tol["tendon_offset"])
        return true

    def plate_box(self) -> Box:
        """The plate as an oriented box whose front face is the contact plane."""
        n = np.asarray(self.plane_normal)
        axes = np.vstack([_plate_axes(n), n[None]])
        c = np.asarray(self.plane_point) - 0.5 * self.plate_thickness * n
        return Box(tuple(c), tuple(map(tuple, axes)), (self.plate_half, self.plate_half,
                   0.5 * self.plate_thickness), (0.72, 0.74, 0.78))

    def scene(self) -> Scene:
        """Static render scene: wall, plate, force sensor block behind it, base clamp and motor housing."""
        n = np.asarray(self.plane_normal)
        plate = self.plate_box()
        sensor_half = (0.022, 0.022, 0.014)
        sensor_c = np.asarray(self.plane_point) - (self.plate_thickness + sensor_half[2]) * n
        sensor = Box(tuple(sensor_c), plate.axes, sensor_half, (0.18, 0.18, 0.2))
        r = self.robot["radius"]
        clamp = Box((0.0, 0.0, -0.012), ((1, 0, 0), (0, 1, 0), (0, 0, 1)), (2.2 * r, 2.2 * r, 0.012),
                    (0.12, 0.12, 0.13))
        housing = Box((0.0, 0.0, -0.05), ((1, 0, 0), (0, 1, 0), (0, 0, 1)), (0.05, 0.05, 0.026),
                      (0.3, 0.32, 0.36))
        y_wall = -self.wall_distance
        return Scene(wall_point=(0.0, y_wall, 0.0), wall_normal=(0.0, 1.0, 0.0),
                     wall_axes=((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)), boxes=(plate, sensor, clamp, housing))

    def plane(self) -> dict:
        """meta["plane"]: {point (3,), normal (3,) plate -> robot, friction}."""
        return {"point": list(self.plane_point), "normal": list(self.plane_normal), "friction": self.friction}

    def as_dict(self) -> dict:
        """JSON-friendly description of every parameter (stored in meta["rig"], compared on resume)."""
        return {"robot": self.robot, "plane": self.plane(), "plate_half": self.plate_half,
                "plate_thickness": self.plate_thickness, "camera": self.camera.as_dict(),
                "actuation": self.actuation.as_dict(), "trajectory": self.trajectory.as_dict(),
                "fps": self.fps, "substeps": self.substeps, "wall_distance": self.wall_distance,
                "tolerance": dict(self.tolerance)}


def _default_camera(width: int, height: int) -> Camera:
    return look_at(eye_B=(0.03, 0.36, 0.01), target_B=(0.02, 0.0, 0.072), width=width, height=height,
                   hfov=0.7)


def default_rig(width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1], **overrides) -> Rig:
    """The default rig at width x height pixels; keyword overrides replace Rig fields.

    Example
    -------
    >>> rig = default_rig()
    >>> rig.camera.width, rig.friction
    (160, 0.5)
    """
    rig = Rig(**overrides)
    if (rig.camera.width, rig.camera.height) != (width, height):
        rig = rig.with_size(width, height)
    return rig
