"""The pseudo-rigid-body (PRB) chain of a tendon rod as a ``pinocchio.Model``, and its static equilibrium.

Discretisation (midpoint rule, ``n`` elastic joints, ``n + 1`` rigid links, h = L / n):

* joint j (j = 1…n) sits at arc length (j − ½) h; link 0 spans [0, h/2] and is clamped to the base, links
  1…n−1 have length h, the last link spans [L − h/2, L]. Segment-length factors γ = (1/2n, 1/n, …, 1/n, 1/2n).
* every joint is a universal joint R_x(a) R_y(b) (two bending DOF) followed, with ``torsion=True``, by a
  twist R_z(c) about the link axis; its springs are k_b = EI / h on a and b and k_t = GJ / h on c, i.e. the
  rod's bending and torsion energy ½ EI κ² h of one segment lumped at its joint (stiffness factor 1).
* tendon i runs at the offset r_i parallel to each link (constant length) and crosses joint j in a straight
  chord from the routing point δ before the joint (on link j−1) to the one δ after it (on link j), δ =
  ``routing_gap``·h/2; ``routing_gap = 1`` puts the routing points on disks at the link midpoints. The chord
  of a joint bent by θ toward the tendon is 2δ cos θ/2 − 2d sin θ/2: the tendon moment τ (d cos θ/2 + δ sin θ/2).
* the Shape nodes are the link midpoints s = 0, h, …, L (base and tip included), tangents the link axes.

Statics: the generalised forces balance,

    c(q) = ( K q + g(q) + Σ_i τ_i ∂l_i/∂q − J_tipᵀ F − J_ωᵀ M ) / L = 0            (N)

with g the generalised gravity of ``pinocchio.computeGeneralizedGravity``, l_i the tendon path lengths (virtual
work: a tendon under tension τ_i does work −τ_i δl_i) and J_tip the tip frame Jacobian of
``pinocchio.getFrameJacobian`` (LOCAL_WORLD_ALIGNED, after ``computeJointJacobians``).

Derivatives are analytic: point Jacobians from pinocchio's joint Jacobians (J_p = a_k × (p − o_k) for the
joints below the point), the derivative of the gravity term from ``computeGeneralizedGravityDerivatives``,
and the derivative of Jᵀf for world-fixed point forces f from the chain's second-order kinematics,
∂²p/∂q_j∂q_k = a_j × (a_k × (p − o_k)) for j ≤ k, plus the change of the tendon directions (I − uuᵀ)/|segment|.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin

from .robot import TendonRobot
from .validation import as_count, as_flag, as_number

DEFAULT_JOINTS = 10
MAX_JOINTS = 100    # memory and time of one statics evaluation grow as n^3 (dense (n m, 3, nv) Jacobians)


def joints_cost(n: int) -> str:
    """Memory and time of a PRB solve with n joints (measured: 80 joints ~0.9 GB and ~1 s on 2 cores)."""
    return (f"about {1.7e-6 * n ** 3:.1f} GB of memory and {2e-6 * n ** 3:.0f} s per solve (grows as n^3; "
            f"the default is {DEFAULT_JOINTS})")
DEFAULT_ROUTING_GAP = 0.2   # routing points δ = gap·h/2 from each joint (1.0: on disks at the link midpoints)
_E3 = np.array([0.0, 0.0, 1.0])


@dataclass
class ChainKinematics:
    """The chain at joint angles q: disk nodes, frames and their Jacobians (world frame B, SI units).

    ``positions`` (n+1, 3) disk centres at s = 0, h, …, L; ``rotations`` (n+1, 3, 3) link frames;
    ``tangents`` (n+1, 3) link axes; ``joints`` (n, 3) joint centres; ``axes`` (3, nv) joint axes;
    ``node_jac`` / ``tangent_jac`` (n+1, 3, nv); ``tip_jac`` (3, nv) linear tip Jacobian; ``routing``
    (2, n, m, 3) the tendon routing points just before (on link j−1) and after (on link j) each joint, and
    ``routing_jac`` (2, n, m, 3, nv) their Jacobians.
    """

    q: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    tangents: np.ndarray
    joints: np.ndarray
    axes: np.ndarray
    node_jac: np.ndarray
    tangent_jac: np.ndarray
    tip_jac: np.ndarray
    routing: np.ndarray
    routing_jac: np.ndarray


@dataclass
class Statics:
    """Equilibrium residual c (nv,) N, its derivatives dc/dq (nv, nv) and dc/dF (nv, 3), and the kinematics."""

    c: np.ndarray
    dc_dq: np.ndarray | None
    dc_dF: np.ndarray
    kin: ChainKinematics


def _cylinder_inertia(mass: float, radius: float, length: float) -> pin.Inertia:
    """Spatial inertia of a solid cylinder along z from z = 0 to z = length (kg, m)."""
    ixx = mass * (3.0 * radius**2 + length**2) / 12.0
    izz = 0.5 * mass * radius**2
    return pin.Inertia(mass, np.array([0.0, 0.0, 0.5 * length]), np.diag([ixx, ixx, izz]))


def _cross_columns(p: np.ndarray, A: np.ndarray) -> np.ndarray:
    """p_n × a_k for points p (N, 3) and column vectors A (3, nv): (N, 3, nv)."""
    px, py, pz = (p[:, i, None] for i in range(3))
    ax, ay, az = A
    return np.stack([py * az - pz * ay, pz * ax - px * az, px * ay - py * ax], axis=1)


def _sum_cross(J: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Σ_n J_n[:, k] × f_n for Jacobians J (N, 3, nv) and forces f (N, 3): (3, nv)."""
    return np.stack([f[:, 2] @ J[:, 1] - f[:, 1] @ J[:, 2],
                     f[:, 0] @ J[:, 2] - f[:, 2] @ J[:, 0],
                     f[:, 1] @ J[:, 0] - f[:, 0] @ J[:, 1]])


