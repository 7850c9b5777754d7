"""Pseudo-rigid-body (PRB) model of the tendon rod: forward statics and tip-force estimation on pinocchio.

The third physics baseline beside the Cosserat rod and PCC (Rao et al. 2021 benchmark all of them): the rod
is a chain of rigid links joined by spring joints (see :mod:`cosserat.prbm_chain` for the discretisation,
the stiffness factors and the statics). Same call signatures and result types as ``cosserat.solve_forward``
and ``cosserat.estimate_tip_force``; results carry ``shape.model == "prbm"`` and the joint angles in
``shape.state``.

What the PRB model cannot represent: extension and shear (links are rigid, so the axial tendon compression
and an axial tip load do not shorten it, and the axial force is seen only through bending), and curvature
between joints (a few links give a polygon; the error falls as 1/n²).

Example
-------
>>> robot = TendonRobot()
>>> shape = solve_forward(robot, [1.0, 0, 0, 0], tip_force=(0.0, 0.05, 0.0))
>>> est = estimate_tip_force(robot, [1.0, 0, 0, 0], shape.at(np.linspace(0, robot.length, 30)))
>>> bool(est.converged and np.allclose(est.force, (0.0, 0.05, 0.0), atol=1e-6))
True
"""
from __future__ import annotations

import numpy as np

from .forward import check_solver_options
from .models import RodModel, as_model, read_only
from .newton import SolveReport, levenberg_marquardt
from .prbm_chain import DEFAULT_JOINTS, DEFAULT_ROUTING_GAP, MAX_JOINTS, PRBChain, joints_cost, prb_chain
from .robot import TendonRobot
from .solution import ForceEstimate, Shape
from .validation import as_count, as_flag, as_number, as_tensions, as_vector

__all__ = ["PRBModel", "solve_forward", "estimate_tip_force", "PRBChain", "prb_chain", "DEFAULT_JOINTS",
           "DEFAULT_ROUTING_GAP"]

FORWARD_TOL = 1e-9            # N: generalised-force balance (joint moments / L)


def _warm_shape(warm_start, chain: PRBChain, name: str = "prbm"):
    """The PRB Shape inside a warm start (a Shape or an estimate holding one), or None if it is not one of ours."""
    shape = getattr(warm_start, "shape", warm_start)
    if isinstance(shape, Shape) and shape.model == "prbm" and shape.state is not None \
            and np.asarray(shape.state).shape == (chain.nv,):
        return shape
    return None


def _warm_angles(warm_start, chain: PRBChain, strict: bool, name: str = "prbm") -> np.ndarray:
    """Initial joint angles (nv,) rad from a warm start (PRB Shape/estimate or an angle array) or the straight rod.

    Another model's Shape is ignored (straight start) unless ``strict``, where it is a ValueError.
    """
    if warm_start is None:
        return np.zeros(chain.nv)
    shape = _warm_shape(warm_start, chain, name)
    if shape is not None:
        return np.array(shape.state, dtype=float)
    if isinstance(getattr(warm_start, "shape", warm_start), Shape):
        if not strict:
            return np.zeros(chain.nv)
        raise ValueError(f"warm_start must come from the PRB model with {chain.n_joints} joints "
                         f"(torsion={chain.torsion}); got a '{getattr(warm_start, 'shape', warm_start).model}' "
                         f"shape of {len(getattr(warm_start, 'shape', warm_start).s)} nodes")
    return as_vector("warm_start", warm_start, chain.nv)


def _shape(chain: PRBChain, q, tau, F, M, report, residual, name: str = "prbm") -> Shape:
    kin = chain.kinematics(q)
    return Shape(s=chain.s_nodes.copy(), positions=kin.positions, rotations=kin.rotations, tangents=kin.tangents,
                 tensions=tau.copy(), tip_force=np.asarray(F, float).copy(),
                 tip_moment=None if M is None else np.asarray(M, float).copy(), converged=bool(report.converged),
                 message=report.message, iterations=report.iterations, residual_norm=float(residual),
                 model=name, state=np.asarray(q, float).copy())


def _newton(chain: PRBChain, tau, F, M, q0, tol, max_iterations, chord_jacobian=None):
    """Levenberg–Marquardt on the joint-space balance c(q) = 0 from q0 (chord steps first with
    ``chord_jacobian`` when given); a SolveReport."""
    def residual(q):
        return chain.statics(q, tau, F, M, derivatives=False).c

    def jacobian(q):
        st = chain.statics(q, tau, F, M)
        return st.c, st.dc_dq

    return levenberg_marquardt(residual, jacobian, q0, tol=tol, max_iterations=max_iterations,
                               chord_jacobian=chord_jacobian)


