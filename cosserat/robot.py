"""The immutable robot model: geometry, material and gravity of a tendon-driven rod.

Everything that changes from solve to solve (tensions, loads, measurements, warm starts) is passed to
the algorithms separately; a :class:`TendonRobot` never changes after construction, so it can key the
caches of compiled CasADi functions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .validation import as_number, as_vector

__all__ = ["TendonRobot"]

#: the fields a robot description must give (the others have defaults: see TendonRobot)
REQUIRED_FIELDS = ("length", "radius", "youngs_modulus")


def _positive(name: str, value) -> float:
    v = as_number(name, value, unit="SI")
    if v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class TendonRobot:
    """A straight-routed tendon-driven Cosserat rod with a solid circular section (SI units).

    Tendon ``i`` runs at the body-frame offset ``d (cos 2πi/n, sin 2πi/n, 0)`` from the centreline and is
    anchored at the tip. The tendons run inside the rod: 0 < ``tendon_offset`` < ``radius``.

    Example
    -------
    >>> robot = TendonRobot(length=0.15, radius=0.01, youngs_modulus=1.0e6)
    >>> round(robot.EI, 6)
    0.007854
    """

    length: float = 0.15
    radius: float = 0.01
    youngs_modulus: float = 1.0e6
    poisson_ratio: float = 0.49
    density: float = 1100.0
    tendon_offset: float = 0.007
    n_tendons: int = 4
    gravity: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass idiom
        set_("length", _positive("length", self.length))
        set_("radius", _positive("radius", self.radius))
        set_("youngs_modulus", _positive("youngs_modulus", self.youngs_modulus))
        set_("tendon_offset", _positive("tendon_offset", self.tendon_offset))
        if self.tendon_offset >= self.radius:
            raise ValueError(f"tendon_offset ({self.tendon_offset} m) must be smaller than radius ({self.radius} m): "
                             f"the tendons run inside the rod")
        nu = as_number("poisson_ratio", self.poisson_ratio)
        if not 0.0 <= nu < 0.5:
            raise ValueError(f"poisson_ratio must satisfy 0 <= nu < 0.5, got {self.poisson_ratio!r}")
        set_("poisson_ratio", nu)
        rho = as_number("density", self.density)
        if rho < 0.0:
            raise ValueError(f"density must be a finite number >= 0, got {self.density!r}")
        set_("density", rho)
        if isinstance(self.n_tendons, bool) or not isinstance(self.n_tendons, (int, float, np.integer, np.floating)) \
                or not math.isfinite(self.n_tendons) or int(self.n_tendons) != self.n_tendons or self.n_tendons < 1:
            raise ValueError(f"n_tendons must be a positive integer, got {self.n_tendons!r}")
        set_("n_tendons", int(self.n_tendons))
        try:
            g = as_vector("gravity", self.gravity, 3)
        except ValueError as exc:
            raise ValueError(f"gravity must be 3 finite numbers (m/s^2, base frame), got {self.gravity!r}") from exc
        set_("gravity", tuple(float(c) for c in g))

    @classmethod
    def from_dict(cls, robot) -> "TendonRobot":
        """The TendonRobot of a description {field: value} (what datasets store as meta["robot"], the inverse
        of :meth:`kwargs`): ``length``, ``radius`` and ``youngs_modulus`` are required, the other fields
        default; ValueError names missing or unknown keys and bad values.

        >>> TendonRobot.from_dict({"length": 0.2, "radius": 0.01, "youngs_modulus": 2e6}).length
        0.2
        """
        if not isinstance(robot, dict):
            raise ValueError(f"robot must be a dict of TendonRobot fields, got {type(robot).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(str(k) for k in robot if k not in known)
        missing = [k for k in REQUIRED_FIELDS if k not in robot]
        if unknown or missing:
            what = "; ".join(([f"unknown key(s) {', '.join(unknown)}"] if unknown else [])
                             + ([f"missing key(s) {', '.join(missing)}"] if missing else []))
            raise ValueError(f"{what} (TendonRobot fields: {', '.join(known)}; required: {', '.join(REQUIRED_FIELDS)})")
        return cls(**robot)

    # --- derived section properties (SI) -------------------------------------------------------------
    @property
    def area(self) -> float:
        """Cross-section area A = π r² (m²)."""
        return math.pi * self.radius**2

    @property
    def second_moment(self) -> float:
        """Second moment of area I = π r⁴ / 4 (m⁴)."""
        return math.pi * self.radius**4 / 4.0

    @property
    def shear_modulus(self) -> float:
        """Shear modulus G = E / (2 (1 + ν)) (Pa)."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def EI(self) -> float:
        """Bending stiffness E I (N m²)."""
        return self.youngs_modulus * self.second_moment

    @property
    def GJ(self) -> float:
        """Torsional stiffness G J with J = 2 I (N m²)."""
        return self.shear_modulus * 2.0 * self.second_moment

    @property
    def EA(self) -> float:
        """Axial stiffness E A (N)."""
        return self.youngs_modulus * self.area

    @property
    def GA(self) -> float:
        """Shear stiffness G A (N)."""
        return self.shear_modulus * self.area

    @property
    def Kbt(self) -> np.ndarray:
        """Bending-torsion stiffness diag(EI, EI, GJ) (N m²), (3, 3)."""
        return np.diag([self.EI, self.EI, self.GJ])

    @property
    def Kse(self) -> np.ndarray:
        """Shear-extension stiffness diag(GA, GA, EA) (N), (3, 3)."""
        return np.diag([self.GA, self.GA, self.EA])

    @property
    def weight_per_length(self) -> np.ndarray:
        """Distributed weight ρ A g (N/m) in the base frame, (3,)."""
        return self.density * self.area * np.asarray(self.gravity)

    @property
    def tendon_offsets(self) -> np.ndarray:
        """Body-frame tendon routing offsets r_i = d (cos θ_i, sin θ_i, 0) (m), (n_tendons, 3)."""
        theta = 2.0 * np.pi * np.arange(self.n_tendons) / self.n_tendons
        return self.tendon_offset * np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)

    def kwargs(self) -> dict:
        """The constructor keyword arguments, JSON-friendly (what datasets store as meta["robot"])."""
        return {
            "length": self.length, "radius": self.radius, "youngs_modulus": self.youngs_modulus,
            "poisson_ratio": self.poisson_ratio, "density": self.density,
            "tendon_offset": self.tendon_offset, "n_tendons": self.n_tendons,
            "gravity": list(self.gravity),
        }
