"""Tip contact with a plane: unilateral, Coulomb friction with stick and slip, one quasi-static frame.

The plate reaction F acts at the tip centre. Given the stick point of the previous frame (``anchor``) the
frame's state is one of

- free:  the unloaded tip lies on the robot's side of the plane; F = 0;
- stick: the tip stays at the anchor; the required F lies inside the friction cone |F_t| <= μ F_n;
- slip:  the tip slides on the plane from the anchor along ŝ and F = F_n n − μ F_n ŝ (friction opposes
         the sliding), F_n >= 0.

History enters only through the anchor, so a sequence simulator carries it from frame to frame. A new
contact (no anchor) settles where the tip would rest on a frictionless plate, and sticks there.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .forward import shape_from_solution, solve_forward, warm_start_loads
from .newton import levenberg_marquardt
from .robot import TendonRobot
from .shooting import DEFAULT_STEPS, shooting_problem
from .solution import Shape
from .validation import as_tensions, as_vector


@dataclass(frozen=True)
class Plate:
    """A flat contact plate of the rig: a point (3,) m and the unit normal (3,) from the plate towards the robot,
    in B, Coulomb friction μ, and the standard deviation ``position_std`` (m) of the plane's calibrated position.

    The plate can only push (F·n >= 0) and friction bounds the tangential force (|F − (F·n) n| <= μ F·n):
    :meth:`cone_rows` writes that friction cone as linear inequalities G F <= 0 (an inscribed pyramid).

    Example
    -------
    >>> plate = Plate((0.02, 0.0, 0.14), (-1.0, 0.0, 0.0), friction=0.5)
    >>> round(plate.gap([0.0, 0.0, 0.14]), 3)      # the base side of the plate is in front of it
    0.02
    >>> bool(np.all(plate.cone_rows() @ np.array([-1.0, 0.3, 0.0]) <= 0))   # inside the cone
    True
    """

    point: tuple
    normal: tuple
    friction: float = 0.5
    position_std: float = 5e-4

    def __post_init__(self):
        p = as_vector("plate point", self.point, 3)
        n = as_vector("plate normal", self.normal, 3)
        if np.linalg.norm(n) < 1e-12:
            raise ValueError("plate normal must be a non-zero vector (plate -> robot)")
        mu, sd = float(self.friction), float(self.position_std)
        if not np.isfinite(mu) or mu < 0:
            raise ValueError(f"plate friction must be a finite Coulomb coefficient >= 0, got {self.friction!r}")
        if not np.isfinite(sd) or sd <= 0:
            raise ValueError(f"plate position_std must be a positive number of metres, got {self.position_std!r}")
        object.__setattr__(self, "point", tuple(float(v) for v in p))
        object.__setattr__(self, "normal", tuple(float(v) for v in n / np.linalg.norm(n)))
        object.__setattr__(self, "friction", mu)
        object.__setattr__(self, "position_std", sd)

    @classmethod
    def from_meta(cls, plane: dict | None, position_std: float = 5e-4) -> "Plate | None":
        """The Plate of a dataset's meta["plane"] ({point, normal, friction}), or None without one."""
        if not plane:
            return None
        missing = [k for k in ("point", "normal") if k not in plane]
        if missing:
            raise ValueError(f"plane must hold point and normal, missing {missing}")
        return cls(tuple(np.asarray(plane["point"], float)), tuple(np.asarray(plane["normal"], float)),
                   float(plane.get("friction", 0.0)), position_std)

    def gap(self, p) -> float:
        """Signed distance (m) of point p (3,) m in front of the plate (negative: behind its surface)."""
        return float((np.asarray(p, float) - np.asarray(self.point)) @ np.asarray(self.normal))

    def cone_rows(self, facets: int = 16) -> np.ndarray:
        """(facets + 1, 3) G with G F <= 0 iff F lies in the friction pyramid inscribed in the cone (F·n >= 0)."""
        return _cone_rows(self.normal, self.friction, facets).copy()


@lru_cache(maxsize=64)
def _cone_rows(normal: tuple, friction: float, facets: int) -> np.ndarray:
    """The friction pyramid's rows of Plate.cone_rows, cached per plate."""
    n = np.asarray(normal)
    e1, e2 = _plane_basis(n)
    ang = 2.0 * np.pi * np.arange(facets) / facets
    dirs = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
    return np.vstack([-n, dirs - friction * np.cos(np.pi / facets) * n])


@dataclass(frozen=True)
class ContactState:
    """One frame of plate contact: shape, plate reaction on the tip F (3,) N in B, mode, stick point (3,) m."""

    shape: Shape
    force: np.ndarray
    mode: str
    anchor: np.ndarray | None
    converged: bool
    message: str = ""

    @property
    def in_contact(self) -> bool:
        """True when the tip touches the plate (stick or slip)."""
        return self.mode in ("stick", "slip")


def _plane_basis(normal: np.ndarray):
    a = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


