"""Piecewise-constant-curvature (PCC) tendon model with virtual-work statics.

The rod is ``n_segments`` inextensible, unshearable, torsion-free arcs of equal length ℓ = L/n. Segment j
bends with the body-frame curvature u_j = (u_x, u_y, 0), constant along it. With straight routing the
length of tendon i is exactly l_i = Σ_j ℓ (1 + u_jx r_iy − u_jy r_ix), so the potential

    Π(q) = Σ_j ½ ℓ EI |u_j|² + Σ_i τ_i l_i(q) − F·p(L) − Σ_k w_k ρ A g·p(s_k)

(weight by Gauss quadrature along each arc) is stationary at equilibrium: ∂Π/∂q = 0. Unknowns q_j = L u_j.

What PCC cannot represent: curvature varying inside a segment (a tip force makes curvature grow linearly
toward the base, which n segments only approximate), torsion (tip forces off the bending plane twist a real
rod), shear and extension (axial tendon compression and axial tip load do not change its length, so the
axial force component is invisible to it except through bending), and distributed loads other than its
quadrature of weight. Its tip-force estimates are therefore biased, most of all along the backbone.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .forward import check_solver_options
from .models import RodModel, as_model, read_only
from .newton import SolveReport, levenberg_marquardt
from .robot import TendonRobot
from .solution import ForceEstimate, Shape
from .tendons import skew
from .validation import as_count, as_tensions, as_vector

DEFAULT_SEGMENTS = 4
MAX_SEGMENTS = 64   # the symbolic problem's build time grows as ~n^1.5..2: 32 segments ~1.3 s, 64 ~3.5 s
MAX_TOL = 1e-3      # N
FORWARD_TOL = 1e-10  # N: the virtual-work balance of a forward solve


def segments_cost(n: int) -> str:
    """Build time and memory of the symbolic PCC problem with n segments (measured on 2 cores)."""
    return (f"about {3.5 * (n / 64) ** 2:.0f} s and {0.35 * (n / 64) ** 2:.1f} GB to build its symbolic "
            f"problem (grows as n^2; the default is {DEFAULT_SEGMENTS})")
NODES_PER_SEGMENT = 4
_GAUSS = np.polynomial.legendre.leggauss(3)


def _arc(u, sigma):
    """Position (3,) and rotation (3, 3) after arc length σ of constant body curvature u = (u_x, u_y, 0)."""
    k2 = u[0] ** 2 + u[1] ** 2
    k = ca.sqrt(k2 + 1e-300)
    small = k2 * sigma**2 < 1e-8
    f1 = ca.if_else(small, sigma - k2 * sigma**3 / 6.0, ca.sin(k * sigma) / k)           # sin(kσ)/k
    f2 = ca.if_else(small, sigma**2 / 2.0 - k2 * sigma**4 / 24.0, (1 - ca.cos(k * sigma)) / (k2 + 1e-300))
    e3 = ca.DM([0.0, 0.0, 1.0])
    U = skew(u)
    p = f1 * e3 + f2 * ca.cross(u, e3)
    R = ca.DM.eye(3) + f1 * U + f2 * (U @ U)                                              # Rodrigues
    return p, R


class PCCProblem:
    """Symbolic PCC statics of one robot at one segment count: equilibrium residual and sampled centreline."""

    def __init__(self, robot: TendonRobot, n_segments: int = DEFAULT_SEGMENTS):
        if not isinstance(robot, TendonRobot):
            raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
        n_segments = as_count("n_segments", n_segments, 1, MAX_SEGMENTS, segments_cost)
        self.robot, self.n_segments = robot, n_segments
        n, L = self.n_segments, robot.length
        ell = L / n
        q = ca.SX.sym("q", 2 * n)
        tau = ca.SX.sym("tau", robot.n_tendons)
        F = ca.SX.sym("F", 3)
        g = ca.DM(robot.weight_per_length)
        offsets = robot.tendon_offsets
        p, R = ca.DM.zeros(3), ca.DM.eye(3)
        P, T, Rs = [p], [R[:, 2]], [ca.reshape(R.T, 9, 1)]
        energy = 0
        gx, gw = _GAUSS
        for j in range(n):
            u = ca.vertcat(q[2 * j] / L, q[2 * j + 1] / L, 0)
            energy += 0.5 * ell * robot.EI * (u[0] ** 2 + u[1] ** 2)
            for i in range(robot.n_tendons):
                energy += tau[i] * ell * (1 + u[0] * offsets[i, 1] - u[1] * offsets[i, 0])
            for xg, wg in zip(gx, gw):
                pq, _ = _arc(u, 0.5 * ell * (xg + 1))
                energy -= 0.5 * ell * wg * ca.dot(g, p + R @ pq)
            for m in range(1, NODES_PER_SEGMENT + 1):
                pm, Rm = _arc(u, ell * m / NODES_PER_SEGMENT)
                P.append(p + R @ pm)
                T.append((R @ Rm)[:, 2])
                Rs.append(ca.reshape((R @ Rm).T, 9, 1))
            pe, Re = _arc(u, ell)
            p, R = p + R @ pe, R @ Re
        energy -= ca.dot(F, p)
        c = ca.gradient(energy, q) / L                                                      # N
        Pm, Tm = ca.horzcat(*P), ca.horzcat(*T)
        self.s = np.linspace(0.0, L, n * NODES_PER_SEGMENT + 1)
        self.evaluate = ca.Function("pcc_eval", [q, tau, F], [c, Pm, Tm, ca.horzcat(*Rs)])
        self.residual_jacobian = ca.Function("pcc_rjac", [q, tau, F], [c, ca.jacobian(c, q)])
        z = ca.vertcat(q, F, tau)
        out = [c, ca.vec(Pm), ca.vec(Tm)]
        self.side_jacobian = ca.Function(
            "pcc_side", [q, tau, F], [c, ca.jacobian(c, z), out[1], ca.jacobian(out[1], z), out[2],
                                       ca.jacobian(out[2], z)])


@lru_cache(maxsize=32)
def pcc_problem(robot: TendonRobot, n_segments: int = DEFAULT_SEGMENTS) -> PCCProblem:
    """The cached :class:`PCCProblem` of ``robot`` with ``n_segments`` arcs."""
    return PCCProblem(robot, n_segments)


def _shape(problem: PCCProblem, q, tau, F, report, name: str = "pcc") -> Shape:
    c, P, T, R = (np.asarray(a) for a in problem.evaluate(q, tau, F))
    K = P.shape[1]
    L, n = problem.robot.length, problem.n_segments
    u = np.repeat(np.asarray(q).reshape(n, 2) / L, NODES_PER_SEGMENT, axis=0)
    strains = np.zeros((K, 6))
    strains[:, 2] = 1.0
    strains[1:, 3:5] = u
    strains[0, 3:5] = u[0]
    return Shape(s=problem.s.copy(), positions=P.T.copy(), rotations=R.T.reshape(K, 3, 3), tangents=T.T.copy(),
                 strains=strains, tensions=tau.copy(), tip_force=np.asarray(F, float).copy(),
                 converged=report.converged, message=report.message, iterations=report.iterations,
                 residual_norm=float(np.max(np.abs(c))), model=name, state=np.asarray(q, float).copy())


def _warm_state(warm_start, n_segments, name: str = "pcc"):
    """The PCC Shape to start from, None (none given, or a Shape of another model or segment count: a cold
    start), or ValueError for anything that is not a Shape or an estimate holding one."""
    if warm_start is None:
        return None
    shape = getattr(warm_start, "shape", warm_start)
    if not isinstance(shape, Shape):
        raise ValueError(f"warm_start must be a previous Shape or ForceEstimate, got {type(warm_start).__name__}")
    if isinstance(shape, Shape) and shape.model == name and shape.state is not None \
            and shape.state.size == 2 * n_segments:
        return shape
    return None


class PCCModel(RodModel):
    """The PCC model of ``robot`` with ``n_segments`` constant-curvature arcs (1 … 64, default 4).

    As the estimator's model side its internal unknowns are x = q (2 n_segments) = L u_j. It carries no
    tip moment (its arcs have no torsion and its potential no moment work).
    """

    name = "pcc"
    options = ("n_segments",)

    def __init__(self, robot: TendonRobot, n_segments: int = DEFAULT_SEGMENTS):
        super().__init__(robot)
        self.n_segments = as_count("n_segments", n_segments, 1, MAX_SEGMENTS, segments_cost)
        self.problem = pcc_problem(robot, self.n_segments)
        self.s_nodes = read_only(self.problem.s)
        self.n_internal = 2 * self.n_segments
        self._freeze()

    def solve(self, tensions, tip_force=(0.0, 0.0, 0.0), tip_moment=None, *, warm_start=None,
              tol: float | None = None, max_iterations: int = 60) -> Shape:
        """PCC equilibrium Shape for tensions (n,) N and tip force (3,) N in B (``shape.model == "pcc"``).

        ``tip_moment`` must be None or zero; ``warm_start`` a previous Shape or estimate (another model's or
        segment count's is a cold start); ``tol`` in [1e-12, 1e-3] N (default 1e-10), ``max_iterations``
        1 … 10 000 (ValueError otherwise).
        """
        tol, max_iterations = check_solver_options(FORWARD_TOL if tol is None else tol, max_iterations, MAX_TOL)
        tau = as_tensions(tensions, self.robot.n_tendons)
        F = as_vector("tip_force", tip_force, 3)
        if tip_moment is not None and np.any(as_vector("tip_moment", tip_moment, 3) != 0.0):
            raise ValueError("tip_moment: the PCC model carries no tip moment (torsion-free arcs); use the "
                             "cosserat or prbm model")
        problem = self.problem
        warm = _warm_state(warm_start, problem.n_segments, self.name)
        q0 = warm.state if warm is not None else np.zeros(2 * problem.n_segments)
        rep = levenberg_marquardt(
            lambda q: np.asarray(problem.evaluate(q, tau, F)[0]).ravel(),
            lambda q: _residual_and_jacobian(problem, q, tau, F),
            q0, tol=tol, max_iterations=max_iterations)
        rep.x = np.asarray(rep.x)
        return _shape(problem, rep.x, tau, F, rep, self.name)

    # --- the estimator's model side ---------------------------------------------------------------------
    def rest(self, force, tensions) -> np.ndarray:
        """The straight rod (q = 0)."""
        return np.zeros(self.n_internal)

    def evaluate(self, x, force, tensions):
        """(equilibrium residual (2n,) N, node positions (K, 3) m, node tangents (K, 3))."""
        c, P, T, _ = self.problem.evaluate(x, tensions, force)
        return np.asarray(c).ravel(), np.asarray(P).T, np.asarray(T).T

    def linearise(self, x, force, tensions):
        """(c, dc, P, dP, T, dT) with derivative columns (q, F, τ)."""
        c, Jc, P, JP, T, JT = (np.asarray(a) for a in self.problem.side_jacobian(x, tensions, force))
        K, n = len(self.s_nodes), Jc.shape[1]
        return c.ravel(), Jc, P.reshape(K, 3), JP.reshape(K, 3, n), T.reshape(K, 3), JT.reshape(K, 3, n)

    def equilibrium(self, x0, force, tensions, jacobian=None):
        """(q, converged) balancing the virtual work from x0 (damped Newton; chord steps first with
        ``jacobian``, dc/dq near x0, when given)."""
        rep = levenberg_marquardt(lambda q: np.asarray(self.problem.evaluate(q, tensions, force)[0]).ravel(),
                                  lambda q: _residual_and_jacobian(self.problem, q, tensions, force),
                                  np.asarray(x0, float), tol=1e-10, max_iterations=30, chord_jacobian=jacobian)
        return rep.x, rep.converged

    def shape(self, x, force, tensions, converged, message, iterations) -> Shape:
        """The PCC Shape at curvatures x."""
        return _shape(self.problem, np.asarray(x, float), np.asarray(tensions, float), np.asarray(force, float),
                      SolveReport(np.asarray(x, float), bool(converged), message, int(iterations), 0.0), self.name)

    def internal_from_shape(self, shape: Shape):
        """Curvatures of a previous PCC Shape with the same segment count (else None)."""
        warm = _warm_state(shape, self.problem.n_segments, self.name)
        return None if warm is None else np.asarray(warm.state, float)


def _residual_and_jacobian(problem, q, tau, F):
    c, J = problem.residual_jacobian(q, tau, F)
    return np.asarray(c).ravel(), np.asarray(J)


def solve_forward(model: PCCModel | TendonRobot, tensions, tip_force=(0.0, 0.0, 0.0), tip_moment=None, *,
                  warm_start=None, tol: float | None = None, max_iterations: int = 60,
                  n_segments: int | None = None) -> Shape:
    """PCC equilibrium Shape of ``model`` (a PCCModel, or a TendonRobot with ``n_segments`` arcs, default 4)
    for tensions (n,) N and tip force (3,) N in B; see :meth:`PCCModel.solve`.

    Example
    -------
    >>> robot = TendonRobot()
    >>> shape = solve_forward(robot, [1.0, 0, 0, 0])
    >>> round(float(shape.strains[-1, 4]), 4) == round(1.0 * robot.tendon_offset / robot.EI, 4)
    True
    """
    return as_model(model, "pcc", n_segments=n_segments).solve(
        tensions, tip_force, tip_moment, warm_start=warm_start, tol=tol, max_iterations=max_iterations)


def estimate_tip_force(model: PCCModel | TendonRobot, tensions, points, *, warm_start=None,
                       n_segments: int | None = None, **options) -> ForceEstimate:
    """PCC tip force (3,) N in B matching ordered points (M, 3) m under tensions (n,) N.

    ``model`` a PCCModel, or a TendonRobot with ``n_segments`` arcs (default 4); the rest as
    :func:`cosserat.estimate_tip_force` (the shared estimator of cosserat.estimation).

    Example
    -------
    >>> robot = TendonRobot()
    >>> truth = solve_forward(robot, [1.0, 0, 0, 0.5], tip_force=(0.05, 0.02, 0.0))
    >>> est = estimate_tip_force(robot, [1.0, 0, 0, 0.5], truth.at(np.linspace(0, robot.length, 30)))
    >>> bool(est.converged and np.allclose(est.force[:2], (0.05, 0.02), atol=1e-5))
    True
    """
    return as_model(model, "pcc", n_segments=n_segments).estimate(tensions, points, warm_start=warm_start, **options)