def _continuation(chain: PRBChain, tau, F, M, tol, max_iterations, failed, steps: int = 8):
    """Retry a failed solve by ramping the loads from zero (the branch continuous with the unloaded rod).

    Large compressive tip loads (beyond about π² EI / 4L²) have several equilibria and the straight start
    can stall between them; the ramp follows one branch. Returns the last report (converged or not).
    """
    q, total = np.zeros(chain.nv), failed.iterations
    for k in range(1, steps + 1):
        a = k / steps
        rep = _newton(chain, a * tau, a * F, None if M is None else a * M, q, tol, max_iterations)
        total += rep.iterations
        rep.iterations = total
        if not rep.converged:
            rep.message = f"{failed.message}; load continuation stalled at {a:.0%} of the load: {rep.message}"
            return rep
        q = rep.x
    rep.message = f"converged (load continuation in {steps} steps)"
    return rep


class PRBModel(RodModel):
    """The PRB chain of ``robot``: ``n_joints`` spring joints (1 … 100, default 10), 3 DOF each with
    ``torsion`` else 2, tendon routing points ``routing_gap``·h/2 (0 < gap <= 1) before and after each joint.

    As the estimator's model side its internal unknowns are the joint angles q (nv,) rad.
    """

    name = "prbm"
    options = ("n_joints", "torsion", "routing_gap")

    def __init__(self, robot: TendonRobot, n_joints: int = DEFAULT_JOINTS, torsion: bool = True,
                 routing_gap: float = DEFAULT_ROUTING_GAP):
        super().__init__(robot)
        self.n_joints = as_count("n_joints", n_joints, 1, MAX_JOINTS, joints_cost)
        self.torsion = as_flag("torsion", torsion)
        self.routing_gap = as_number("routing_gap", routing_gap)
        self.chain = prb_chain(robot, self.n_joints, self.torsion, self.routing_gap)
        self.s_nodes = read_only(self.chain.s_nodes)
        self.n_internal = self.chain.nv
        self._freeze()

    def solve(self, tensions, tip_force=(0.0, 0.0, 0.0), tip_moment=None, *, warm_start=None,
              tol: float | None = None, max_iterations: int = 60) -> Shape:
        """PRB equilibrium Shape for tensions (n,) N, tip force (3,) N and tip moment (3,) N m in B.

        Damped Newton (Levenberg–Marquardt) on the joint-space balance, from the straight rod or
        ``warm_start`` (a previous PRB Shape or estimate, or joint angles (nv,) rad; another model's Shape is
        a straight start), then load continuation if it stalls. The Shape's nodes are the link midpoints
        s = 0, h, …, L with the link axes as tangents; ``shape.state`` holds the joint angles. ``tol`` in
        [1e-12, 1e-3] N (default 1e-9) and ``max_iterations`` 1 … 10 000 are checked (ValueError otherwise).
        """
        chain = self.chain
        tol, max_iterations = check_solver_options(FORWARD_TOL if tol is None else tol, max_iterations, 1e-3)
        tau = as_tensions(tensions, self.robot.n_tendons)
        F = as_vector("tip_force", tip_force, 3)
        M = None if tip_moment is None else as_vector("tip_moment", tip_moment, 3)
        q0 = _warm_angles(warm_start, chain, False, self.name)
        report = _newton(chain, tau, F, M, q0, tol, max_iterations)
        if not report.converged:
            report = _continuation(chain, tau, F, M, tol, max_iterations, report)
        return _shape(chain, report.x, tau, F, M, report, report.residual_norm, self.name)

    # --- the estimator's model side ---------------------------------------------------------------------
    def rest(self, force, tensions) -> np.ndarray:
        """The straight chain (q = 0)."""
        return np.zeros(self.n_internal)

    def evaluate(self, x, force, tensions):
        """(generalised-force residual (nv,) N, node positions (K, 3) m, node tangents (K, 3))."""
        st = self.chain.statics(x, tensions, force, derivatives=False)
        return st.c, st.kin.positions, st.kin.tangents

    def linearise(self, x, force, tensions):
        """(c, dc, P, dP, T, dT) with derivative columns (q, F, τ); analytic derivatives."""
        st = self.chain.statics(x, tensions, force)
        kin = st.kin
        K, n = len(self.s_nodes), len(tensions)
        # the tensions' virtual work is −Σ τ_i l_i(q): dc/dτ = (∂l/∂q)ᵀ / L
        dc_dtau = self.chain.tendon_length_gradient(kin).T / self.robot.length
        dc = np.hstack([st.dc_dq, st.dc_dF, dc_dtau])
        pad = np.zeros((K, 3, 3 + n))
        dP = np.concatenate([kin.node_jac, pad], axis=2)
        dT = np.concatenate([kin.tangent_jac, pad], axis=2)
        return st.c, dc, kin.positions, dP, kin.tangents, dT

    def equilibrium(self, x0, force, tensions, jacobian=None):
        """(q, converged) balancing the joint-space statics from x0 (damped Newton, then load continuation;
        chord steps first with ``jacobian``, dc/dq near x0, when given)."""
        rep = _newton(self.chain, np.asarray(tensions, float), np.asarray(force, float), None,
                      np.asarray(x0, float), FORWARD_TOL, 60, jacobian)
        if not rep.converged:
            rep = _continuation(self.chain, np.asarray(tensions, float), np.asarray(force, float), None,
                                FORWARD_TOL, 60, rep)
        return rep.x, rep.converged

    def shape(self, x, force, tensions, converged, message, iterations) -> Shape:
        """The PRB Shape at joint angles x."""
        c = self.chain.statics(x, tensions, force, derivatives=False).c
        rep = SolveReport(np.asarray(x, float), bool(converged), message, int(iterations), 0.0)
        return _shape(self.chain, np.asarray(x, float), np.asarray(tensions, float), np.asarray(force, float),
                      None, rep, float(np.max(np.abs(c))), self.name)

    def internal_from_shape(self, shape: Shape):
        """Joint angles of a previous PRB Shape of the same chain (else None)."""
        warm = _warm_shape(shape, self.chain, self.name)
        return None if warm is None else np.asarray(warm.state, float)

    def estimate_warm_start(self, warm_start, tensions):
        """A warm start for the estimator: a PRB Shape or estimate as given, joint angles (nv,) rad as the
        Shape at them; another model's Shape is a ValueError saying why."""
        chain = self.chain
        if warm_start is not None and not isinstance(warm_start, np.ndarray):
            shape = getattr(warm_start, "shape", warm_start)
            if _warm_shape(shape, chain, self.name) is None:
                _warm_angles(warm_start, chain, True, self.name)          # raises with the reason
        elif isinstance(warm_start, np.ndarray):
            q = as_vector("warm_start", warm_start, chain.nv)
            warm_start = _shape(chain, q, tensions, np.zeros(3), None, SolveReport(q, True, "", 0, 0.0), 0.0, self.name)
        return warm_start