class _TipProblem:
    """The shooting problem with tip force unknown, evaluated for contact residuals (NumPy)."""

    def __init__(self, robot, tau, n_steps):
        self.robot, self.tau = robot, tau
        self.problem = shooting_problem(robot, n_steps)
        self.jac = self.problem.jacobian(("x", "force"))
        self.zero = np.zeros(3)
        # lateral tip stiffness of the straight cantilever: scales position residuals to newtons
        self.k = 3.0 * robot.EI / robot.length**3

    def eval(self, x, F):
        r, _, P, _, _, _ = self.problem.evaluate(x, self.tau, F, self.zero)
        return np.asarray(r).ravel(), np.asarray(P)[:, -1]

    def lin(self, x, F):
        r, Jr, P, JP, _, _ = self.jac(x, self.tau, F, self.zero)
        return np.asarray(r).ravel(), np.asarray(Jr), np.asarray(P).ravel()[-3:], np.asarray(JP)[-3:, :]


def _stick(tp: _TipProblem, x0, F0, anchor):
    def residual(z):
        r, p = tp.eval(z[:6], z[6:])
        return np.concatenate([r, tp.k * (p - anchor)])

    def jacobian(z):
        r, Jr, p, Jp = tp.lin(z[:6], z[6:])
        return np.concatenate([r, tp.k * (p - anchor)]), np.vstack([Jr, tp.k * Jp])

    rep = levenberg_marquardt(residual, jacobian, np.concatenate([x0, F0]), tol=1e-10)
    return rep, rep.x[6:].copy()


def _slip(tp: _TipProblem, x0, Fn0, phi0, anchor, normal, mu, e1, e2, rho0=1e-5):
    """Unknowns (x, F_n, φ, ρ): tip = anchor + ρ ŝ(φ), F = F_n (n − μ ŝ(φ))."""

    def force(z):
        s_hat = np.cos(z[7]) * e1 + np.sin(z[7]) * e2
        return z[6] * (normal - mu * s_hat), s_hat

    def residual(z):
        F, s_hat = force(z)
        r, p = tp.eval(z[:6], F)
        return np.concatenate([r, tp.k * (p - anchor - z[8] * s_hat)])

    def jacobian(z):
        F, s_hat = force(z)
        r, Jr, p, Jp = tp.lin(z[:6], F)
        ds = -np.sin(z[7]) * e1 + np.cos(z[7]) * e2
        dF = np.stack([normal - mu * s_hat, -z[6] * mu * ds, np.zeros(3)], axis=1)   # d F / d(F_n, φ, ρ)
        J_top = np.hstack([Jr[:, :6], Jr[:, 6:] @ dF])
        J_bot = np.hstack([Jp[:, :6], Jp[:, 6:] @ dF - np.stack([np.zeros(3), z[8] * ds, s_hat], axis=1)])
        return np.concatenate([r, tp.k * (p - anchor - z[8] * s_hat)]), np.vstack([J_top, tp.k * J_bot])

    rep = levenberg_marquardt(residual, jacobian, np.concatenate([x0, [Fn0, phi0, rho0]]), tol=1e-10)
    F, _ = force(rep.x)
    return rep, F


def solve_plane_contact(robot: TendonRobot, tensions, plane_point, plane_normal, friction: float,
                        anchor=None, warm_start=None, n_steps: int = DEFAULT_STEPS) -> ContactState:
    """One quasi-static frame of the tip against a plane: tensions (n,) N, plane point (3,) m and normal (3,)
    (pointing from the plate to the robot), Coulomb μ, previous stick point (3,) m or None -> ContactState.

    For a new contact (``anchor`` None) the tip settles where it would rest on a frictionless plate, and
    friction acts from there on (the quasi-static touchdown carries no tangential load).

    Example
    -------
    >>> robot = TendonRobot()
    >>> st = solve_plane_contact(robot, [3.0, 0, 0, 0], (0.02, 0, 0.14), (-1.0, 0, 0), 0.5)
    >>> bool(st.mode in ("stick", "slip") and st.force[0] < 0)  # the plate at x = 2 cm pushes back toward −x
    True
    """
    if not isinstance(robot, TendonRobot):
        raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
    tau = as_tensions(tensions, robot.n_tendons)
    c0 = as_vector("plane_point", plane_point, 3)
    normal = as_vector("plane_normal", plane_normal, 3)
    nn = np.linalg.norm(normal)
    if nn < 1e-12:
        raise ValueError("plane_normal must be a non-zero vector")
    normal = normal / nn
    mu = float(friction)
    if not np.isfinite(mu) or mu < 0.0:
        raise ValueError(f"friction must be a finite coefficient >= 0, got {friction!r}")
    if np.dot(-c0, normal) <= 0.0:
        raise ValueError("the base (origin of B) must lie on the robot's side of the plane (plane behind the base)")
    if anchor is not None:
        anchor = as_vector("anchor", anchor, 3)
        anchor = anchor - np.dot(anchor - c0, normal) * normal

    free = solve_forward(robot, tau, warm_start=_free_warm(warm_start), n_steps=n_steps)
    if not free.converged:
        return ContactState(free, np.zeros(3), "free", None, False, "free solve: " + free.message)
    gap = float(np.dot(free.tip_position - c0, normal))
    if gap >= 0.0:
        return ContactState(free, np.zeros(3), "free", None, True, "converged")

    tp = _TipProblem(robot, tau, n_steps)
    if anchor is None:
        return _touchdown(tp, free, c0, normal, gap)
    x0 = warm_start_loads(warm_start)
    F0 = np.zeros(3) if warm_start is None or getattr(warm_start, "force", None) is None \
        else np.asarray(warm_start.force, dtype=float)
    if x0 is None:
        x0 = free.base_loads
    rep, F = _stick(tp, x0, F0, anchor)
    if not rep.converged:   # retry from the unloaded shape
        rep, F = _stick(tp, free.base_loads, np.zeros(3), anchor)
    if not rep.converged:
        shape = shape_from_solution(tp.problem, rep.x[:6], tau, F, tp.zero, rep)
        return ContactState(shape, F, "stick", anchor, False, "stick solve: " + rep.message)
    Fn = float(F @ normal)
    Ft = F - Fn * normal
    if Fn >= 0.0 and np.linalg.norm(Ft) <= mu * Fn * (1.0 + 1e-12):
        shape = shape_from_solution(tp.problem, rep.x[:6], tau, F, tp.zero, rep)
        return ContactState(shape, F, "stick", anchor, True, "converged")

    e1, e2 = _plane_basis(normal)
    rep, F = _admissible_slip(tp, rep.x[:6], Ft, Fn, anchor, normal, mu, e1, e2)
    shape = shape_from_solution(tp.problem, rep.x[:6], tau, F, tp.zero, rep)
    Fn = float(F @ normal)
    if not rep.converged:
        return ContactState(shape, F, "slip", anchor, False, "slip solve: " + rep.message)
    if Fn < 0.0 or rep.x[8] < -1e-9:
        return ContactState(shape, F, "slip", anchor, False,
                            f"slip solution is not admissible (F_n = {Fn:.3e} N, slide {rep.x[8]:.2e} m)")
    return ContactState(shape, F, "slip", shape.tip_position, True, "converged")


