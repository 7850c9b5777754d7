"""Single shooting for the tendon-rod boundary-value problem, built once per robot into casadi.Functions.

Unknowns x = (n(0), m(0)/L) (N): the composite base loads. Given tensions τ (N), tip force F (N) and tip
moment M (N m), RK4 integration over ``n_steps`` equal steps yields the tip residual

    r(x; τ, F, M) = ( n(L) - F ,  (m(L) - M) / L )   (N)

which is zero at equilibrium. The functions are symbolic (SX), built once per (robot, n_steps) and kept in
an LRU cache; Jacobians with respect to any subset of (x, τ, F, M) are generated on first use.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca

from . import rod
from .problem import BLOCKS, ShootingProblemBase
from .robot import TendonRobot
from .validation import as_count

DEFAULT_STEPS = 20
MAX_STEPS = 200     # RK4 steps: the VM's unrolled graph costs ~0.05 s and ~3.5 MB per step to build


def steps_cost(n: int) -> str:
    """What building the shooting problem at n RK4 steps takes on CasADi's VM (measured, 2 cores)."""
    return f"about {0.05 * n:.0f} s and {3.5 * n / 1000:.1f} GB to build on CasADi's VM (default {DEFAULT_STEPS})"


class ShootingProblem(ShootingProblemBase):
    """The shooting problem of one robot at one discretisation on CasADi's VM (immutable after construction).

    One SX graph unrolls all RK4 steps of :mod:`cosserat.rod`'s expressions with the robot's constants as
    numbers; ``evaluate``, ``residual_jacobian`` and ``jacobian(wrt)`` are casadi.Functions.
    """

    backend = "vm"

    def __init__(self, robot: TendonRobot, n_steps: int = DEFAULT_STEPS):
        super().__init__(robot, n_steps)
        n = robot.n_tendons
        self.params = rod.RodParameters.of(robot)
        self._sym = {
            "x": ca.SX.sym("x", 6), "tensions": ca.SX.sym("tau", n),
            "force": ca.SX.sym("F", 3), "moment": ca.SX.sym("M", 3),
        }
        self._outputs = self._build()
        args = [self._sym[b] for b in BLOCKS]
        o = self._outputs
        self.evaluate = ca.Function(
            "rod_eval", args, [o["r"], o["gap"], o["P"], o["T"], o["R"], o["W"]],
            list(BLOCKS), ["r", "gap", "P", "T", "R", "W"])
        self.residual_jacobian = ca.Function(
            "rod_residual_jac", args, [o["r"], _forward_jacobian(o["r"], self._sym["x"])],
            list(BLOCKS), ["r", "dr_dx"])

    # --- graph construction ---------------------------------------------------------------------------
    def _build(self) -> dict:
        params, sym = self.params, self._sym
        L, h = self.robot.length, self.robot.length / self.n_steps
        x, tau, F, M = sym["x"], sym["tensions"], sym["force"], sym["moment"]
        v0, u0, gap = rod.strains_from_loads(params, x[0:3], x[3:6] * L, tau)
        y = rod.pack(ca.DM.zeros(3), ca.DM.eye(3), v0, u0)
        f = lambda y_: rod.derivative(params, y_, tau)  # noqa: E731
        states = [y]
        for _ in range(self.n_steps):
            k1 = f(y)
            k2 = f(y + 0.5 * h * k1)
            k3 = f(y + 0.5 * h * k2)
            k4 = f(y + h * k3)
            y = y + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            states.append(y)
        P, T, Rs, W = [], [], [], []
        for yk in states:
            p, R, v, u = rod.unpack(yk)
            P.append(p)
            T.append(R @ v)
            Rs.append(yk[3:12])
            W.append(ca.vertcat(v, u))
        r = rod.tip_residual(params, y, tau, F, M)
        return {"r": r, "gap": gap, "P": ca.horzcat(*P), "T": ca.horzcat(*T),
                "R": ca.horzcat(*Rs), "W": ca.horzcat(*W)}

    def _build_jacobian(self, wrt: tuple) -> ca.Function:
        """casadi.Function (x, τ, F, M) -> (r, dr/dz, P, dP/dz, T, dT/dz) with z the blocks ``wrt`` stacked."""
        z = ca.vertcat(*[self._sym[b] for b in wrt])
        o = self._outputs
        P, T = ca.vec(o["P"]), ca.vec(o["T"])
        J = _forward_jacobian(ca.vertcat(o["r"], P, T), z)  # one pass shares the common subgraph
        nP = P.shape[0]
        return ca.Function("rod_jac_" + "_".join(wrt), [self._sym[b] for b in BLOCKS],
                           [o["r"], J[0:6, :], P, J[6:6 + nP, :], T, J[6 + nP:, :]])


def _forward_jacobian(expr, z):
    """Dense Jacobian by forward-mode AD, one seed per unknown (a few unknowns, many outputs)."""
    return ca.jtimes(expr, z, ca.DM.eye(z.shape[0]))


@lru_cache(maxsize=32)
def shooting_problem(robot: TendonRobot, n_steps: int = DEFAULT_STEPS) -> ShootingProblem:
    """The cached shooting problem of ``robot`` at ``n_steps`` RK4 steps, on the backend that
    ``SOFTFORCE_BACKEND`` selects (auto | compiled | vm, see :mod:`cosserat.compiled`): the same three
    callables with the same results, compiled C or the :class:`ShootingProblem` on CasADi's VM."""
    # imported on first use: `python -m cosserat.compiled` (the Makefile's build step) runs that module as a
    # script, which must not be imported already by `import cosserat`
    from .compiled import compiled_problem

    n_steps = as_count("n_steps", n_steps, 2, MAX_STEPS, steps_cost)
    fast = compiled_problem(robot, n_steps)
    if fast is not None:
        return fast
    return ShootingProblem(robot, n_steps)
