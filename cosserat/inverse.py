"""Inverse statics of the Cosserat rod: the tip force that makes the rod match an observed centreline.

The rod supplies its model side (:class:`CosseratSide`: shooting residual, centreline and derivatives);
the statistical estimate itself — noise model, priors, plate contact, uncertainty — is the shared
estimator of :mod:`cosserat.estimation`, the same for PCC and PRB.
"""
from __future__ import annotations

import numpy as np

from .estimation import ForcePrior, StatisticalModel, TensionPrior, estimate
from .forward import FORWARD_TOL, shape_from_solution, straight_guess
from .newton import SolveReport, levenberg_marquardt
from .robot import TendonRobot
from .shooting import DEFAULT_STEPS, shooting_problem
from .solution import ForceEstimate, Shape
from .validation import as_points, as_tensions

BASE_TOLERANCE_FRACTION = 0.2  # the first point must lie within 0.2 L of the base
EQUILIBRIUM_ITERATIONS = 30


class CosseratSide:
    """The Cosserat shooting problem as an estimator model side: internal unknowns x = base loads (6,) N."""

    name = "cosserat"
    n_internal = 6

    def __init__(self, robot: TendonRobot, n_steps: int = DEFAULT_STEPS):
        self.robot = robot
        self.problem = shooting_problem(robot, int(n_steps))
        self.s_nodes = self.problem.s
        self._jac = self.problem.jacobian(("x", "force", "tensions"))
        self._zero = np.zeros(3)

    def rest(self, force, tensions) -> np.ndarray:
        """Base loads of the straight rod carrying the tip force and its weight (a start for Newton)."""
        return straight_guess(self.robot, np.asarray(force, float), self._zero)

    def evaluate(self, x, force, tensions):
        """(tip residual (6,) N, node positions (K, 3) m, node tangents (K, 3))."""
        r, _, P, T, _, _ = self.problem.evaluate(x, tensions, force, self._zero)
        return np.asarray(r).ravel(), np.asarray(P).T, np.asarray(T).T

    def linearise(self, x, force, tensions):
        """(c, dc, P, dP, T, dT) with derivative columns (x (6), F (3), τ (n))."""
        r, Jr, P, JP, T, JT = (np.asarray(a) for a in self._jac(x, tensions, force, self._zero))
        K, n = len(self.s_nodes), Jr.shape[1]
        return r.ravel(), Jr, P.reshape(K, 3), JP.reshape(K, 3, n), T.reshape(K, 3), JT.reshape(K, 3, n)

    def equilibrium(self, x0, force, tensions, jacobian=None):
        """(base loads x, converged) solving the shooting residual from x0 (damped Newton; chord steps first
        with ``jacobian`` (6, 6), dc/dx near x0, when given)."""
        rep = self._solve(x0, force, tensions, jacobian)
        return rep.x, rep.converged

    def _solve(self, x0, force, tensions, jacobian=None) -> SolveReport:
        jac, ev, zero = self.problem.residual_jacobian, self.problem.evaluate, self._zero
        return levenberg_marquardt(
            lambda x: np.asarray(ev(x, tensions, force, zero)[0]).ravel(),
            lambda x: tuple(np.asarray(a).ravel() if i == 0 else np.asarray(a)
                            for i, a in enumerate(jac(x, tensions, force, zero))),
            np.asarray(x0, float), tol=FORWARD_TOL, max_iterations=EQUILIBRIUM_ITERATIONS,
            chord_jacobian=jacobian)

    def shape(self, x, force, tensions, converged, message, iterations) -> Shape:
        """The Shape at base loads x, carrying the fit's report."""
        rep = SolveReport(np.asarray(x, float), bool(converged), message, int(iterations), 0.0)
        return shape_from_solution(self.problem, np.asarray(x, float), np.asarray(tensions, float),
                                   np.asarray(force, float), self._zero, rep)

    def internal_from_shape(self, shape: Shape):
        """Base loads of a previous Cosserat Shape of the same discretisation (else None)."""
        if shape.model == self.name and shape.base_loads is not None and len(shape.s) == len(self.s_nodes):
            return np.asarray(shape.base_loads, float)
        return None


def checked_inputs(robot, tensions, points, warm_start, model: str):
    """The validated (tensions (n,) N, points (M, 3) m) of an estimate_tip_force call; ValueError naming
    a bad robot, tensions, points or warm start (``model``: the estimator's model name)."""
    if not isinstance(robot, TendonRobot):
        raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
    tau = as_tensions(tensions, robot.n_tendons)
    pts = as_points(points, BASE_TOLERANCE_FRACTION * robot.length)
    if not isinstance(warm_start, np.ndarray):
        check_warm_start(warm_start, model)
    return tau, pts


def check_warm_start(warm_start, model: str) -> None:
    """Raise ValueError unless warm_start is None or a ForceEstimate / Shape of ``model``."""
    if warm_start is None:
        return
    shape = getattr(warm_start, "shape", warm_start)
    if not isinstance(shape, Shape) or shape.model != model:
        raise ValueError(f"warm_start must be a previous {model} ForceEstimate or Shape, got "
                         f"{type(warm_start).__name__}")


def estimate_tip_force(robot: TendonRobot, tensions, points, warm_start=None, *,
                       statistics: StatisticalModel | None = None, noise=None, prior: ForcePrior | None = None,
                       tension_prior: TensionPrior | None = None, plate=None,
                       contact_probability: float | None = None, tip_observed: bool = False,
                       max_iterations: int = 40, n_steps: int = DEFAULT_STEPS) -> ForceEstimate:
    """Tip force (3,) N in B that makes the rod under tensions (n,) N match ordered points (M, 3) m in B.

    The points run base → tip with unknown arc lengths (matched by closest point; a partial view is fine).
    The estimate is the MAP of :mod:`cosserat.estimation` under ``statistics`` (a StatisticalModel), or
    its parts given one by one: ``noise`` a PointNoise (default: independent
    errors whose scale is estimated from the fit's own residual), ``prior`` a ForcePrior (default isotropic,
    std 3 EI/L²), ``tension_prior`` a TensionPrior (default: the tensions are exact), ``plate`` a
    cosserat.Plate (contact and free hypotheses compared by their evidence; ``contact_probability`` the prior
    probability of contact), ``tip_observed`` True when the last point is the tip centre itself (not an
    occluded end). ``warm_start`` takes the previous frame's estimate. The result carries the posterior
    covariance (N²) and ``converged``; a failed fit says why in ``message``.

    Example
    -------
    >>> from cosserat import solve_forward
    >>> robot = TendonRobot()
    >>> truth = solve_forward(robot, [2.0, 0, 0, 0], tip_force=(0.1, -0.05, 0.0))
    >>> est = estimate_tip_force(robot, [2.0, 0, 0, 0], truth.at(np.linspace(0, robot.length, 30)))
    >>> bool(est.converged and np.allclose(est.force, (0.1, -0.05, 0.0), atol=1e-6))
    True
    """
    tau, pts = checked_inputs(robot, tensions, points, warm_start, "cosserat")
    return estimate(CosseratSide(robot, n_steps), tau, pts, statistics=statistics, warm_start=warm_start,
                    noise=noise, prior=prior, tension_prior=tension_prior, plate=plate,
                    contact_probability=contact_probability, tip_observed=tip_observed,
                    max_iterations=max_iterations)
