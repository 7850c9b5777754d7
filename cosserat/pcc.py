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

from .fitting import fit_from_starts
from .inverse import MAX_RESIDUAL_FRACTION, MAX_STD_FACTOR
from .matching import chord_arclength
from .newton import levenberg_marquardt
from .robot import TendonRobot
from .solution import ForceEstimate, Shape
from .tendons import skew
from .validation import as_count, as_points, as_tensions, as_tolerance, as_vector

DEFAULT_SEGMENTS = 4
MAX_SEGMENTS = 64   # the symbolic problem's build time grows as ~n^1.5..2: 32 segments ~1.3 s, 64 ~3.5 s
MAX_TOL = 1e-3      # N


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
        z = ca.vertcat(q, F)
        out = [c, ca.vec(Pm), ca.vec(Tm)]
        self.fit_jacobian = ca.Function(
            "pcc_fit", [q, tau, F], [c, ca.jacobian(c, z), out[1], ca.jacobian(out[1], z), out[2],
                                      ca.jacobian(out[2], z)])


@lru_cache(maxsize=32)
def pcc_problem(robot: TendonRobot, n_segments: int = DEFAULT_SEGMENTS) -> PCCProblem:
    """The cached :class:`PCCProblem` of ``robot`` with ``n_segments`` arcs."""
    return PCCProblem(robot, n_segments)


def _shape(problem: PCCProblem, q, tau, F, report) -> Shape:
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
                 residual_norm=float(np.max(np.abs(c))), model="pcc", state=np.asarray(q, float).copy())


def _warm_state(warm_start, n_segments):
    shape = getattr(warm_start, "shape", warm_start)
    if isinstance(shape, Shape) and shape.model == "pcc" and shape.state is not None \
            and shape.state.size == 2 * n_segments:
        return shape
    return None


def solve_forward(robot: TendonRobot, tensions, tip_force=(0.0, 0.0, 0.0), n_segments: int = DEFAULT_SEGMENTS,
                  warm_start=None, tol: float = 1e-10, max_iterations: int = 60) -> Shape:
    """PCC equilibrium Shape for tensions (n,) N and tip force (3,) N in B (``shape.model == "pcc"``).

    ``n_segments`` 1 … 64, ``tol`` in [1e-12, 1e-3] N, ``max_iterations`` 1 … 10 000 (ValueError otherwise).

    Example
    -------
    >>> robot = TendonRobot()
    >>> shape = solve_forward(robot, [1.0, 0, 0, 0])
    >>> round(float(shape.strains[-1, 4]), 4) == round(1.0 * robot.tendon_offset / robot.EI, 4)
    True
    """
    if not isinstance(robot, TendonRobot):
        raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
    n_segments = as_count("n_segments", n_segments, 1, MAX_SEGMENTS, segments_cost)
    tol = as_tolerance("tol", tol, MAX_TOL)
    max_iterations = as_count("max_iterations", max_iterations, 1, 10_000)
    tau = as_tensions(tensions, robot.n_tendons)
    F = as_vector("tip_force", tip_force, 3)
    problem = pcc_problem(robot, n_segments)
    warm = _warm_state(warm_start, problem.n_segments)
    q0 = warm.state if warm is not None else np.zeros(2 * problem.n_segments)
    rep = levenberg_marquardt(
        lambda q: np.asarray(problem.evaluate(q, tau, F)[0]).ravel(),
        lambda q: _residual_and_jacobian(problem, q, tau, F),
        q0, tol=tol, max_iterations=max_iterations)
    rep.x = np.asarray(rep.x)
    return _shape(problem, rep.x, tau, F, rep)


def _residual_and_jacobian(problem, q, tau, F):
    c, J = problem.residual_jacobian(q, tau, F)
    return np.asarray(c).ravel(), np.asarray(J)


class PCCFit:
    """The PCC problem seen by the fitter: z = (q (2n), F (3))."""

    def __init__(self, problem: PCCProblem, tensions):
        self.problem, self.tau = problem, tensions
        self.s_nodes = problem.s
        self.n_internal = 2 * problem.n_segments
        self.n_theta = 3

    def evaluate(self, z):
        c, P, T, _ = self.problem.evaluate(z[: self.n_internal], self.tau, z[self.n_internal:])
        return np.asarray(c).ravel(), np.asarray(P).T, np.asarray(T).T

    def restore(self, z):
        """Re-solve the curvatures for the tip force in z (warm from z): (z', converged)."""
        ni, F = self.n_internal, z[self.n_internal:]
        rep = levenberg_marquardt(lambda q: np.asarray(self.problem.evaluate(q, self.tau, F)[0]).ravel(),
                                  lambda q: _residual_and_jacobian(self.problem, q, self.tau, F),
                                  z[:ni], tol=1e-10, max_iterations=30)
        return np.concatenate([rep.x, F]), rep.converged

    def linearise(self, z):
        c, Jc, P, JP, T, JT = (np.asarray(a) for a in
                               self.problem.fit_jacobian(z[: self.n_internal], self.tau, z[self.n_internal:]))
        K, n = len(self.s_nodes), z.size
        return c.ravel(), Jc, P.reshape(K, 3), JP.reshape(K, 3, n), T.reshape(K, 3), JT.reshape(K, 3, n)


def estimate_tip_force(robot: TendonRobot, tensions, points, warm_start=None,
                       n_segments: int = DEFAULT_SEGMENTS, max_iterations: int = 60,
                       max_residual: float | None = None, use_length: bool = True) -> ForceEstimate:
    """PCC tip force (3,) N in B matching ordered points (M, 3) m under tensions (n,) N; same fields as Cosserat.

    A fit whose RMS point distance exceeds ``max_residual`` (m; default 2 % of the length) is not converged.
    """
    tau = as_tensions(tensions, robot.n_tendons)
    pts = as_points(points, 0.2 * robot.length)
    problem = pcc_problem(robot, int(n_segments))
    fit_model = PCCFit(problem, tau)
    warm = _warm_state(warm_start, problem.n_segments)
    cold = np.zeros(2 * problem.n_segments + 3)
    if warm is not None:
        starts = [(np.concatenate([warm.state, warm.tip_force]), None), (cold, None)]
    else:
        starts = [(cold, chord_arclength(pts, robot.length)), (cold, None)]
    limit = MAX_RESIDUAL_FRACTION * robot.length if max_residual is None else float(max_residual)
    fit = fit_from_starts(fit_model, pts, starts, limit, max_iterations, use_length,
                          max_std=MAX_STD_FACTOR * robot.EI / robot.length**2)
    shape = _shape(problem, fit.z[: fit_model.n_internal], tau, fit.z[fit_model.n_internal:], fit)
    return ForceEstimate(force=fit.z[fit_model.n_internal:].copy(), converged=fit.converged, residual=fit.rms,
                         shape=shape, covariance=fit.covariance, message=fit.message,
                         iterations=fit.iterations, n_points=fit.n_points)