def solve_forward(model: PRBModel | TendonRobot, tensions, tip_force=(0.0, 0.0, 0.0), tip_moment=None, *,
                  warm_start=None, tol: float | None = None, max_iterations: int = 60,
                  n_joints: int | None = None, torsion: bool | None = None,
                  routing_gap: float | None = None) -> Shape:
    """PRB equilibrium Shape of ``model`` (a PRBModel, or a TendonRobot with the chain options ``n_joints``
    (default 10), ``torsion`` (True), ``routing_gap`` (0.2)) for tensions (n,) N, tip force (3,) N and tip
    moment (3,) N m in B; see :meth:`PRBModel.solve`.

    Example
    -------
    >>> shape = solve_forward(TendonRobot(), [1.0, 0.0, 0.0, 0.0], n_joints=12)
    >>> bool(shape.converged and shape.tip_position[0] > 0)    # tendon 0 bends the rod toward +x
    True
    """
    return as_model(model, "prbm", n_joints=n_joints, torsion=torsion, routing_gap=routing_gap).solve(
        tensions, tip_force, tip_moment, warm_start=warm_start, tol=tol, max_iterations=max_iterations)


def estimate_tip_force(model: PRBModel | TendonRobot, tensions, points, *, warm_start=None,
                       n_joints: int | None = None, torsion: bool | None = None, routing_gap: float | None = None,
                       **options) -> ForceEstimate:
    """PRB tip force (3,) N in B making the chain under tensions (n,) N match ordered points (M, 3) m in B.

    ``model`` a PRBModel, or a TendonRobot with the chain options of :func:`solve_forward`; ``warm_start``
    also takes joint angles (nv,) rad; the rest as :func:`cosserat.estimate_tip_force` (the shared
    estimator of cosserat.estimation).

    Example
    -------
    >>> robot = TendonRobot()
    >>> truth = solve_forward(robot, [2.0, 0, 0, 0], tip_force=(0.1, -0.05, 0.0))
    >>> est = estimate_tip_force(robot, [2.0, 0, 0, 0], truth.at(np.linspace(0, robot.length, 30)))
    >>> bool(est.converged and np.allclose(est.force, (0.1, -0.05, 0.0), atol=1e-6))
    True
    """
    model = as_model(model, "prbm", n_joints=n_joints, torsion=torsion, routing_gap=routing_gap)
    return model.estimate(tensions, points, warm_start=warm_start, **options)
