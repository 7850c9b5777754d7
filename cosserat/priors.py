"""The estimator's statistical model: the priors (a Gaussian prior on the tip force, the error scale of the
tensions handed to it) and :class:`StatisticalModel`, everything beside the data that one estimate assumes."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contact import Plate
from .noise import PointNoise

__all__ = ["ForcePrior", "TensionPrior", "StatisticalModel"]


@dataclass(frozen=True)
class ForcePrior:
    """Gaussian prior on the tip force: mean (3,) N and covariance (3, 3) N² in B.

    :meth:`for_robot` is the documented default: isotropic with std 3 EI / L², the lateral tip force that
    would deflect the straight rod by its own length in linear theory (about 1 N for the default robot).

    Example
    -------
    >>> from cosserat import TendonRobot
    >>> round(float(ForcePrior.for_robot(TendonRobot()).std[0]), 3)
    1.047
    """

    mean: tuple = (0.0, 0.0, 0.0)
    covariance: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    def __post_init__(self):
        m = np.asarray(self.mean, float)
        C = np.asarray(self.covariance, float)
        if m.shape != (3,) or not np.all(np.isfinite(m)):
            raise ValueError(f"prior mean must be 3 finite numbers (N), got {self.mean!r}")
        if C.shape != (3, 3) or not np.all(np.isfinite(C)) or not np.allclose(C, C.T, atol=1e-12 * np.abs(C).max()):
            raise ValueError("prior covariance must be a finite symmetric (3, 3) matrix (N²)")
        if np.min(np.linalg.eigvalsh(C)) <= 0:
            raise ValueError("prior covariance must be positive definite")
        object.__setattr__(self, "mean", tuple(m.tolist()))
        object.__setattr__(self, "covariance", tuple(map(tuple, C.tolist())))

    @classmethod
    def isotropic(cls, std: float, mean=(0.0, 0.0, 0.0)) -> "ForcePrior":
        """Independent components of standard deviation ``std`` (N) around ``mean`` (3,) N."""
        std = float(std)
        if not (np.isfinite(std) and std > 0):
            raise ValueError(f"prior std must be a positive number of newtons, got {std!r}")
        return cls(tuple(mean), tuple(map(tuple, (std**2 * np.eye(3)).tolist())))

    @classmethod
    def for_robot(cls, robot) -> "ForcePrior":
        """The default prior of a TendonRobot: isotropic, std 3 EI / L² (N)."""
        return cls.isotropic(3.0 * robot.EI / robot.length**2)

    @property
    def std(self) -> np.ndarray:
        """Per-axis standard deviation (3,) N."""
        return np.sqrt(np.diag(np.asarray(self.covariance)))


@dataclass(frozen=True)
class TensionPrior:
    """Error of the tensions handed to the estimator: std_i = absolute + relative τ_i (N), independent per tendon.

    Example
    -------
    >>> TensionPrior(0.05, 0.1).std(np.array([0.0, 2.0])).round(3).tolist()
    [0.05, 0.25]
    """

    absolute: float = 0.05
    relative: float = 0.05

    def __post_init__(self):
        for name in ("absolute", "relative"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"tension prior {name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, v)
        if self.absolute <= 0 and self.relative <= 0:
            raise ValueError("tension prior needs absolute > 0 or relative > 0")

    def std(self, tensions: np.ndarray) -> np.ndarray:
        """Standard deviations (n,) N of tensions (n,) N (floored at 1e-6 N)."""
        return np.maximum(self.absolute + self.relative * np.abs(np.asarray(tensions, float)), 1e-6)



def as_decision_temperature(value) -> float:
    """A decision temperature (float, finite, ≥ 1) from ``value``; ValueError otherwise."""
    try:
        t = float(value)
    except (TypeError, ValueError):
        t = float("nan")
    if not (np.isfinite(t) and t >= 1.0):
        raise ValueError(f"decision_temperature must be a finite number >= 1, got {value!r}")
    return t


@dataclass(frozen=True)
class StatisticalModel:
    """What an estimate assumes beside its data: the point ``noise`` (a PointNoise; None: independent errors
    whose scale the fit estimates from its own residual), the force ``prior`` (a ForcePrior; None: the robot's
    default, :meth:`ForcePrior.for_robot`), the ``tension_prior`` (a TensionPrior; None: the tensions are
    exact), the ``plate`` (a cosserat.Plate: contact and free hypotheses; None: one unknown tip force), the
    prior probability of contact ``contact_probability`` (strictly between 0 and 1; used with a plate) and the
    ``decision_temperature`` T ≥ 1 that divides the posterior log-odds of contact (1: the evidence as it is; a
    calibration that finds the contact decisions overconfident on frames of known contact sets T > 1).

    Example
    -------
    >>> StatisticalModel(prior=ForcePrior.isotropic(0.5)).with_prior_for(None).prior.std.tolist()
    [0.5, 0.5, 0.5]
    """

    noise: PointNoise | None = None
    prior: ForcePrior | None = None
    tension_prior: TensionPrior | None = None
    plate: Plate | None = None
    contact_probability: float = 0.5
    decision_temperature: float = 1.0

    def __post_init__(self):
        for name, kind in (("noise", PointNoise), ("prior", ForcePrior), ("tension_prior", TensionPrior),
                           ("plate", Plate)):
            v = getattr(self, name)
            if v is not None and not isinstance(v, kind):
                raise ValueError(f"{name} must be a {kind.__name__} or None, got {type(v).__name__}")
        try:
            pc = float(self.contact_probability)
        except (TypeError, ValueError):
            pc = float("nan")
        if not (0.0 < pc < 1.0):
            raise ValueError(f"contact_probability must lie strictly between 0 and 1, got "
                             f"{self.contact_probability!r}")
        object.__setattr__(self, "contact_probability", pc)
        object.__setattr__(self, "decision_temperature", as_decision_temperature(self.decision_temperature))

    def with_prior_for(self, robot) -> "StatisticalModel":
        """This model with the force prior filled in: its own, else the default of ``robot`` (a TendonRobot)."""
        if self.prior is not None:
            return self
        return StatisticalModel(self.noise, ForcePrior.for_robot(robot), self.tension_prior, self.plate,
                                self.contact_probability, self.decision_temperature)
