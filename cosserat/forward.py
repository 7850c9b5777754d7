"""The Cosserat rod model (:class:`CosseratModel`) and forward statics of any model (:func:`solve_forward`):
the equilibrium shape under tensions, tip force and tip moment."""
from __future__ import annotations

import numpy as np

from .models import RodModel, as_model, read_only
from .newton import SolveReport, levenberg_marquardt
from .robot import TendonRobot
from .shooting import DEFAULT_STEPS, MAX_STEPS, shooting_problem, steps_cost
from .solution import Shape
from .validation import as_count, as_tensions, as_tolerance, as_vector

FORWARD_TOL = 1e-9  # N: tip load balance (forces, moments / L)
MAX_TOL = 1e-3      # N: a looser balance would accept shapes that are not equilibria
MAX_ITERATIONS = 10_000
EQUILIBRIUM_ITERATIONS = 30   # the estimator's equilibrium solves (each from a nearby start)


def check_solver_options(tol, max_iterations, max_tol: float = MAX_TOL) -> tuple[float, int]:
    """Validated (tol, max_iterations) of a forward solve; ValueError naming the bad one."""
    return (as_tolerance("tol", tol, max_tol),
            as_count("max_iterations", max_iterations, 1, MAX_ITERATIONS,
                     lambda n: "too long: each iteration evaluates a Jacobian"))


def straight_guess(robot: TendonRobot, tip_force: np.ndarray, tip_moment: np.ndarray) -> np.ndarray:
    """Shooting unknowns (n(0), m(0)/L) (6,) N of the straight rod carrying the given tip load and its weight."""
    L = robot.length
    e3 = np.array([0.0, 0.0, 1.0])
    weight = robot.weight_per_length * L
    n0 = tip_force + weight
    m0 = tip_moment + np.cross(L * e3, tip_force) + np.cross(0.5 * L * e3, weight)
    return np.concatenate([n0, m0 / L])


def warm_start_loads(warm_start, model: str = "cosserat") -> np.ndarray | None:
    """Shooting unknowns from a warm start: a Shape, an estimate holding one (``.shape``), or a (6,) array."""
    if warm_start is None:
        return None
    shape = getattr(warm_start, "shape", None)
    if isinstance(shape, Shape):
        warm_start = shape
    if isinstance(warm_start, Shape):
        if warm_start.model != model or warm_start.base_loads is None:
            return None
        return np.asarray(warm_start.base_loads, dtype=float)
    return as_vector("warm_start", warm_start, 6)


def shape_from_solution(problem, x, tensions, force, moment, report=None, model: str = "cosserat") -> Shape:
    """Evaluate the shooting problem at unknowns x and wrap nodes, frames and strains into a Shape."""
    r, gap, P, T, R, W = (np.asarray(a) for a in problem.evaluate(x, tensions, force, moment))
    K = P.shape[1]
    rotations = R.T.reshape(K, 3, 3)
    converged, message, iterations = True, "converged", 0
    if report is not None:
        converged, message, iterations = report.converged, report.message, report.iterations
    gap_norm = float(np.max(np.abs(gap)))
    if converged and gap_norm > 1e-7:
        converged, message = False, f"base strain recovery did not converge (load mismatch {gap_norm:.2e} N)"
    return Shape(s=problem.s.copy(), positions=P.T.copy(), rotations=rotations, tangents=T.T.copy(),
                 strains=W.T.copy(), base_loads=np.asarray(x, dtype=float).copy(), tensions=tensions.copy(),
                 tip_force=force.copy(), tip_moment=moment.copy(), converged=converged, message=message,
                 iterations=iterations, residual_norm=float(np.max(np.abs(r.ravel()))), model=model)


