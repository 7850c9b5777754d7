"""Damped least squares: the Levenberg–Marquardt step (:func:`damped_step`, shared by every damped fit of
the project: the rod solves here, the end-face fit of :mod:`shape.tip`) and the solver of the rod models'
small nonlinear systems (:func:`levenberg_marquardt`).

Undamped Gauss–Newton from a cold start diverges on some rod problems, so every step is
damped: Levenberg–Marquardt with Nielsen's update of the damping, and a step is only taken if it lowers
the residual.

Near a known solution (the estimator's predicted equilibrium after a small parameter step) a Jacobian from a
nearby point is good enough: ``chord_jacobian`` makes the solver first take simplified-Newton (chord) steps
with that fixed matrix, each a residual evaluation only, and fall back to the damped solver as soon as one
fails to contract the residual.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass
class SolveReport:
    """Outcome of a nonlinear solve: solution, convergence flag, reason, iterations, final residual norm."""

    x: np.ndarray
    converged: bool
    message: str
    iterations: int
    residual_norm: float


def damped_step(H, g, lam, scale=None, jitter: float = 0.0) -> np.ndarray:
    """The Levenberg–Marquardt step d solving (H + λ diag(scale) + jitter I) d = g (subtract it from x).

    Takes the Gauss–Newton matrix H = JᵀWJ (..., n, n), the gradient g = JᵀWr (..., n) or (..., n, k) and the
    damping λ (a number, or one per leading index of H); batched over H's leading axes. ``scale`` (n,) is
    Levenberg's damping scale; None is Marquardt's, H's own diagonal: diag(H) (1 + λ). Raises
    numpy.linalg.LinAlgError for a singular damped matrix.
    """
    A = np.array(H, dtype=float)
    d = np.arange(A.shape[-1])
    lam = np.asarray(lam, dtype=float)
    if lam.ndim:
        lam = lam[..., None]
    if scale is None:
        A[..., d, d] *= 1.0 + lam
    else:
        A[..., d, d] += lam * np.asarray(scale, dtype=float)
    if jitter:
        A[..., d, d] += jitter
    return np.linalg.solve(A, g)


CHORD_STEPS = 4          # simplified-Newton steps with a given Jacobian before the damped solver
CHORD_CONTRACTION = 0.5  # each must shrink max|r| at least by this factor


def levenberg_marquardt(residual: Callable, jacobian: Callable, x0: np.ndarray, tol: float = 1e-9,
                        max_iterations: int = 60, step_tol: float = 1e-14,
                        chord_jacobian: np.ndarray | None = None) -> SolveReport:
    """Solve residual(x) = 0 (square or over-determined) from x0.

    ``residual(x) -> r (m,)``; ``jacobian(x) -> (r (m,), J (m, n))``. Converged when max|r| <= tol.
    ``chord_jacobian`` (m, n): dr/dx at a point near x0; chord steps with it come first (see the module).
    """
    x = np.array(x0, dtype=float)
    r = residual(x)
    if np.all(np.isfinite(r)) and np.max(np.abs(r)) <= tol:   # already balanced: no Jacobian needed
        return SolveReport(x, True, "converged", 0, float(np.max(np.abs(r))))
    if chord_jacobian is not None and np.all(np.isfinite(r)):
        x, r, done = _chord(residual, np.asarray(chord_jacobian, float), x, r, tol)
        if done:
            return SolveReport(x, True, "converged", 0, float(np.max(np.abs(r))))
    r, J = jacobian(x)
    if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
        return SolveReport(x, False, "residual or Jacobian not finite at the initial guess", 0, np.inf)
    lam, nu = 1e-9, 2.0
    cost = float(r @ r)
    for it in range(1, max_iterations + 1):
        if np.max(np.abs(r)) <= tol:
            return SolveReport(x, True, "converged", it - 1, float(np.max(np.abs(r))))
        A = J.T @ J
        g = J.T @ r
        scale = np.maximum(np.diag(A), 1e-12)
        while True:
            try:
                dx = -damped_step(A, g, lam, scale)
            except np.linalg.LinAlgError:
                lam, nu = lam * nu, nu * 2.0
                continue
            x_new = x + dx
            r_new = residual(x_new)
            cost_new = float(r_new @ r_new) if np.all(np.isfinite(r_new)) else np.inf
            predicted = cost - float(np.sum((r + J @ dx) ** 2))
            if cost_new < cost:
                rho = (cost - cost_new) / predicted if predicted > 0 else 1.0
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                lam, nu = max(lam, 1e-15), 2.0
                break
            lam, nu = lam * nu, nu * 2.0
            if lam > 1e12 or np.linalg.norm(dx) <= step_tol * (1.0 + np.linalg.norm(x)):
                return SolveReport(x, False, f"no descent step found (damping {lam:.1e}); max|r| = "
                                   f"{np.max(np.abs(r)):.3e}", it, float(np.max(np.abs(r))))
        x = x_new
        if np.max(np.abs(r_new)) <= tol:        # converged: no Jacobian needed at the solution
            return SolveReport(x, True, "converged", it, float(np.max(np.abs(r_new))))
        r, J = jacobian(x)
        cost = float(r @ r)
    ok = bool(np.max(np.abs(r)) <= tol)
    return SolveReport(x, ok, "converged" if ok else f"iteration limit {max_iterations} reached; "
                       f"max|r| = {np.max(np.abs(r)):.3e}", max_iterations, float(np.max(np.abs(r))))


def _chord(residual: Callable, J: np.ndarray, x: np.ndarray, r: np.ndarray, tol: float):
    """Chord steps x <- x - J⁺ r(x) while each contracts max|r| by CHORD_CONTRACTION; (x, r, converged)
    at the last accepted point (the start if none was)."""
    try:
        if J.shape[0] == J.shape[1]:
            Jp = np.linalg.inv(J)
        else:
            Jp = np.linalg.pinv(J)
    except np.linalg.LinAlgError:
        return x, r, False
    if not np.all(np.isfinite(Jp)):
        return x, r, False
    size = float(np.max(np.abs(r)))
    for _ in range(CHORD_STEPS):
        x_new = x - Jp @ r
        r_new = residual(x_new)
        if not np.all(np.isfinite(r_new)):
            break
        size_new = float(np.max(np.abs(r_new)))
        if size_new > CHORD_CONTRACTION * size:
            break
        x, r, size = x_new, r_new, size_new
        if size <= tol:
            return x, r, True
    return x, r, False
