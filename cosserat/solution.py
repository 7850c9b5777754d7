"""Result types: the equilibrium shape of a rod and a tip-force estimate."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def hermite(s_nodes: np.ndarray, positions: np.ndarray, tangents: np.ndarray, s: np.ndarray):
    """Cubic Hermite interpolation of a centreline.

    Takes node arc lengths (K,), node positions (K, 3) m, node tangents dp/ds (K, 3) and query arc lengths
    (Q,) m; returns (points (Q, 3), dp/ds (Q, 3), segment index (Q,), Hermite weights (Q, 4), their s-
    derivatives (Q, 4)). The weights multiply (p_k, h t_k, p_k+1, h t_k+1) of the segment.
    """
    s = np.clip(np.asarray(s, dtype=float), s_nodes[0], s_nodes[-1])
    k = np.clip(np.searchsorted(s_nodes, s, side="right") - 1, 0, len(s_nodes) - 2)
    h = s_nodes[k + 1] - s_nodes[k]
    t = (s - s_nodes[k]) / h
    t2, t3 = t * t, t * t * t
    w = np.stack([2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2], axis=1)
    dw = np.stack([6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t], axis=1) / h[:, None]
    hh = h[:, None]
    pts = (w[:, 0:1] * positions[k] + w[:, 1:2] * hh * tangents[k]
           + w[:, 2:3] * positions[k + 1] + w[:, 3:4] * hh * tangents[k + 1])
    der = (dw[:, 0:1] * positions[k] + dw[:, 1:2] * hh * tangents[k]
           + dw[:, 2:3] * positions[k + 1] + dw[:, 3:4] * hh * tangents[k + 1])
    return pts, der, k, w, dw


@dataclass(frozen=True)
class Shape:
    """An equilibrium configuration: centreline, frames and strains at K reference arc lengths (SI).

    ``converged`` is False when the boundary-value problem was not solved to tolerance; ``message`` says why.
    ``base_loads`` (6,) are the shooting unknowns (n(0) in N, m(0)/L in N), reusable as a warm start.
    """

    s: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    tangents: np.ndarray
    strains: np.ndarray | None = None
    base_loads: np.ndarray | None = None
    tensions: np.ndarray | None = None
    tip_force: np.ndarray | None = None
    tip_moment: np.ndarray | None = None
    converged: bool = True
    message: str = ""
    iterations: int = 0
    residual_norm: float = 0.0
    model: str = "cosserat"
    state: np.ndarray | None = None   # a reduced model's generalised coordinates (PCC curvatures, PRB joints)

    def at(self, s) -> np.ndarray:
        """Centreline points (len(s), 3) m at reference arc lengths ``s`` (m), by cubic Hermite interpolation."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if not np.all(np.isfinite(s)):
            raise ValueError("s must be finite")
        lo, hi = self.s[0], self.s[-1]
        if np.any(s < lo - 1e-12) or np.any(s > hi + 1e-12):
            raise ValueError(f"s must lie in [{lo}, {hi}] m, got range [{s.min()}, {s.max()}]")
        return hermite(self.s, self.positions, self.tangents, s)[0]

    @property
    def tip_position(self) -> np.ndarray:
        """Tip centre (3,) m in the base frame."""
        return self.positions[-1].copy()

    @property
    def tip_rotation(self) -> np.ndarray:
        """Tip body frame (3, 3) in the base frame."""
        return self.rotations[-1].copy()

    @property
    def length(self) -> float:
        """Reference length (m)."""
        return float(self.s[-1])


@dataclass(frozen=True)
class ForceEstimate:
    """A tip-force estimate from an observed centreline (SI units).

    ``force`` (3,) N in B is the posterior mean, ``covariance`` (3, 3) N² the posterior covariance under the
    estimator's statistical model (noise model, priors, contact hypotheses; see cosserat.estimation), ``std``
    its per-axis square roots; ``residual`` the RMS point-to-curve distance (m) of the most probable
    hypothesis, whose fitted ``shape`` and ``tensions`` (n,) N are reported. ``converged`` False means the
    force must not be trusted (``message`` says why). With a plate, ``contact_probability`` is the posterior
    probability that the tip touches it (NaN without a plate), ``contact_log_odds`` the posterior log-odds of
    contact before the decision temperature divided them (NaN without a plate or a converged pair of
    hypotheses); ``hypotheses`` holds every fitted hypothesis (each reusable as the next frame's warm start).
    """

    force: np.ndarray
    converged: bool
    residual: float
    shape: Shape
    covariance: np.ndarray
    message: str = ""
    iterations: int = 0
    n_points: int = 0
    contact_probability: float = float("nan")
    hypotheses: tuple = ()
    tensions: np.ndarray | None = None
    contact_log_odds: float = float("nan")

    @property
    def std(self) -> np.ndarray:
        """Per-axis standard deviation (3,) N of the force estimate."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