class CosseratModel(RodModel):
    """The Cosserat rod of ``robot`` by single shooting at ``n_steps`` RK4 steps (2 … 200, default 20).

    As the estimator's model side its internal unknowns are the base loads x = (n(0), m(0)/L) (6,) N.
    """

    name = "cosserat"
    options = ("n_steps",)
    n_internal = 6

    def __init__(self, robot: TendonRobot, n_steps: int = DEFAULT_STEPS):
        super().__init__(robot)
        self.n_steps = as_count("n_steps", n_steps, 2, MAX_STEPS, steps_cost)
        self.problem = shooting_problem(robot, self.n_steps)
        self.s_nodes = read_only(self.problem.s)
        self._jac = self.problem.jacobian(("x", "force", "tensions"))
        self._zero = read_only(np.zeros(3))
        self._freeze()

    def solve(self, tensions, tip_force=(0.0, 0.0, 0.0), tip_moment=None, *, warm_start=None,
              tol: float | None = None, max_iterations: int = 60) -> Shape:
        """Equilibrium Shape for tensions (n,) N, tip force (3,) N and tip moment (3,) N m in B.

        Shooting on the base loads with damped Newton from the straight rod or ``warm_start`` (a previous
        Cosserat Shape, an estimate holding one, or base loads (6,) N); ``tol`` 1e-12 … 1e-3 N (default
        1e-9), ``max_iterations`` 1 … 10 000, else a ValueError that says why.
        """
        tol, max_iterations = check_solver_options(FORWARD_TOL if tol is None else tol, max_iterations)
        robot = self.robot
        tau = as_tensions(tensions, robot.n_tendons)
        F = as_vector("tip_force", tip_force, 3)
        M = np.zeros(3) if tip_moment is None else as_vector("tip_moment", tip_moment, 3)
        problem = self.problem
        x0 = warm_start_loads(warm_start, self.name)
        if x0 is None:
            x0 = straight_guess(robot, F, M)
        jac = problem.residual_jacobian

        def residual(x):
            return np.asarray(problem.evaluate(x, tau, F, M)[0]).ravel()

        def jacobian(x):
            out = jac(x, tau, F, M)
            return np.asarray(out[0]).ravel(), np.asarray(out[1])

        report = levenberg_marquardt(residual, jacobian, x0, tol=tol, max_iterations=max_iterations)
        return shape_from_solution(problem, report.x, tau, F, M, report, self.name)

    # --- the estimator's model side ---------------------------------------------------------------------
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
        jac, ev, zero = self.problem.residual_jacobian, self.problem.evaluate, self._zero
        rep = levenberg_marquardt(
            lambda x: np.asarray(ev(x, tensions, force, zero)[0]).ravel(),
            lambda x: tuple(np.asarray(a).ravel() if i == 0 else np.asarray(a)
                            for i, a in enumerate(jac(x, tensions, force, zero))),
            np.asarray(x0, float), tol=FORWARD_TOL, max_iterations=EQUILIBRIUM_ITERATIONS,
            chord_jacobian=jacobian)
        return rep.x, rep.converged

    def shape(self, x, force, tensions, converged, message, iterations) -> Shape:
        """The Shape at base loads x, carrying the fit's report."""
        rep = SolveReport(np.asarray(x, float), bool(converged), message, int(iterations), 0.0)
        return shape_from_solution(self.problem, np.asarray(x, float), np.asarray(tensions, float),
                                   np.asarray(force, float), self._zero, rep, self.name)

    def internal_from_shape(self, shape: Shape):
        """Base loads of a previous Cosserat Shape of the same discretisation (else None)."""
        if shape.model == self.name and shape.base_loads is not None and len(shape.s) == len(self.s_nodes):
            return np.asarray(shape.base_loads, float)
        return None


def solve_forward(model: RodModel | TendonRobot, tensions, tip_force=(0.0, 0.0, 0.0), tip_moment=None, *, warm_start=None,
                  tol: float | None = None, max_iterations: int = 60, n_steps: int | None = None) -> Shape:
    """Equilibrium Shape of ``model`` for tendon tensions (n,) N, tip force (3,) N and tip moment (3,) N m in B.

    ``model`` is any model of :func:`cosserat.build_model` ("cosserat", "pcc", "prbm"), or a TendonRobot:
    the Cosserat rod at ``n_steps`` RK4 steps (2 … 200, default 20). ``warm_start`` (a previous Shape or
    estimate of the same model) speeds up sequences; ``tol`` (N, default the model's: 1e-9 for the Cosserat
    rod) and ``max_iterations`` (1 … 10 000) are checked: anything else is a ValueError that says why.
    Check ``shape.converged``: a failed solve is reported, never returned as if it were an equilibrium.

    Example
    -------
    >>> robot = TendonRobot()
    >>> shape = solve_forward(robot, [1.0, 0.0, 0.0, 0.0])
    >>> bool(shape.converged and shape.tip_position[0] > 0)   # tendon 0 bends the rod toward +x
    True
    """
    return as_model(model, n_steps=n_steps).solve(tensions, tip_force, tip_moment, warm_start=warm_start, tol=tol,
                                                 max_iterations=max_iterations)