def _symmetric_upper(M: np.ndarray) -> np.ndarray:
    """The symmetric matrix whose upper triangle (diagonal included) is that of M."""
    U = np.triu(M)
    return U + np.triu(M, 1).T


class PRBChain:
    """The PRB model of one robot: a pinocchio chain of ``n_joints`` spring joints (immutable after construction).

    Example
    -------
    >>> chain = PRBChain(TendonRobot(), n_joints=8)
    >>> chain.nv, chain.model.nq
    (24, 24)
    >>> bool(np.allclose(chain.kinematics(np.zeros(24)).positions[-1], (0, 0, 0.15)))
    True
    """

    def __init__(self, robot: TendonRobot, n_joints: int = DEFAULT_JOINTS, torsion: bool = True,
                 routing_gap: float = DEFAULT_ROUTING_GAP):
        if not isinstance(robot, TendonRobot):
            raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
        n_joints = as_count("n_joints", n_joints, 1, MAX_JOINTS, joints_cost)
        self.robot = robot
        self.n_joints = int(n_joints)
        self.torsion = as_flag("torsion", torsion)
        self.dofs = 3 if self.torsion else 2
        self.nv = self.n_joints * self.dofs
        self.h = robot.length / self.n_joints
        gap = as_number("routing_gap", routing_gap)
        if not 0.0 < gap <= 1.0:
            raise ValueError(f"routing_gap must lie in (0, 1] (fraction of half a link), got {routing_gap!r}")
        self.routing_gap = 0.5 * gap * self.h                          # δ (m)
        self.s_nodes = np.linspace(0.0, robot.length, self.n_joints + 1)
        self.offsets = robot.tendon_offsets
        per_joint = [robot.EI / self.h, robot.EI / self.h] + ([robot.GJ / self.h] if self.torsion else [])
        self.stiffness = np.tile(per_joint, self.n_joints)
        self.model, self.body_joints, self.tip_frame = self._build()
        self.data = self.model.createData()
        self.has_gravity = bool(robot.density > 0.0 and np.any(np.asarray(robot.gravity) != 0.0))
        # node j (j = 0…n) moves with the dofs of joints 1…j, i.e. the first j·dofs coordinates
        self.node_mask = (np.arange(self.nv)[None, :] < (self.dofs * np.arange(self.n_joints + 1))[:, None])

    # --- model construction -----------------------------------------------------------------------------
    def _build(self):
        robot, h, n = self.robot, self.h, self.n_joints
        model = pin.Model()
        model.name = "prbm"
        kinds = [pin.JointModelRX, pin.JointModelRY] + ([pin.JointModelRZ] if self.torsion else [])
        parent, body_joints = 0, []
        for j in range(1, n + 1):
            placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.5 * h if j == 1 else h]))
            for axis, kind in zip("xyz", kinds):
                parent = model.addJoint(parent, kind(), placement, f"joint{j}_{axis}")
                placement = pin.SE3.Identity()
            length = h if j < n else 0.5 * h
            mass = robot.density * robot.area * length
            model.appendBodyToJoint(parent, _cylinder_inertia(mass, robot.radius, length), pin.SE3.Identity())
            body_joints.append(parent)
        tip = model.addFrame(pin.Frame("tip", body_joints[-1], pin.SE3(np.eye(3), 0.5 * h * _E3),
                                       pin.FrameType.OP_FRAME))
        model.gravity = pin.Motion(np.concatenate([np.asarray(robot.gravity, float), np.zeros(3)]))
        return model, body_joints, tip

    # --- kinematics -------------------------------------------------------------------------------------
    def kinematics(self, q) -> ChainKinematics:
        """Disk nodes, frames, tendon routing points and their Jacobians at joint angles q (nv,) rad."""
        q = np.asarray(q, dtype=float)
        model, data, n = self.model, self.data, self.n_joints
        pin.computeJointJacobians(model, data, q)          # runs the forward kinematics too
        J = np.array(data.J)                               # (6, nv), WORLD: columns (o_k × a_k, a_k)
        V, A = J[:3], J[3:]
        R = np.empty((n + 1, 3, 3))
        o = np.zeros((n + 1, 3))
        R[0] = np.eye(3)
        for j, jid in enumerate(self.body_joints, start=1):
            M = data.oMi[jid]
            R[j], o[j] = M.rotation, M.translation
        tangents = R[:, :, 2].copy()
        positions = o + 0.5 * self.h * tangents
        positions[0] = 0.0
        node_jac = self._point_jacobians(V, A, positions, np.arange(n + 1))
        tangent_jac = -_cross_columns(tangents, A) * self.node_mask[:, None]
        tip_jac = np.array(pin.getFrameJacobian(model, data, self.tip_frame, pin.LOCAL_WORLD_ALIGNED))[:3]
        m, gap = self.offsets.shape[0], self.routing_gap
        routing = np.empty((2, n, m, 3))
        routing_jac = np.empty((2, n, m, 3, self.nv))
        for side, links, sign in ((0, np.arange(n), -1.0), (1, np.arange(1, n + 1), 1.0)):
            pts = (o[1:, None, :] + sign * gap * tangents[links][:, None, :]
                   + np.einsum("jab,ib->jia", R[links], self.offsets))
            routing[side] = pts
            routing_jac[side] = self._point_jacobians(V, A, pts.reshape(-1, 3),
                                                      np.repeat(links, m)).reshape(n, m, 3, self.nv)
        return ChainKinematics(q=q.copy(), positions=positions, rotations=R, tangents=tangents, joints=o[1:].copy(),
                               axes=A, node_jac=node_jac, tangent_jac=tangent_jac, tip_jac=tip_jac,
                               routing=routing, routing_jac=routing_jac)

    def _point_jacobians(self, V, A, points, bodies):
        """Linear Jacobians (N, 3, nv) of points (N, 3) m fixed to links ``bodies`` (N,), from WORLD Jacobians."""
        Jp = V[None, :, :] - _cross_columns(points, A)                         # o_k × a_k + a_k × p
        return Jp * self.node_mask[bodies][:, None, :]

    # --- tendons ----------------------------------------------------------------------------------------
    # Along a link the tendon runs parallel to the axis (constant length); only the chord across each joint,
    # from the routing point δ before it (on link j-1) to the one δ after it (on link j), changes with q.
    def tendon_lengths(self, kin: ChainKinematics) -> np.ndarray:
        """Path lengths (m) of the tendons from the base to the tip, (m,)."""
        chords = np.linalg.norm(kin.routing[1] - kin.routing[0], axis=2).sum(axis=0)
        return self.robot.length - 2.0 * self.routing_gap * self.n_joints + chords

    def tendon_length_gradient(self, kin: ChainKinematics) -> np.ndarray:
        """∂l_i/∂q (m, nv) m/rad: the virtual-work map of the tendon tensions onto the joints."""
        u, _ = self._chord_directions(kin)
        return np.einsum("jia,jiak->ik", u, kin.routing_jac[1] - kin.routing_jac[0])

    @staticmethod
    def _chord_directions(kin: ChainKinematics):
        """Unit chord directions (n, m, 3) from the point before each joint to the point after it, and lengths."""
        chord = kin.routing[1] - kin.routing[0]
        ell = np.linalg.norm(chord, axis=2)
        return chord / ell[:, :, None], ell

    # --- statics ----------------------------------------------------------------------------------------
    def statics(self, q, tensions, force, moment=None, derivatives: bool = True) -> Statics:
        """Equilibrium residual (N) at joint angles q (nv,) rad for tensions (m,) N, tip force (3,) N, moment (3,) N m.

        ``derivatives`` False skips dc/dq (residual-only evaluations inside the line search).
        """
        L = self.robot.length
        q = np.asarray(q, dtype=float)
        tau = np.asarray(tensions, dtype=float)
        F = np.asarray(force, dtype=float)
        M = np.zeros(3) if moment is None else np.asarray(moment, dtype=float)
        if self.has_gravity:
            g = np.array(pin.computeGeneralizedGravity(self.model, self.data, q))
            dg = np.array(pin.computeGeneralizedGravityDerivatives(self.model, self.data, q)) if derivatives else None
        else:
            g, dg = np.zeros(self.nv), np.zeros((self.nv, self.nv))
        kin = self.kinematics(q)                                        # last: the gravity calls reuse data
        u, ell = self._chord_directions(kin)
        f = tau[None, :, None] * u                                      # pull on the point before the joint
        f = np.stack([f, -f])                                          # (2, n, m, 3): and on the one after it
        Jr = kin.routing_jac
        Jflat = Jr.reshape(-1, 3, self.nv)
        fflat = f.reshape(-1, 3)
        Q = fflat.ravel() @ Jflat.reshape(-1, self.nv) + kin.tip_jac.T @ F + kin.axes.T @ M
        c = (self.stiffness * q + g - Q) / L
        dc_dF = -kin.tip_jac.T / L
        if not derivatives:
            return Statics(c=c, dc_dq=None, dc_dF=dc_dF, kin=kin)
        A = kin.axes
        # d/dq of Σ J_pᵀ f_p at fixed world forces: symmetric, upper triangle (j <= k) a_j · (J_p[:, k] × f)
        S = _sum_cross(Jflat, fflat) + _sum_cross(kin.tip_jac[None], F[None])
        dQ = _symmetric_upper(A.T @ S)
        # chords turning: -τ Σ Dᵀ (I - u uᵀ) D / |chord|, D = J(point after) - J(point before)
        D = (Jr[1] - Jr[0]).reshape(-1, 3, self.nv)                     # (n m, 3, nv)
        w = (tau[None, :] / ell).ravel()
        uD = np.einsum("pa,pak->pk", u.reshape(-1, 3), D)
        Dw = D * w[:, None, None]
        dQ -= Dw.reshape(-1, self.nv).T @ D.reshape(-1, self.nv) - (uD * w[:, None]).T @ uD
        # the tip moment: ∂(a_j · M)/∂q_k = M · (a_k × a_j) for k < j
        if np.any(M != 0.0):
            dQ += np.tril(A.T @ np.cross(M[:, None], A, axis=0), -1)
        dc_dq = (np.diag(self.stiffness) + dg - dQ) / L
        return Statics(c=c, dc_dq=dc_dq, dc_dF=dc_dF, kin=kin)

    # --- helpers ----------------------------------------------------------------------------------------
    def potential(self, q, tensions, force) -> float:
        """Total potential energy (J) at q: springs + Σ τ_i l_i − F·p_tip + weight (its gradient is L·c)."""
        q = np.asarray(q, dtype=float)
        kin = self.kinematics(q)
        energy = 0.5 * float(q @ (self.stiffness * q))
        energy += float(np.asarray(tensions, float) @ self.tendon_lengths(kin))
        energy -= float(np.asarray(force, float) @ kin.positions[-1])
        if self.has_gravity:
            energy += float(pin.computePotentialEnergy(self.model, self.data, q))
        return energy

    def angles_from_rotations(self, rotations: np.ndarray) -> np.ndarray:
        """Joint angles q (nv,) rad whose link frames are ``rotations`` (n+1, 3, 3) (inverse of the kinematics)."""
        R = np.asarray(rotations, dtype=float)
        rel = np.einsum("jba,jbc->jac", R[:-1], R[1:])                  # R_{j-1}ᵀ R_j = Rx(a) Ry(b) Rz(c)
        a = np.arctan2(-rel[:, 1, 2], rel[:, 2, 2])
        b = np.arctan2(rel[:, 0, 2], np.hypot(rel[:, 1, 2], rel[:, 2, 2]))
        if not self.torsion:
            return np.stack([a, b], axis=1).ravel()
        c = np.arctan2(-rel[:, 0, 1], rel[:, 0, 0])
        return np.stack([a, b, c], axis=1).ravel()


@lru_cache(maxsize=32)
def prb_chain(robot: TendonRobot, n_joints: int = DEFAULT_JOINTS, torsion: bool = True,
              routing_gap: float = DEFAULT_ROUTING_GAP) -> PRBChain:
    """The cached :class:`PRBChain` of ``robot`` with ``n_joints`` joints (with or without torsion DOF)."""
    return PRBChain(robot, n_joints, torsion, routing_gap)