def _touchdown(tp: _TipProblem, free: Shape, c0, normal, gap) -> ContactState:
    """New contact: the frictionless rest point on the plate (F ∥ n), which then becomes the stick anchor."""
    e1, e2 = _plane_basis(normal)
    rep, F = None, None
    for phi in (0.0, np.pi / 2, np.pi, 1.5 * np.pi):
        rep, F = _slip(tp, free.base_loads, 1e-3, phi, free.tip_position - gap * normal, normal, 0.0, e1, e2,
                       rho0=1e-4)
        if rep.converged and float(F @ normal) >= 0.0:
            break
    shape = shape_from_solution(tp.problem, rep.x[:6], tp.tau, F, tp.zero, rep)
    if not rep.converged or float(F @ normal) < 0.0:
        return ContactState(shape, F, "stick", None, False, "touchdown solve: " + (
            rep.message if not rep.converged else f"negative normal force {float(F @ normal):.2e} N"))
    return ContactState(shape, F, "stick", shape.tip_position, True, "converged")


def _admissible_slip(tp, x_stick, Ft, Fn, anchor, normal, mu, e1, e2):
    """Slip solve from several slide directions: the stick force's first, then the frictionless slide's, then a
    fan; returns the first admissible solution (F_n >= 0, slide >= 0), else the last attempt."""
    s0 = -Ft / max(np.linalg.norm(Ft), 1e-15)
    phi_stick = float(np.arctan2(s0 @ e2, s0 @ e1))

    def admissible(rep, F):
        return rep.converged and rep.x[8] >= 0.0 and float(F @ normal) >= 0.0

    rep, F = _slip(tp, x_stick, max(Fn, 1e-3), phi_stick, anchor, normal, mu, e1, e2)
    if admissible(rep, F):
        return rep, F
    starts = []
    rep0, _ = _slip(tp, x_stick, max(Fn, 1e-3), phi_stick, anchor, normal, 0.0, e1, e2)
    if rep0.converged:   # the frictionless slide: friction shortens it but rarely turns it around
        x0, fn0, phi0, rho0 = rep0.x[:6], abs(rep0.x[6]), rep0.x[7], rep0.x[8]
        if rho0 < 0:
            phi0, rho0 = phi0 + np.pi, -rho0
        starts += [(x0, fn0, phi0, rho0), (x0, fn0, phi0, 0.5 * rho0)]
    starts += [(x_stick, max(abs(Fn), 1e-3), phi_stick + k * np.pi / 3.0, 1e-5) for k in range(1, 6)]
    for x0, fn0, phi0, rho0 in starts:
        rep, F = _slip(tp, x0, fn0, phi0, anchor, normal, mu, e1, e2, rho0)
        if admissible(rep, F):
            break
    return rep, F


def _free_warm(warm_start):
    """Free solves restart from the straight guess when the warm start carried a contact load."""
    shape = getattr(warm_start, "shape", warm_start)
    if isinstance(shape, Shape) and shape.tip_force is not None and np.any(shape.tip_force != 0):
        return None
    return warm_start
