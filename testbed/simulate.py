"""Quasi-static sequence simulation of the rig: PWM trajectory -> actuation ground truth -> rod + plate.

At every frame (5 Hz) the body tensions come from ``ActuationModel`` integrated on ``substeps`` sub-steps
of the PWM trajectory, and the rod is solved with ``cosserat.solve_plane_contact`` given the stick point
(anchor) and the solution of the previous frame, so contact forces depend on history (stick/slip).

A frame whose solve does not converge is retried cold, then by stepping the tensions from the previous
frame in smaller increments (carrying the anchor). If that also fails the whole sequence is redrawn
(``SequenceFailed``) with the next attempt number: nothing unconverged is ever written.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .rig import Rig
from .trajectory import random_pwm_trajectory

__all__ = ["simulate_sequence", "SequenceFailed", "PhysicsResult", "MODES", "N_CENTRELINE"]

#: contact modes as stored in the "mode" array
MODES = ("free", "stick", "slip")
#: centreline samples per frame, uniform in reference arc length from 0 to L inclusive
N_CENTRELINE = 41


class SequenceFailed(RuntimeError):
    """A frame of the sequence could not be solved even after retries (the sequence is redrawn)."""


@dataclass
class PhysicsResult:
    """Per-frame physics arrays of one sequence plus solver statistics."""

    arrays: dict
    stats: dict = field(default_factory=dict)


def _ramp(solve, robot, rig: Rig, tau_from, tau_to, anchor, warm, n_sub: int):
    """Step the tensions from tau_from to tau_to in n_sub increments, carrying anchor and warm start."""
    args = (rig.plane_point, rig.plane_normal, rig.friction)
    st = None
    for j in range(1, n_sub + 1):
        t = tau_from + (tau_to - tau_from) * j / n_sub
        st = solve(robot, t, *args, anchor=anchor, warm_start=warm)
        if not st.converged and warm is not None:
            st = solve(robot, t, *args, anchor=anchor, warm_start=None)
        if not st.converged:
            return st
        anchor, warm = (st.anchor if st.in_contact else None), st
    return st


@dataclass(frozen=True)
class _Free:
    """A free frame found by a plain forward solve (same fields as cosserat's ContactState)."""

    shape: object
    force: np.ndarray
    mode: str = "free"
    anchor: None = None
    converged: bool = True
    in_contact: bool = False


def _gap(rig: Rig, shape) -> float:
    return float(np.dot(shape.tip_position - np.asarray(rig.plane_point), np.asarray(rig.plane_normal)))


def _free_or_touch(robot, rig: Rig, tau, prev_tau, warm, stats: dict):
    """Without a stick point: a free frame, or the stick point where the tip first meets the plate.

    Solves the free rod at tau; if its tip is on the robot's side the frame is free. Otherwise the tensions
    at which the tip touched the plane are found by secant steps on the gap between prev_tau and tau,
    and the touch point becomes the stick point. Returns (free state or None, anchor or None).
    """
    import cosserat
    free_warm = warm.shape if (warm is not None and not warm.in_contact) else None
    shape = cosserat.solve_forward(robot, tau, warm_start=free_warm)
    if not shape.converged:
        shape = cosserat.solve_forward(robot, tau)
    if not shape.converged:
        return None, None
    g1 = _gap(rig, shape)
    if g1 >= 0.0:
        return _Free(shape, np.zeros(3)), None
    stats["touchdowns"] += 1
    if free_warm is None:                       # first frame: start from the free rod at prev_tau
        free_warm = cosserat.solve_forward(robot, prev_tau)
        if not free_warm.converged or _gap(rig, free_warm) < 0.0:
            return None, None                   # no free start to interpolate from: the solver's default
    a0, g0, a1 = 0.0, _gap(rig, free_warm), 1.0
    touch = shape
    for _ in range(3):                          # regula falsi on the gap along the tension ramp
        a = a0 + (a1 - a0) * g0 / (g0 - g1)
        sh = cosserat.solve_forward(robot, prev_tau + a * (tau - prev_tau), warm_start=touch)
        if not sh.converged:
            break
        touch, g = sh, _gap(rig, sh)
        if abs(g) < 1e-5:
            break
        if g > 0:
            a0, g0 = a, g
        else:
            a1, g1 = a, g
    n = np.asarray(rig.plane_normal)
    p = touch.tip_position
    return None, p - _gap(rig, touch) * n


def _solve_frame(robot, rig: Rig, tau, prev_tau, anchor, warm, stats: dict):
    """One frame given the previous stick point and state; failures are retried cold and with finer
    tension increments (carrying the stick point)."""
    from cosserat import solve_plane_contact as solve
    if anchor is None:
        free, anchor = _free_or_touch(robot, rig, tau, prev_tau, warm, stats)
        if free is not None:
            return free
        warm = None if (warm is not None and not warm.in_contact) else warm
    st = _ramp(solve, robot, rig, prev_tau, tau, anchor, warm, 1)
    for n_sub in (4, 16):
        if st.converged:
            return st
        stats["retries"] += 1
        st = _ramp(solve, robot, rig, prev_tau, tau, anchor, warm, n_sub)
    if not st.converged:
        raise SequenceFailed(f"contact solve failed at tensions {np.round(tau, 3).tolist()} N: {st.message}")
    return st


def simulate_sequence(rig: Rig, n_frames: int, rng: np.random.Generator, robot=None) -> PhysicsResult:
    """Simulate n_frames frames at rig.fps from the random generator rng; returns PhysicsResult.

    Arrays: time (T,) s, pwm (T,n), motor_tension (T,n) N, tension (T,n) N (body), force (T,3) N (plate on
    tip, in B), contact (T,) bool, mode (T,) int8 (index into MODES), anchor (T,3) m (NaN when free),
    centreline (T,41,3) m in B.
    """
    if int(n_frames) != n_frames or n_frames < 1:
        raise ValueError(f"n_frames must be a positive integer, got {n_frames!r}")
    n_frames = int(n_frames)
    robot = rig.tendon_robot() if robot is None else robot
    act = rig.actuation
    dt_frame = 1.0 / rig.fps
    dt = dt_frame / rig.substeps
    duration = (n_frames - 1) * dt_frame
    traj = random_pwm_trajectory(rng, duration, robot.n_tendons, act.pwm_max, rig.trajectory)
    t_fine = np.arange((n_frames - 1) * rig.substeps + 1) * dt
    pwm_fine = traj.at(t_fine)
    motor_fine, body_fine = act.simulate(pwm_fine, dt)
    idx = np.arange(n_frames) * rig.substeps
    pwm, motor, tension = pwm_fine[idx], motor_fine[idx], body_fine[idx]

    s = np.linspace(0.0, robot.length, N_CENTRELINE)
    force = np.zeros((n_frames, 3))
    anchors = np.full((n_frames, 3), np.nan)
    mode = np.zeros(n_frames, np.int8)
    centre = np.zeros((n_frames, N_CENTRELINE, 3))
    stats = {"retries": 0, "touchdowns": 0}
    # pre-roll: the sequence starts from the rod hanging under pretension only, ramped to frame 0
    anchor, warm, prev = None, None, np.full(robot.n_tendons, act.pretension)
    for k in range(n_frames):
        st = _solve_frame(robot, rig, tension[k], prev, anchor, warm, stats)
        force[k] = st.force if st.in_contact else 0.0
        mode[k] = MODES.index(st.mode)
        if st.in_contact:
            anchors[k] = st.anchor
        centre[k] = st.shape.at(s)
        anchor = st.anchor if st.in_contact else None
        warm, prev = st, tension[k]
    arrays = {"time": np.arange(n_frames) * dt_frame, "pwm": pwm, "motor_tension": motor, "tension": tension,
              "force": force, "contact": mode > 0, "mode": mode, "anchor": anchors, "centreline": centre}
    return PhysicsResult(arrays, stats)
