"""The splatting renderer's static scene and rod description: oriented rectangles, boxes and SplatScene.

Everything here is data (SI units, frame B) with its argument checks; ``testbed.splat.SplatRenderer`` casts
it. The rod's geometry (radius, tendon offset, tendon count) comes from the robot (``SplatScene.for_robot``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cosserat.robot import TendonRobot
from rigdata.geometry import TIP_CAPS, as_tip_cap

__all__ = ["Rect", "box_faces", "SplatScene", "TIP_CAPS"]


def _vec(name: str, v, n: int = 3) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {v!r}")
    return a


def _unit(name: str, v) -> np.ndarray:
    a = _vec(name, v)
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise ValueError(f"{name} must be a non-zero vector, got {v!r}")
    return a / n



# --- static geometry --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rect:
    """Oriented rectangle in B: centre (3,) m, in-plane unit axes u, v (3,), half sizes (2,) m; its
    outward normal is u x v. Material: albedo (linear RGB in [0, 1]), specular weight, shininess,
    texture "plain" or "brushed" (fine streaks along u).

    Example
    -------
    >>> r = Rect((0, 0, 0.1), (1, 0, 0), (0, 1, 0), (0.05, 0.05), (0.5, 0.5, 0.5))
    >>> r.normal.tolist()
    [0.0, 0.0, 1.0]
    """

    centre: tuple
    u: tuple
    v: tuple
    half: tuple
    albedo: tuple
    specular: float = 0.1
    shininess: float = 20.0
    texture: str = "plain"

    def __post_init__(self) -> None:
        c = _vec("Rect centre", self.centre)
        u = _unit("Rect u", self.u)
        v = _vec("Rect v", self.v)
        v = v - (v @ u) * u
        v = _unit("Rect v (orthogonal part)", v)
        h = _vec("Rect half", self.half, 2)
        if np.any(h <= 0):
            raise ValueError(f"Rect half sizes must be positive metres, got {self.half!r}")
        alb = _vec("Rect albedo", self.albedo)
        if np.any(alb < 0) or np.any(alb > 1):
            raise ValueError(f"Rect albedo must lie in [0, 1], got {self.albedo!r}")
        if self.texture not in ("plain", "brushed"):
            raise ValueError(f"Rect texture must be 'plain' or 'brushed', got {self.texture!r}")
        for k, val in (("centre", c), ("u", u), ("v", v), ("half", h), ("albedo", alb)):
            object.__setattr__(self, k, tuple(val.tolist()))

    @property
    def normal(self) -> np.ndarray:
        """Outward unit normal u x v, (3,)."""
        return np.cross(self.u, self.v)


def box_faces(centre, axes, half, albedo, specular: float = 0.1, shininess: float = 20.0,
              texture: str = "plain") -> tuple:
    """Six outward-facing Rects of a box: centre (3,) m, axes (3, 3) rows = unit box axes in B, half (3,) m.

    Example
    -------
    >>> faces = box_faces((0, 0, 0), np.eye(3), (0.01, 0.02, 0.03), (0.2, 0.2, 0.2))
    >>> len(faces), sorted(round(float(f.normal @ f.centre), 3) for f in faces)
    (6, [0.01, 0.01, 0.02, 0.02, 0.03, 0.03])
    """
    c = _vec("box centre", centre)
    A = np.asarray(axes, dtype=float)
    if A.shape != (3, 3) or not np.allclose(A @ A.T, np.eye(3), atol=1e-6):
        raise ValueError("box axes must be 3 orthonormal rows")
    h = _vec("box half", half)
    if np.any(h <= 0):
        raise ValueError(f"box half extents must be positive metres, got {half!r}")
    faces = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        for sgn in (1.0, -1.0):
            # u x v must equal sgn * A[k]: A[i] x A[j] = +/- A[k] depending on handedness
            u, v = A[i], A[j] * sgn * np.sign(np.cross(A[i], A[j]) @ A[k])
            faces.append(Rect(tuple(c + sgn * h[k] * A[k]), tuple(u), tuple(v), (h[i], h[j]), albedo,
                              specular, shininess, texture))
    return tuple(faces)


@dataclass(frozen=True)
class SplatScene:
    """Everything the splatting renderer draws besides the rod's centreline (SI units, frame B).

    rod_radius (m), tip_cap "flat" | "round", rod albedo (linear RGB), tendon_offset (m) and n_tendons for
    the faint tendon channels seen through the silicone (and the tendon holes on a flat end face), rects:
    static Rects (plate, sensor, clamp ...), wall: a plane (point, normal facing the camera, up axis) that
    every pixel ray must hit, textured with a checker of ``wall_checker`` m, light: point light position (m)
    and RGB power, ambient level, rod specular weight / shininess, sensor: blur_sigma (output pixels),
    read_noise (8-bit levels), shot_noise (levels^2 per level), vignetting (relative fall-off at the
    corners), supersample (odd integer >= 1, subpixels per pixel side).

    Example
    -------
    >>> SplatScene(rod_radius=0.01).tip_cap
    'flat'
    >>> SplatScene.for_robot(TendonRobot(radius=0.008, tendon_offset=0.005)).rod_radius
    0.008
    """

    # the rod: geometry (from the robot, see for_robot) and surface
    rod_radius: float
    tip_cap: str = "flat"
    tendon_offset: float = 0.007
    n_tendons: int = 4
    rod_albedo: tuple = (0.50, 0.70, 0.84)
    rod_specular: float = 0.35
    rod_shininess: float = 40.0
    # the static scene and its texture
    rects: tuple = ()
    wall_point: tuple = (0.0, -0.25, 0.1)
    wall_normal: tuple = (0.0, 1.0, 0.0)
    wall_up: tuple = (0.0, 0.0, -1.0)
    wall_albedo: tuple = (0.62, 0.58, 0.50)
    wall_checker: float = 0.03
    texture_seed: int = 7
    # the light: ambient level, one point light
    ambient: float = 0.22
    light_B: tuple = (-0.15, 0.25, -0.10)
    light_rgb: tuple = (1.0, 0.97, 0.92)
    # the camera's sensor
    supersample: int = 3
    blur_sigma: float = 0.6
    read_noise: float = 1.8
    shot_noise: float = 0.05
    vignetting: float = 0.18

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass idiom
        r = float(self.rod_radius)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"rod_radius must be a positive number of metres, got {self.rod_radius!r}")
        set_("rod_radius", r)
        as_tip_cap(self.tip_cap)
        d = float(self.tendon_offset)
        if not (math.isfinite(d) and 0 <= d < r):
            raise ValueError(f"tendon_offset must lie in [0, rod_radius) m, got {self.tendon_offset!r}")
        set_("tendon_offset", d)
        if int(self.n_tendons) != self.n_tendons or self.n_tendons < 0:
            raise ValueError(f"n_tendons must be an integer >= 0, got {self.n_tendons!r}")
        if not all(isinstance(x, Rect) for x in self.rects):
            raise ValueError("rects must be a sequence of testbed.splat.Rect")
        set_("rects", tuple(self.rects))
        set_("wall_point", tuple(_vec("wall_point", self.wall_point).tolist()))
        set_("wall_normal", tuple(_unit("wall_normal", self.wall_normal).tolist()))
        up = _vec("wall_up", self.wall_up)
        n = np.asarray(self.wall_normal)
        up = up - (up @ n) * n
        set_("wall_up", tuple(_unit("wall_up (in-plane part)", up).tolist()))
        for k in ("rod_albedo", "wall_albedo", "light_rgb"):
            a = _vec(k, getattr(self, k))
            if np.any(a < 0) or (k != "light_rgb" and np.any(a > 1)):
                raise ValueError(f"{k} must be non-negative (albedo <= 1), got {getattr(self, k)!r}")
            set_(k, tuple(a.tolist()))
        set_("light_B", tuple(_vec("light_B", self.light_B).tolist()))
        for k in ("wall_checker",):
            v = float(getattr(self, k))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be a positive number of metres, got {v!r}")
            set_(k, v)
        for k in ("ambient", "rod_specular", "rod_shininess", "blur_sigma", "read_noise", "shot_noise",
                  "vignetting"):
            v = float(getattr(self, k))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a finite number >= 0, got {v!r}")
            set_(k, v)
        if self.vignetting >= 1:
            raise ValueError(f"vignetting must be < 1 (relative fall-off), got {self.vignetting!r}")
        ss = self.supersample
        if int(ss) != ss or ss < 1 or int(ss) % 2 == 0:
            raise ValueError(f"supersample must be an odd integer >= 1 (a subpixel at each pixel centre), got {ss!r}")
        set_("supersample", int(ss))

    @classmethod
    def for_robot(cls, robot: TendonRobot, **scene) -> SplatScene:
        """SplatScene drawing a cosserat.TendonRobot: its radius (m), tendon offset (m) and tendon count; scene:
        every other SplatScene field by keyword."""
        if not isinstance(robot, TendonRobot):
            raise ValueError(f"robot must be a cosserat.TendonRobot, got {type(robot).__name__}")
        return cls(rod_radius=robot.radius, tendon_offset=robot.tendon_offset, n_tendons=robot.n_tendons, **scene)
