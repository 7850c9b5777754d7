"""PWM → tendon tension: the estimators' motor model (calibrated by cosserat.calibration).

Per motor i the map is, in three stages,

    static:   τ̂_i = min(g_i · max(pwm_i − d_i, 0), τ_sat,i)                 deadband d_i (PWM), gain g_i (N/PWM)
    lag:      m_i  = first-order lag of τ̂_i with time constant t_c (s)      (optional: t_c = 0 skips it)
    friction: τ_i,k = clip(τ_i,k−1, m_i,k · e^(−h), m_i,k · e^(h))            capstan play operator, h ≥ 0

The last stage is the standard model of Coulomb friction between a tendon and its sheath (capstan law,
backlash-like hysteresis; Do, Tjahjowidodo, Lau & Phee 2014): while the motor winds in, the body tension is
m·e^(−h); while it pays out, m·e^(h); after a reversal the cable sticks in the sheath and the body tension
holds until the motor has crossed the friction band. A sequence starts as if reached by winding in.
Friction, lag and hysteresis live here, never in the rod: the rod sees the tension inside its body.

:meth:`PWMTensionMap.step` is the same map for a live rig, one sample at a time: it carries a
:class:`MapState` (the lag's output, the previous command and the body tension behind the friction) from
frame to frame and gives the tensions that :meth:`PWMTensionMap.tensions` gives on the whole history.

The map's parameters are fitted to observed centrelines by :mod:`cosserat.calibration` (``calibrate_rig``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np



HOLDS = ("linear", "previous", "current")   # how a PWM series drives the lag between its samples


@dataclass(frozen=True)
class MapState:
    """What :meth:`PWMTensionMap.step` carries between samples: the last sample's time (s; None without a lag),
    its static (motor-side) tensions (n,) N, the lag's output (n,) N and the body tensions (n,) N."""

    time: float | None
    static: np.ndarray
    lag: np.ndarray
    body: np.ndarray


