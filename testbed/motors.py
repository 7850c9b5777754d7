"""Ground-truth actuation: PWM command -> motor-side cable tension -> tension inside the robot body.

The estimators in this project assume a simple (often linear, memoryless) PWM -> tension map. The synthetic
rig deliberately uses a richer one, applied motor by motor:

1. **Deadband and saturation** of the motor driver. With ``u = pwm / pwm_max``::

       e = clip((u - deadband) / (saturation - deadband), 0, 1)
       command = gain_i * (pretension + (tension_max - pretension) * e ** exponent)

   Below the deadband only the pretension holds the cable taut; above ``saturation`` the driver is at full
   current. ``gain_i`` is a per-motor manufacturing spread (about 1).
2. **Motor lag**: the motor-side tension follows the command with a first-order lag of time constant
   ``lag`` (s), integrated exactly over the generator's sub-steps.
3. **Sheath/capstan friction with direction-dependent hysteresis** between the motor and the robot body.
   A cable sliding over a curved sheath with friction coefficient ``capstan_mu`` and wrap angle
   ``wrap_angle`` obeys the capstan law. Let ``r = exp(capstan_mu * wrap_angle)``::

       reeling in  (motor tension rising):   body = motor / r
       paying out  (motor tension falling):  body = motor * r
       otherwise the cable sticks in the sheath and the body tension keeps its value,

   i.e. ``body_k = clip(body_{k-1}, motor_k / r, motor_k * r)`` (a play / backlash operator). The body
   tension after a reversal of the motor stays put until the motor has moved through the whole friction
   band, which is the direction-dependent hysteresis seen on real tendon drives.

Only the body tension enters the rod (docs/conventions.md: the tension inside the robot is uniform along the
tendon). Datasets record the PWM and the body tension (``tension``); the motor-side tension is an extra.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["ActuationModel", "ActuationState"]


def _finite(name: str, value: float, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ValueError(f"{name} must be <= {hi}, got {value!r}")
    return value


@dataclass
class ActuationState:
    """Internal state carried between sub-steps: motor-side and body tensions (N), each (n,)."""

    motor: np.ndarray
    body: np.ndarray


@dataclass(frozen=True)
class ActuationModel:
    """PWM -> body-tension ground truth with deadband, saturation, lag and capstan hysteresis (SI units).

    Example
    -------
    >>> m = ActuationModel()
    >>> state = m.steady_state(np.full(4, 0.5 * m.pwm_max))
    >>> bool(np.all(state.body < state.motor))      # reached while reeling in: friction lowers the body side
    True
    """

    pwm_max: float = 255.0
    deadband: float = 0.08          # fraction of pwm_max below which the driver outputs nothing
    saturation: float = 0.92        # fraction of pwm_max above which the driver is at full current
    pretension: float = 0.15        # N, keeps the cables taut at zero command
    tension_max: float = 10.5       # N, motor-side tension at full command (gain 1)
    exponent: float = 1.15          # mild nonlinearity of the driver/motor torque curve
    lag: float = 0.12               # s, first-order motor time constant
    capstan_mu: float = 0.12        # Coulomb friction coefficient cable/sheath
    wrap_angle: float = 1.6         # rad, total wrap of the cable over sheath bends and pulleys
    gains: tuple = field(default=(1.0, 0.96, 1.04, 0.98))  # per-motor spread (dimensionless)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass idiom
        set_("pwm_max", _finite("pwm_max", self.pwm_max, 0.0, lo_open=True))
        set_("deadband", _finite("deadband", self.deadband, 0.0, 1.0))
        set_("saturation", _finite("saturation", self.saturation, 0.0, 1.0))
        if self.saturation <= self.deadband:
            raise ValueError(f"saturation ({self.saturation}) must exceed deadband ({self.deadband})")
        set_("pretension", _finite("pretension", self.pretension, 0.0))
        set_("tension_max", _finite("tension_max", self.tension_max, 0.0, lo_open=True))
        if self.tension_max <= self.pretension:
            raise ValueError(f"tension_max ({self.tension_max} N) must exceed pretension ({self.pretension} N)")
        set_("exponent", _finite("exponent", self.exponent, 0.0, lo_open=True))
        set_("lag", _finite("lag", self.lag, 0.0))
        set_("capstan_mu", _finite("capstan_mu", self.capstan_mu, 0.0))
        set_("wrap_angle", _finite("wrap_angle", self.wrap_angle, 0.0))
        gains = np.asarray(self.gains, dtype=float)
        if gains.ndim != 1 or gains.size < 1 or not np.all(np.isfinite(gains)) or np.any(gains <= 0):
            raise ValueError(f"gains must be a non-empty list of positive numbers, got {self.gains!r}")
        set_("gains", tuple(float(g) for g in gains))

    @property
    def n_motors(self) -> int:
        """Number of motors (= len(gains))."""
        return len(self.gains)

    @property
    def capstan_ratio(self) -> float:
        """exp(mu * wrap): ratio between the two cable ends at the onset of sliding (>= 1)."""
        return math.exp(self.capstan_mu * self.wrap_angle)

    def as_dict(self) -> dict:
        """JSON-friendly parameters (what datasets store as meta["actuation"])."""
        d = asdict(self)
        d["gains"] = list(self.gains)
        d["model"] = "deadband+saturation -> first-order lag -> capstan play operator"
        return d

    def _check_pwm(self, pwm: np.ndarray) -> np.ndarray:
        pwm = np.asarray(pwm, dtype=float)
        if pwm.shape[-1:] != (self.n_motors,):
            raise ValueError(f"pwm must have last dimension {self.n_motors}, got shape {pwm.shape}")
        if not np.all(np.isfinite(pwm)):
            raise ValueError("pwm must be finite")
        return pwm

    def command(self, pwm) -> np.ndarray:
        """Driver output: PWM (..., n) in [0, pwm_max] -> commanded motor-side tension (..., n) in N."""
        pwm = self._check_pwm(pwm)
        u = np.clip(pwm / self.pwm_max, 0.0, 1.0)
        e = np.clip((u - self.deadband) / (self.saturation - self.deadband), 0.0, 1.0)
        t = self.pretension + (self.tension_max - self.pretension) * e**self.exponent
        return t * np.asarray(self.gains)

    def steady_state(self, pwm) -> ActuationState:
        """State after holding PWM (n,) for a long time, reached by reeling in from slack (tensions in N)."""
        motor = self.command(pwm)
        return ActuationState(motor=motor, body=motor / self.capstan_ratio)

    def step(self, state: ActuationState, pwm, dt: float) -> ActuationState:
        """Advance the state by dt seconds holding PWM (n,) constant; returns the new state (N)."""
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt must be a finite number >= 0, got {dt!r}")
        target = self.command(pwm)
        alpha = 1.0 if self.lag == 0.0 else 1.0 - math.exp(-dt / self.lag)
        motor = state.motor + (target - state.motor) * alpha
        r = self.capstan_ratio
        body = np.clip(state.body, motor / r, motor * r)
        return ActuationState(motor=motor, body=body)

    def simulate(self, pwm, dt: float, state: ActuationState | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Run a PWM series (N, n) sampled every dt s; returns (motor, body) tensions, each (N, n) in N.

        Without ``state`` the run starts from the steady state of the first sample.
        """
        pwm = self._check_pwm(pwm)
        if pwm.ndim != 2 or pwm.shape[0] < 1:
            raise ValueError(f"pwm must be (N, {self.n_motors}) with N >= 1, got shape {pwm.shape}")
        start = 0
        if state is None:
            state, start = self.steady_state(pwm[0]), 1
        motor = np.empty_like(pwm)
        body = np.empty_like(pwm)
        motor[0], body[0] = state.motor, state.body
        for k in range(start, pwm.shape[0]):
            state = self.step(state, pwm[k], dt)
            motor[k], body[k] = state.motor, state.body
        return motor, body
