"""PWM → tendon tension: the estimators' motor model and its calibration from contact-free frames.

Per motor i the map is, in three stages,

    static:   τ̂_i = min(g_i · max(pwm_i − d_i, 0), τ_sat,i)                 deadband d_i (PWM), gain g_i (N/PWM)
    lag:      m_i  = first-order lag of τ̂_i with time constant t_c (s)      (optional: t_c = 0 skips it)
    friction: τ_i,k = clip(τ_i,k−1, m_i,k · e^(−h), m_i,k · e^(h))            capstan play operator, h ≥ 0

The last stage is the standard model of Coulomb friction between a tendon and its sheath (capstan law,
backlash-like hysteresis; Do, Tjahjowidodo, Lau & Phee 2014): while the motor winds in, the body tension is
m·e^(−h); while it pays out, m·e^(h); after a reversal the cable sticks in the sheath and the body tension
holds until the motor has crossed the friction band. A sequence starts as if reached by winding in.
Friction, lag and hysteresis live here, never in the rod: the rod sees the tension inside its body.

Calibration fits (g_i, d_i), optionally h and the lag's time constant, by Gauss–Newton on the centreline
misfit of contact-free frames (F = 0): for each frame the Cosserat forward solution under the mapped tensions is
matched to the observed points, and the point residuals' sensitivity to the tensions comes from the shooting
Jacobian reduced to the equilibrium manifold. The map's own sensitivity to its parameters (through the lag and
the play operator, i.e. the frame's history in its sequence) is taken by central differences.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .forward import solve_forward
from .robot import TendonRobot
from .validation import as_count, as_points, as_tolerance


@dataclass(frozen=True)
class PWMTensionMap:
    """Deadband (n,) PWM, gain (n,) N/PWM, saturation (n,) N, capstan friction h (-), lag time constant (s),
    the cables' pretension (N, all motors) and the drive's power-law exponent about a PWM scale.

    Static part: τ = min(pretension + g s (max(pwm − d, 0) / s)^p, saturation) with s = ``pwm_scale`` and
    p = ``exponent`` (p = 1: linear above the deadband; s only matters when p != 1).

    Example
    -------
    >>> m = PWMTensionMap.linear(1, gain=0.05, deadband=10.0)
    >>> m.tensions([[10.0], [50.0]]).ravel().tolist()
    [0.0, 2.0]
    """

    deadband: np.ndarray
    gain: np.ndarray
    saturation: np.ndarray
    hysteresis: float = 0.0
    time_constant: float = 0.0
    pretension: float = 0.0
    exponent: float = 1.0
    pwm_scale: float = 1.0

    def __post_init__(self):
        for name in ("deadband", "gain", "saturation"):
            value = getattr(self, name)
            try:
                arr = np.array(value, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a 1-D array of numbers (one per motor), got {value!r}") from None
            if arr.ndim != 1 or arr.size == 0:
                raise ValueError(f"{name} must be a 1-D array with one entry per motor, got shape {arr.shape}")
            bad = np.isnan(arr) | (arr < 0) | (np.isinf(arr) if name != "saturation" else False)
            if np.any(bad):
                allowed = "finite values >= 0" if name != "saturation" else "values >= 0 (inf: no saturation)"
                raise ValueError(f"{name} must hold {allowed}, got {arr} (motor {int(np.flatnonzero(bad)[0])})")
            object.__setattr__(self, name, arr)
        if not (len(self.deadband) == len(self.gain) == len(self.saturation)):
            raise ValueError(f"deadband, gain and saturation must have one entry per motor, got "
                             f"{len(self.deadband)}, {len(self.gain)} and {len(self.saturation)}")
        for name, lo, hi in (("exponent", 0.2, 5.0), ("pwm_scale", 1e-9, np.inf)):
            value = getattr(self, name)
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {value!r}") from None
            if isinstance(value, bool) or not (np.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be a finite number in [{lo}, {hi}], got {value!r}")
            object.__setattr__(self, name, v)
        for name in ("hysteresis", "time_constant", "pretension"):
            value = getattr(self, name)
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}") from None
            if isinstance(value, bool) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, v)

    @classmethod
    def linear(cls, n_motors: int, gain: float, deadband: float = 0.0, saturation: float = np.inf):
        """A map with the same gain (N/PWM), deadband (PWM) and saturation (N) on every motor."""
        if isinstance(n_motors, bool) or not isinstance(n_motors, (int, np.integer)) or n_motors < 1:
            raise ValueError(f"n_motors must be a positive integer, got {n_motors!r}")
        for name, v in (("gain", gain), ("deadband", deadband), ("saturation", saturation)):
            if isinstance(v, (list, tuple, np.ndarray)):
                raise ValueError(f"{name} of PWMTensionMap.linear must be one number (the same on every motor)")
        return cls(np.full(n_motors, float(deadband)), np.full(n_motors, float(gain)),
                   np.full(n_motors, float(saturation)))

    def static(self, pwm) -> np.ndarray:
        """Motor-side tensions (T, n) N held long at PWM (T, n): pretension, deadband, gain, exponent, saturation."""
        pwm = np.atleast_2d(np.asarray(pwm, dtype=float))
        x = np.maximum(pwm - self.deadband, 0.0)
        if self.exponent != 1.0:
            x = self.pwm_scale * (x / self.pwm_scale) ** self.exponent
        return np.minimum(self.pretension + self.gain * x, self.saturation)

    def tensions(self, pwm, time=None) -> np.ndarray:
        """Body tensions (T, n) N of one PWM sequence (T, n) sampled at ``time`` (T,) s (needed for the lag)."""
        pwm = np.atleast_2d(np.asarray(pwm, dtype=float))
        if pwm.shape[1] != len(self.gain):
            raise ValueError(f"pwm must have {len(self.gain)} columns (one per motor), got shape {pwm.shape}")
        if not np.all(np.isfinite(pwm)):
            raise ValueError("pwm must be finite")
        tau = self.static(pwm)
        if self.time_constant > 0:
            if time is None:
                raise ValueError("time (s) is required when the map has a lag time constant")
            try:
                t = np.asarray(time, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"time must be numbers (s), got {time!r}") from None
            if t.shape != (len(pwm),) or not np.all(np.isfinite(t)):
                raise ValueError(f"time must be finite seconds of shape ({len(pwm)},), got shape {t.shape}"
                                 + ("" if t.shape != (len(pwm),) else " with non-finite values"))
            if np.any(np.diff(t) < 0):
                k = int(np.flatnonzero(np.diff(t) < 0)[0]) + 1
                raise ValueError(f"time must not decrease: frame {k} at {t[k]} s comes after {t[k - 1]} s")
            tau = first_order_lag(tau, t, self.time_constant)
        if self.hysteresis > 0:
            tau = capstan_play(tau, self.hysteresis)
        return tau


def capstan_play(motor: np.ndarray, h: float) -> np.ndarray:
    """Body tensions (T, n) N behind a sheath with capstan friction exp(h) from motor tensions (T, n) N.

    Play operator: τ_k = clip(τ_k−1, m_k e^(−h), m_k e^(h)), starting at m_0 e^(−h) (reached by winding in).
    """
    lo, hi = motor * np.exp(-h), motor * np.exp(h)
    out = np.empty_like(motor)
    out[0] = lo[0]
    for k in range(1, len(motor)):
        out[k] = np.clip(out[k - 1], lo[k], hi[k])
    return out


def first_order_lag(x: np.ndarray, time: np.ndarray, tc: float) -> np.ndarray:
    """First-order lag (T, n) of samples x (T, n) at times (T,) s with time constant tc (s), exact for held inputs."""
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, len(x)):
        a = np.exp(-max(time[k] - time[k - 1], 0.0) / tc)
        y[k] = a * y[k - 1] + (1 - a) * x[k]
    return y


@dataclass
class CalibrationReport:
    """Outcome of a calibration: fitted map, RMS point misfit (m), iterations, converged flag, frames used."""

    tension_map: PWMTensionMap
    rms: float
    iterations: int
    converged: bool
    n_frames: int
    message: str


def calibrate_tension_map(robot: TendonRobot, pwm, points, initial: PWMTensionMap, free=None, time=None,
                          sequence=None, fit_hysteresis: bool = False, fit_time_constant: bool = False,
                          max_iterations: int = 15, tol: float = 1e-6) -> CalibrationReport:
    """Fit gain and deadband per motor (optionally h and the lag time constant) from contact-free frames.

    Takes PWM (T, n) of one or more whole sequences in time order, the observed centrelines ``points`` (T
    entries, each (M_j, 3) m in B, or None where a frame was not observed), the starting map, a mask ``free``
    (T,) of frames without contact (default all), the sample times ``time`` (T,) s (needed for the lag) and
    ``sequence`` (T,) labels (frames with one label form one sequence; default: all one sequence). Only free,
    observed frames enter the misfit; every frame drives the map's history (lag, friction).
    Returns a CalibrationReport.

    Example
    -------
    >>> robot = TendonRobot()
    >>> truth = PWMTensionMap.linear(4, 0.03, deadband=10.0)
    >>> pwm = np.vstack([np.diag([60.0] * 4), np.diag([120.0] * 4)])     # one motor at a time, two levels
    >>> pts = [solve_forward(robot, t).at(np.linspace(0, robot.length, 20)) for t in truth.tensions(pwm)]
    >>> rep = calibrate_tension_map(robot, pwm, pts, PWMTensionMap.linear(4, 0.02))
    >>> bool(rep.converged), np.round(rep.tension_map.deadband, 3).tolist()
    (True, [10.0, 10.0, 10.0, 10.0])
    """
    from .calibration import CalibrationFrame, calibrate_rig
    if not isinstance(robot, TendonRobot):
        raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
    if not isinstance(initial, PWMTensionMap):
        raise ValueError(f"initial must be a PWMTensionMap, got {type(initial).__name__}")
    max_iterations = as_count("max_iterations", max_iterations, 1, 1000,
                              lambda k: "too long: every iteration solves the rod on every calibration frame")
    tol = as_tolerance("tol", tol, 1e-1, unit="(relative parameter change)", lower=1e-15)
    try:
        pwm = np.atleast_2d(np.asarray(pwm, dtype=float))
    except (TypeError, ValueError):
        raise ValueError("pwm must be a (T, n) array of numbers") from None
    n = robot.n_tendons
    if pwm.ndim != 2 or pwm.shape[1] != n:
        raise ValueError(f"pwm must have shape (T, {n}), got {pwm.shape}")
    T = len(pwm)
    free = np.ones(T, bool) if free is None else np.asarray(free, bool)
    if free.shape != (T,):
        raise ValueError(f"free must have shape ({T},), got {free.shape}")
    if len(points) != T:
        raise ValueError(f"points must hold one entry (centreline or None) per PWM frame ({T}), got {len(points)}")
    idx = np.flatnonzero(free & np.array([p is not None for p in points]))
    if len(idx) < 2:
        raise ValueError("calibration needs at least 2 contact-free frames with observed points")
    frames = [CalibrationFrame(int(k), as_points(points[k], 0.2 * robot.length)) for k in idx]
    cal = calibrate_rig(robot, pwm, frames, initial, time=time, sequence=sequence, fit_hysteresis=fit_hysteresis,
                        fit_time_constant=fit_time_constant, measure_noise=False, max_iterations=max_iterations,
                        tol=tol)
    converged, message = cal.converged, cal.message
    undetermined = undetermined_motors(pwm, idx, cal.tension_map)
    if undetermined:
        converged, message = False, f"not determined by these frames: {undetermined}; the other parameters: {message}"
    return CalibrationReport(cal.tension_map, cal.rms, cal.iterations, converged, cal.n_frames, message)


def undetermined_motors(pwm: np.ndarray, frames: np.ndarray, tension_map: PWMTensionMap) -> str:
    """Which motors' gain and deadband the calibration frames cannot determine, in words ('' if none).

    A motor whose PWM never exceeds the fitted deadband on any calibration frame carries no tension there,
    whatever its gain; one held at a single PWM level above it only fixes the product g (pwm - d).
    """
    out = []
    for i in range(pwm.shape[1]):
        levels = np.unique(pwm[frames, i])
        driven = levels[levels > tension_map.deadband[i]]
        if driven.size == 0:
            out.append(f"gain and deadband of motor {i} (its PWM never exceeds the deadband "
                       f"{tension_map.deadband[i]:.3g} on a calibration frame)")
        elif np.unique(pwm[:, i]).size < 2:
            out.append(f"gain and deadband of motor {i} separately (one PWM level, {driven[0]:.6g}, throughout)")
    return "; ".join(out)