@dataclass(frozen=True)
class PWMTensionMap:
    """Deadband (n,) PWM, gain (n,) N/PWM, saturation (n,) N, capstan friction h (-), lag time constant (s),
    the cables' pretension (N, all motors) and the drive's power-law exponent about a PWM scale.

    Static part: τ = min(pretension + g s (max(pwm − d, 0) / s)^p, saturation) with s = ``pwm_scale`` and
    p = ``exponent`` (p = 1: linear above the deadband; s only matters when p != 1). ``hold`` says what the
    drive did between two PWM samples, for the lag: "linear" (it varied continuously and was sampled at the
    frame times: first-order hold, the default), "previous" (each command held from its sample to the next:
    zero-order hold) or "current" (each sample is the command of the interval before it). At 5 Hz with a
    lag of 0.15 s the choice moves a tension by a third of its change over the interval.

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
    hold: str = "linear"

    def __post_init__(self):
        if self.hold not in HOLDS:
            raise ValueError(f"hold must be one of {HOLDS}, got {self.hold!r}")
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
        return self.tensions_batch(pwm[None], None if time is None else np.asarray(time)[None])[0]

    def tensions_batch(self, pwm, time=None) -> np.ndarray:
        """Body tensions (R, T, n) N of R PWM sequences of one length (R, T, n) sampled at ``time`` (R, T) s:
        :meth:`tensions` of each, to the last bit, in one pass over T (a calibration maps many histories).

        Example
        -------
        >>> m = PWMTensionMap.linear(1, gain=0.05, deadband=10.0)
        >>> m.tensions_batch([[[10.0], [50.0]], [[30.0], [20.0]]])[:, :, 0].tolist()
        [[0.0, 2.0], [1.0, 0.5]]
        """
        pwm = np.asarray(pwm, dtype=float)
        if pwm.ndim != 3 or pwm.shape[2] != len(self.gain):
            raise ValueError(f"pwm must have {len(self.gain)} columns (one per motor), got shape "
                             f"{pwm.shape[1:] if pwm.ndim == 3 else pwm.shape}")
        if pwm.shape[1] == 0:
            raise ValueError("pwm is empty: a PWM sequence needs at least one frame, shape (T >= 1, n)")
        if not np.all(np.isfinite(pwm)):
            raise ValueError("pwm must be finite")
        R, T, n = pwm.shape
        tau = self.static(pwm.reshape(R * T, n)).reshape(R, T, n).transpose(1, 0, 2)   # (T, R, n)
        if self.time_constant > 0:
            if time is None:
                raise ValueError("time (s) is required when the map has a lag time constant")
            try:
                t = np.asarray(time, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"time must be numbers (s), got {time!r}") from None
            if t.shape != (R, T) or not np.all(np.isfinite(t)):
                raise ValueError(f"time must be finite seconds of shape ({T},), got shape {t.shape[1:]}"
                                 + ("" if t.shape != (R, T) else " with non-finite values"))
            back = np.diff(t, axis=1) < 0
            if np.any(back):
                r, k = (int(v[0]) for v in np.nonzero(back))
                raise ValueError(f"time must not decrease: frame {k + 1} at {t[r, k + 1]} s comes after "
                                 f"{t[r, k]} s")
            tau = first_order_lag(tau, t.T, self.time_constant, self.hold)
        if self.hysteresis > 0:
            tau = capstan_play(tau, self.hysteresis)
        return np.ascontiguousarray(tau.transpose(1, 0, 2))

    def step(self, state: "MapState | None", pwm, time=None) -> tuple[np.ndarray, "MapState"]:
        """One sample of a live PWM stream: (state or None at a sequence's start, pwm (n,), time s) ->
        (body tensions (n,) N, the next state). Gives what :meth:`tensions` gives on the whole history."""
        pwm = np.asarray(pwm, dtype=float).reshape(-1)
        if pwm.shape != (len(self.gain),):
            raise ValueError(f"pwm must hold {len(self.gain)} values (one per motor), got shape {pwm.shape}")
        if not np.all(np.isfinite(pwm)):
            raise ValueError("pwm must be finite")
        x = self.static(pwm[None])[0]
        t = None
        if self.time_constant > 0:
            if time is None:
                raise ValueError("time (s) is required when the map has a lag time constant")
            try:
                t = float(time)
            except (TypeError, ValueError):
                raise ValueError(f"time must be a number of seconds, got {time!r}") from None
            if not np.isfinite(t):
                raise ValueError(f"time must be finite seconds, got {time!r}")
        if state is None or self.time_constant <= 0:
            y = x
        else:
            if state.time is not None and t < state.time:
                raise ValueError(f"time must not decrease: {t} s comes after {state.time} s")
            dt = max(t - state.time, 0.0) if state.time is not None else 0.0
            tc = self.time_constant
            a = np.exp(-dt / tc)
            if self.hold == "previous":
                y = a * state.lag + (1 - a) * state.static
            elif self.hold == "linear" and dt > 0:
                y = a * state.lag + (1 - a) * x + (a - (tc / dt) * (1 - a)) * (x - state.static)
            else:
                y = a * state.lag + (1 - a) * x
        if self.hysteresis > 0:
            lo, hi = y * np.exp(-self.hysteresis), y * np.exp(self.hysteresis)
            body = lo if state is None else np.clip(state.body, lo, hi)
        else:
            body = y
        return body.copy(), MapState(t, x, y, body)


def capstan_play(motor: np.ndarray, h: float) -> np.ndarray:
    """Body tensions (T, ...) N behind a sheath with capstan friction exp(h) from motor tensions (T, ...) N
    (the first axis is time; e.g. (T, n), or (T, R, n) for R sequences).

    Play operator: τ_k = clip(τ_k−1, m_k e^(−h), m_k e^(h)), starting at m_0 e^(−h) (reached by winding in).
    """
    lo, hi = motor * np.exp(-h), motor * np.exp(h)
    out = np.empty_like(motor)
    out[0] = lo[0]
    for k in range(1, len(motor)):
        out[k] = np.clip(out[k - 1], lo[k], hi[k])
    return out


def first_order_lag(x: np.ndarray, time: np.ndarray, tc: float, hold: str = "linear") -> np.ndarray:
    """First-order lag (T, n) of samples x (T, n) at times (T,) s with time constant tc (s), exact for an input
    that between samples follows ``hold`` (see PWMTensionMap): "linear" interpolation, "previous" or "current"
    sample held. R sequences at once: x (T, R, n) and times (T, R).

    For a ramp from x_{k-1} to x_k over Δt the exact response adds (a − (tc/Δt)(1 − a)) (x_k − x_{k-1}) to
    the held-input update y_k = a y_{k-1} + (1 − a) x_k, with a = exp(−Δt/tc).

    Example
    -------
    >>> t = np.array([0.0, 1.0]); x = np.array([[0.0], [1.0]])
    >>> round(float(first_order_lag(x, t, 1.0)[1, 0]), 4), round(float(np.exp(-1.0)), 4)   # ramp: y(1) = e⁻¹
    (0.3679, 0.3679)
    """
    if hold not in HOLDS:
        raise ValueError(f"hold must be one of {HOLDS}, got {hold!r}")
    time = np.asarray(time, dtype=float)
    dts = np.maximum(np.diff(time, axis=0), 0.0)
    dts = dts.reshape(dts.shape + (1,) * (x.ndim - time.ndim))        # broadcast over the motors
    a_all = np.exp(-dts / tc)
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, len(x)):
        dt, a = dts[k - 1], a_all[k - 1]
        if hold == "previous":
            y[k] = a * y[k - 1] + (1 - a) * x[k - 1]
        elif hold == "linear":
            held = a * y[k - 1] + (1 - a) * x[k]
            with np.errstate(divide="ignore", invalid="ignore"):
                ramp = held + (a - (tc / dt) * (1 - a)) * (x[k] - x[k - 1])
            y[k] = np.where(dt > 0, ramp, held)
        else:
            y[k] = a * y[k - 1] + (1 - a) * x[k]
    return y
