"""The Cosserat rod: kinematics, constitutive law and equilibrium ODE, as CasADi expressions, written once.

State along the reference arc length s: y = (p, R, v, u) with p the centreline (m, base frame B), R the
body frame (row-major 9 entries), v and u the body-frame shear/extension and bending/torsion strains.

    p' = R v,   R' = R û,   J(w) w' = [ -u × n_b - Rᵀ f ;  -u × m_b - v × n_b - Rᵀ l ]

where (n_b, m_b) are the composite (rod + tendons) section loads (:func:`section_loads`: the material law
:func:`elastic_loads` plus :func:`cosserat.tendons.tendon_loads`), J = ∂(n_b, m_b)/∂(v, u) their strain
Jacobian (by automatic differentiation), f = ρ A g the distributed weight (N/m, B) and l = 0. The
composite loads in B, n = R n_b and m = R m_b, satisfy the classical balance n' + f = 0, m' + p' × n = 0,
and at the tip n(L) = F, m(L) = M (the tendons end there).

Every function takes a :class:`RodParameters` view of the robot's constants: numbers
(:meth:`RodParameters.of`, what the VM backend of :mod:`cosserat.shooting` bakes into its graph) or CasADi
symbols (what :mod:`cosserat.codegen` compiles into one library for every robot). Both backends are
built from these same expressions, so a change here reaches both, and the compiled library's cache key
(a hash of the generated expressions) changes with it.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .robot import TendonRobot
from .tendons import ldl_factor, ldl_solve, skew, spd_solve, tendon_loads

STATE_SIZE = 18                 # p (3), R (9, row-major), v (3), u (3)
STRAIN_ITERATIONS = 4           # Newton steps of the base strain recovery after the first (see strain_guess)
E3 = ca.DM([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class RodParameters:
    """The constants of the rod law, as numbers or CasADi symbols (SI units).

    ``kse`` diag(Kse) (3,) N, ``kbt`` diag(Kbt) (3,) N m², ``weight`` ρ A g (3,) N/m in B, ``length`` L (m),
    ``offsets`` the tendon offsets r_i, one 3-vector (m) per tendon.
    """

    kse: object
    kbt: object
    weight: object
    length: object
    offsets: tuple

    @classmethod
    def of(cls, robot: TendonRobot) -> "RodParameters":
        """The numeric view (CasADi DM) of a TendonRobot's constants."""
        if not isinstance(robot, TendonRobot):
            raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
        return cls(kse=ca.DM(robot.Kse.diagonal()), kbt=ca.DM(robot.Kbt.diagonal()),
                   weight=ca.DM(robot.weight_per_length), length=float(robot.length),
                   offsets=tuple(ca.DM(r) for r in robot.tendon_offsets))


def unpack(y):
    """Split a state (18,) into p (3,), R (3, 3), v (3,), u (3,)."""
    p = y[0:3]
    R = ca.reshape(y[3:12], 3, 3).T  # stored row-major
    return p, R, y[12:15], y[15:18]


def pack(p, R, v, u):
    """Join p, R, v, u into a state (18,)."""
    return ca.vertcat(p, ca.reshape(R.T, 9, 1), v, u)


# --- the constitutive law ---------------------------------------------------------------------------------
def elastic_loads(params: RodParameters, v, u):
    """The material law: the rod's own body-frame section force Kse (v - e3) (3,) N and moment Kbt u (3,) N m."""
    return params.kse * (v - E3), params.kbt * u


def section_loads(params: RodParameters, v, u, tensions):
    """Composite (rod + tendons) body-frame section force n_b (3,) N and moment m_b (3,) N m at strains v, u."""
    n_rod, m_rod = elastic_loads(params, v, u)
    n_t, m_t = tendon_loads(params.offsets, v, u, tensions)
    return n_rod + n_t, m_rod + m_t


def section_jacobian(params: RodParameters, v, u, tensions):
    """(n_b (3,) N, m_b (3,) N m, J (6, 6)): the section loads and J = ∂(n_b, m_b)/∂(v, u), by CasADi's AD.

    The loads are differentiated on fresh strain symbols (reverse mode: the smallest graph) and then
    evaluated at v, u, so that v and u may be any expressions.
    """
    w = ca.SX.sym("w", 6)
    loads = ca.vertcat(*section_loads(params, w[0:3], w[3:6], tensions))
    J = ca.jtimes(loads, w, ca.SX.eye(6), True).T
    loads, J = ca.substitute([loads, J], [w], [ca.SX(ca.vertcat(v, u))])
    return loads[0:3], loads[3:6], J


