"""Forward statics: the equilibrium shape of the tendon rod under tensions, tip force and tip moment."""
from __future__ import annotations

import numpy as np

from .newton import levenberg_marquardt
from .robot import TendonRobot
from .shooting import DEFAULT_STEPS, MAX_STEPS, shooting_problem, steps_cost
from .solution import Shape
from .validation import as_count, as_tensions, as_tolerance, as_vector

FORWARD_TOL = 1e-9  # N: tip load balance (forces, moments / L)
MAX_TOL = 1e-3      # N: a looser balance would accept shapes that are not equilibria
MAX_ITERATIONS = 10_000


def check_solver_options(n_steps, tol, max_iterations) -> tuple[int, float, int]:
    """Validated (n_steps, tol, max_iterations) of a Cosserat solve; ValueError naming the bad one."""
    return (as_count("n_steps", n_steps, 2, MAX_STEPS, steps_cost), as_tolerance("tol", tol, MAX_TOL),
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


def warm_start_loads(warm_start) -> np.ndarray | None:
    """Shooting unknowns from a warm start: a Shape, an estimate holding one (``.shape``), or a (6,) array."""
    if warm_start is None:
        return None
    shape = getattr(warm_start, "shape", None)
    if isinstance(shape, Shape):
        warm_start = shape
    if isinstance(warm_start, Shape):
        if warm_start.model != "cosserat" or warm_start.base_loads is None:
            return None
        return np.asarray(warm_start.base_loads, dtype=float)
    return as_vector("warm_start", warm_start, 6)


def shape_from_solution(problem, x, tensions, force, moment, report=None) -> Shape:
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
                 iterations=iterations, residual_norm=float(np.max(np.abs(r.ravel()))))


def solve_forward(robot: TendonRobot, tensions, tip_force=(0.0, 0.0, 0.0), tip_moment=None, warm_start=None,
                  n_steps: int = DEFAULT_STEPS, tol: float = FORWARD_TOL, max_iterations: int = 60) -> Shape:
    """Equilibrium Shape of ``robot`` for tendon tensions (n,) N, tip force (3,) N and tip moment (3,) N m in B.

    Shooting on the base loads with damped Newton; ``warm_start`` (a previous Shape) speeds up sequences.
    ``n_steps`` (2 … 200 RK4 steps), ``tol`` (1e-12 … 1e-3 N) and ``max_iterations`` (1 … 10 000) are
    checked: anything else is a ValueError that says why.
    Check ``shape.converged``: a failed solve is reported, never returned as if it were an equilibrium.

    Example
    -------
    >>> robot = TendonRobot()
    >>> shape = solve_forward(robot, [1.0, 0.0, 0.0, 0.0])
    >>> bool(shape.converged and shape.tip_position[0] > 0)   # tendon 0 bends the rod toward +x
    True
    """
    if not isinstance(robot, TendonRobot):
        raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
    n_steps, tol, max_iterations = check_solver_options(n_steps, tol, max_iterations)
    tau = as_tensions(tensions, robot.n_tendons)
    F = as_vector("tip_force", tip_force, 3)
    M = np.zeros(3) if tip_moment is None else as_vector("tip_moment", tip_moment, 3)
    problem = shooting_problem(robot, n_steps)
    x0 = warm_start_loads(warm_start)
    if x0 is None:
        x0 = straight_guess(robot, F, M)
    jac = problem.residual_jacobian

    def residual(x):
        return np.asarray(problem.evaluate(x, tau, F, M)[0]).ravel()

    def jacobian(x):
        out = jac(x, tau, F, M)
        return np.asarray(out[0]).ravel(), np.asarray(out[1])

    report = levenberg_marquardt(residual, jacobian, x0, tol=tol, max_iterations=max_iterations)
    return shape_from_solution(problem, report.x, tau, F, M, report)
