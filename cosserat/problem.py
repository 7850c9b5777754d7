"""What every shooting problem offers, on either backend: the argument blocks and the Jacobian callables.

A shooting problem of one robot at ``n_steps`` RK4 steps has ``robot``, ``n_steps``, the node arc lengths
``s`` (K,) m and three callables of the blocks (x, τ, F, M): ``evaluate``, ``residual_jacobian`` and
``jacobian(wrt)``. :class:`cosserat.shooting.ShootingProblem` builds them on CasADi's VM,
:class:`cosserat.compiled.CompiledShootingProblem` on the compiled library.
"""
from __future__ import annotations

import numpy as np

from .robot import TendonRobot

BLOCKS = ("x", "tensions", "force", "moment")


class ShootingProblemBase:
    """The shared part of a shooting problem: validated robot and steps, node arc lengths, Jacobian cache."""

    def __init__(self, robot: TendonRobot, n_steps: int):
        if not isinstance(robot, TendonRobot):
            raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
        if int(n_steps) < 2:
            raise ValueError(f"n_steps must be >= 2, got {n_steps!r}")
        self.robot = robot
        self.n_steps = int(n_steps)
        self.s = np.linspace(0.0, robot.length, self.n_steps + 1)
        self._jacobians: dict = {}

    def jacobian(self, wrt: tuple):
        """Callable (x, τ, F, M) -> (r, dr/dz, P, dP/dz, T, dT/dz) with z the blocks ``wrt`` stacked.

        P and T are flattened column-major (node-major: [p_0; p_1; …]), so their Jacobians have 3K rows.
        Built on first use for each order of the blocks, then cached.
        """
        wrt = tuple(wrt)
        if wrt not in self._jacobians:
            unknown = [b for b in wrt if b not in BLOCKS]
            if unknown:
                raise ValueError(f"unknown Jacobian block(s) {unknown}; choose from {BLOCKS}")
            self._jacobians[wrt] = self._build_jacobian(wrt)
        return self._jacobians[wrt]

    def _build_jacobian(self, wrt: tuple):  # pragma: no cover - each backend builds its own
        raise NotImplementedError