def _stiffness_times(params: RodParameters, v, u, tensions, z):
    """J(v, u) z (6,) for a direction z (6,) of the strains: the forward derivative of the loads."""
    w = ca.SX.sym("w", 6)
    loads = ca.vertcat(*section_loads(params, w[0:3], w[3:6], tensions))
    return ca.substitute(ca.jtimes(loads, w, z), w, ca.SX(ca.vertcat(v, u)))


# --- the equilibrium ODE ------------------------------------------------------------------------------------
def balance(params: RodParameters, R, v, u, n_b, m_b):
    """Right-hand side b (6,) of J w' = b: (-u × n_b - Rᵀ f, -u × m_b - v × n_b) with f the weight (N/m)."""
    return ca.vertcat(-ca.cross(u, n_b) - R.T @ params.weight, -ca.cross(u, m_b) - ca.cross(v, n_b))


def derivative(params: RodParameters, y, tensions):
    """Right-hand side y' (18,) of the equilibrium ODE for state y (18,) and tensions (n,) N."""
    _, R, v, u = unpack(y)
    n_b, m_b, J = section_jacobian(params, v, u, tensions)
    w_s = spd_solve(J, balance(params, R, v, u, n_b, m_b))
    return pack(R @ v, R @ skew(u), w_s[0:3], w_s[3:6])


def derivative_sensitivity(params: RodParameters, y, tensions, S, dtensions=None):
    """(y' (18,), y'_y S + y'_τ dτ (18, m)) for state directions S (18, m), tension directions dτ (n, m) or None.

    ``y`` and ``tensions`` must be CasADi symbols. The strain rates solve J w_s = b; their derivative is taken
    implicitly, δw_s = J⁻¹ (δb - δJ w_s), reusing one LDLᵀ factorisation of J for every direction (about
    half the operations of differentiating through the factorisation); δb and δJ w_s come from CasADi's AD
    of the same expressions as :func:`derivative`.
    """
    _, R, v, u = unpack(y)
    n_b, m_b, J = section_jacobian(params, v, u, tensions)
    L, d = ldl_factor(J)
    w_s = ldl_solve(L, d, balance(params, R, v, u, n_b, m_b))
    f = pack(R @ v, R @ skew(u), w_s[0:3], w_s[3:6])
    z = ca.SX.sym("z", 6)                   # w_s held fixed while J and b vary
    g = ca.vertcat(f[0:12], _stiffness_times(params, v, u, tensions, z) - balance(params, R, v, u, n_b, m_b))
    if dtensions is None:
        dg = ca.jtimes(g, y, S)
    else:
        dg = ca.jtimes(g, ca.vertcat(y, tensions), ca.vertcat(S, dtensions))
    dg = ca.substitute(dg, z, w_s)
    cols = [ca.vertcat(dg[0:12, j], ldl_solve(L, d, -dg[12:18, j])) for j in range(S.shape[1])]
    return f, ca.horzcat(*cols)


def tip_residual(params: RodParameters, y, tensions, F, M):
    """Tip balance (n(L) - F, (m(L) - M)/L) (6,) N of the state y (18,) at the tip under tip force F and moment M."""
    _, R, v, u = unpack(y)
    n_b, m_b = section_loads(params, v, u, tensions)
    return ca.vertcat(R @ n_b - F, (R @ m_b - M) / params.length)


# --- base strains from base loads --------------------------------------------------------------------------
def strain_newton(params: RodParameters, v, u, n_b, m_b, tensions):
    """One Newton step (v, u) of the strains towards the section loads n_b (N), m_b (N m)."""
    nb, mb, J = section_jacobian(params, v, u, tensions)
    step = spd_solve(J, ca.vertcat(nb - n_b, mb - m_b))
    return v - step[0:3], u - step[3:6]


def strain_guess(params: RodParameters, n_b, m_b, tensions):
    """First estimate (v, u) of the strains carrying n_b (N), m_b (N m): a Newton step from the straight rod."""
    return strain_newton(params, ca.SX(E3), ca.SX.zeros(3), n_b, m_b, tensions)


def load_mismatch(params: RodParameters, v, u, n_b, m_b, tensions):
    """Section loads at strains v, u minus the wanted n_b (N), m_b (N m), as (N, N m / L) (6,)."""
    nb, mb = section_loads(params, v, u, tensions)
    return ca.vertcat(nb - n_b, (mb - m_b) / params.length)


def strains_from_loads(params: RodParameters, n_b, m_b, tensions, iterations: int = STRAIN_ITERATIONS):
    """Body strains (v, u) whose composite section loads equal (n_b, m_b); Newton from the straight rod.

    Returns (v, u, mismatch) with mismatch the remaining load error (N, N m / L), for convergence checks.
    """
    v, u = strain_guess(params, n_b, m_b, tensions)
    for _ in range(iterations):
        v, u = strain_newton(params, v, u, n_b, m_b, tensions)
    return v, u, load_mismatch(params, v, u, n_b, m_b, tensions)
