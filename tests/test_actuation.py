"""PWM -> tension map and its calibration from contact-free frames."""
import math
import numpy as np
import pytest

from cosserat import CalibrationFrame, PWMTensionMap, TendonRobot, calibrate_rig, solve_forward
from cosserat.actuation import first_order_lag


def test_deadband_gain_saturation():
    m = PWMTensionMap(np.array([10.0, 0]), np.array([0.1, 0.2]), np.array([5.0, 1.0]))
    tau = m.tensions([[5.0, 3.0], [30.0, 100.0]])
    np.testing.assert_allclose(tau, [[0.0, 0.6], [2.0, 1.0]])


def test_capstan_friction_is_a_play_operator():
    m = PWMTensionMap(np.zeros(1), np.ones(1), np.full(1, np.inf), hysteresis=0.2)
    tau = m.tensions(np.array([[1.0], [2.0], [2.0], [1.9], [1.0], [1.2]]))[:, 0]
    lo, hi = np.exp(-0.2), np.exp(0.2)
    assert tau[0] == pytest.approx(1.0 * lo)       # reached by winding in
    assert tau[1] == pytest.approx(2.0 * lo)       # winding in: the sheath holds part of the motor's pull
    assert tau[2] == pytest.approx(2.0 * lo)       # at rest the cable sticks
    assert tau[3] == pytest.approx(2.0 * lo)       # a small reversal stays inside the friction band
    assert tau[4] == pytest.approx(1.0 * hi)       # paying out: the sheath holds the body tension up
    assert tau[5] == pytest.approx(1.0 * hi)       # reversal again: stuck until 1.2 e^-h exceeds it
    # the body tension never leaves the band [m e^-h, m e^h] around the motor-side tension
    pwm = np.abs(np.cumsum(np.random.default_rng(0).normal(size=(200, 1)), axis=0))
    body = m.tensions(pwm)
    assert np.all(body >= pwm * lo - 1e-12) and np.all(body <= pwm * hi + 1e-12)


def test_lag_is_exact_for_the_input_its_hold_describes():
    t, tc = np.array([0.0, 0.2, 0.4]), 0.2
    # a step right after the first sample, logged at the samples after it ("current") or at its own ("previous")
    step = first_order_lag(np.array([[0.0], [1.0], [1.0]]), t, tc, hold="current")
    assert step[2, 0] == pytest.approx(1 - np.exp(-2.0))
    late = first_order_lag(np.array([[0.0], [1.0], [1.0]]), t, tc, hold="previous")
    assert late[1, 0] == 0.0 and late[2, 0] == pytest.approx(1 - np.exp(-1.0))
    # a ramp u = s (a continuously varying drive sampled at the frames): y = s - tc (1 - exp(-s / tc))
    s = np.linspace(0.0, 1.0, 6)
    ramp = first_order_lag(s[:, None], s, tc)
    assert np.allclose(ramp[:, 0], s - tc * (1 - np.exp(-s / tc)), atol=1e-12)
    with pytest.raises(ValueError, match="time"):
        PWMTensionMap(np.zeros(1), np.ones(1), np.ones(1), time_constant=0.1).tensions([[1.0]])
    with pytest.raises(ValueError, match="hold"):
        PWMTensionMap(np.zeros(1), np.ones(1), np.ones(1), hold="cubic")


def _free_frames(points):
    """CalibrationFrames of the observed (not None) contact-free centrelines, indexed by their PWM row."""
    return [CalibrationFrame(k, p) for k, p in enumerate(points) if p is not None]


def test_calibration_recovers_gain_and_deadband_from_free_shapes():
    robot = TendonRobot()
    truth = PWMTensionMap(np.array([10.0, 15.0, 12.0, 8.0]), np.array([0.03, 0.025, 0.035, 0.03]),
                          np.full(4, np.inf))
    rng = np.random.default_rng(3)
    pwm = rng.uniform(0, 120, (14, 4))
    pwm[rng.uniform(size=(14, 4)) < 0.4] = 0.0      # antagonists often slack, as in a real rig
    pts = [solve_forward(robot, t).at(np.linspace(0, robot.length, 25)) for t in truth.static(pwm)]
    rep = calibrate_rig(robot, pwm, _free_frames(pts), PWMTensionMap.linear(4, 0.02), measure_noise=False)
    assert rep.converged, rep.message
    np.testing.assert_allclose(rep.tension_map.gain, truth.gain, rtol=1e-3)
    np.testing.assert_allclose(rep.tension_map.deadband, truth.deadband, atol=0.05)
    assert rep.rms < 1e-7


def test_calibration_recovers_hysteresis_and_lag_from_sequences():
    robot = TendonRobot()
    truth = PWMTensionMap(np.array([10.0, 15.0, 12.0, 8.0]), np.array([0.03, 0.025, 0.035, 0.03]),
                          np.full(4, np.inf), hysteresis=0.15, time_constant=0.12)
    rng = np.random.default_rng(4)
    t = np.arange(12) * 0.2                                   # 5 Hz, as the rig
    pwm = np.concatenate([np.clip(60 + 70 * np.sin(np.pi * t[:, None] + rng.uniform(0, 2 * np.pi, 4)), 0, None)
                          for _ in range(2)])
    times, labels = np.concatenate([t, t]), np.repeat([0, 1], len(t))
    tau = np.concatenate([truth.tensions(pwm[:12], t), truth.tensions(pwm[12:], t)])
    s = np.linspace(0, robot.length, 20)
    # every other frame observed: the unobserved ones still drive the lag and the winding direction
    pts = [solve_forward(robot, x).at(s) if k % 2 == 0 else None for k, x in enumerate(tau)]
    fit = dict(time=times, fit_hysteresis=True, fit_time_constant=True, max_iterations=30)
    rep = calibrate_rig(robot, pwm, _free_frames(pts), PWMTensionMap.linear(4, 0.02), sequence=labels,
                        measure_noise=False, **fit)
    assert rep.converged, rep.message
    assert rep.n_frames == 12
    np.testing.assert_allclose(rep.tension_map.gain, truth.gain, rtol=1e-4)
    np.testing.assert_allclose(rep.tension_map.deadband, truth.deadband, atol=1e-3)
    assert rep.tension_map.hysteresis == pytest.approx(0.15, abs=1e-5)
    assert rep.tension_map.time_constant == pytest.approx(0.12, rel=1e-4)
    assert rep.rms < 1e-8
    # read as one sequence, the second run inherits the first one's history: the model no longer fits
    fit["time"] = np.concatenate([t, t + 12 * 0.2])
    one = calibrate_rig(robot, pwm, _free_frames(pts), PWMTensionMap.linear(4, 0.02), measure_noise=False, **fit)
    assert one.rms > 1e3 * max(rep.rms, 1e-12)


def test_calibration_input_checks():
    robot = TendonRobot()
    frames = [CalibrationFrame(k, np.linspace([0, 0, 0], [0, 0, 0.15], 5)) for k in range(3)]
    with pytest.raises(ValueError, match="pwm"):
        calibrate_rig(robot, np.zeros((3, 3)), frames, PWMTensionMap.linear(4, 0.1))
    with pytest.raises(ValueError, match="at least 2 frames"):
        calibrate_rig(robot, np.ones((3, 4)), frames[:1], PWMTensionMap.linear(4, 0.1))
    with pytest.raises(ValueError, match="time"):
        calibrate_rig(robot, np.zeros((3, 4)), frames, PWMTensionMap.linear(4, 0.1), fit_time_constant=True)
    with pytest.raises(ValueError, match="sequence"):
        calibrate_rig(robot, np.zeros((3, 4)), frames, PWMTensionMap.linear(4, 0.1), sequence=[0, 1])
    with pytest.raises(ValueError, match="CalibrationFrame"):
        calibrate_rig(robot, np.ones((3, 4)), [np.zeros((5, 3))] * 3, PWMTensionMap.linear(4, 0.1))
    with pytest.raises(ValueError, match="start near the base"):
        calibrate_rig(robot, np.ones((3, 4)), [CalibrationFrame(0, np.full((5, 3), 0.1))] * 2,
                      PWMTensionMap.linear(4, 0.1))
    with pytest.raises(ValueError, match="gain"):
        PWMTensionMap(np.zeros(2), np.array([-1.0, 1.0]), np.ones(2))


def _reference_map(m: PWMTensionMap, pwm, time):
    """The map's three stages written out element by element in plain Python (the module docstring's formulas)."""
    T, n = pwm.shape
    out = np.empty((T, n))
    for i in range(n):
        static = [min(m.pretension + m.gain[i] * m.pwm_scale * (max(p - m.deadband[i], 0.0) / m.pwm_scale)
                      ** m.exponent, m.saturation[i]) for p in pwm[:, i]]
        lag = [static[0]]
        for k in range(1, T):
            dt = max(time[k] - time[k - 1], 0.0)
            a = math.exp(-dt / m.time_constant)
            if m.hold == "previous":
                lag.append(a * lag[-1] + (1 - a) * static[k - 1])
            elif m.hold == "linear" and dt > 0:
                ramp = (a - m.time_constant / dt * (1 - a)) * (static[k] - static[k - 1])
                lag.append(a * lag[-1] + (1 - a) * static[k] + ramp)
            else:
                lag.append(a * lag[-1] + (1 - a) * static[k])
        body = [lag[0] * math.exp(-m.hysteresis)]
        for k in range(1, T):
            body.append(min(max(body[-1], lag[k] * math.exp(-m.hysteresis)), lag[k] * math.exp(m.hysteresis)))
        out[:, i] = body
    return out


@pytest.mark.parametrize("hold", ["linear", "previous", "current"])
def test_many_sequences_through_the_map_at_once_are_each_sequence_through_it(hold):
    rng = np.random.default_rng(3)
    m = PWMTensionMap(rng.uniform(0, 20, 3), rng.uniform(0.005, 0.03, 3), np.array([np.inf, 2.0, np.inf]),
                      hysteresis=0.2, time_constant=0.15, exponent=1.2, pwm_scale=100.0, hold=hold)
    pwm = rng.uniform(0, 120, (5, 9, 3))
    time = np.cumsum(rng.choice([0.0, 0.1, 0.2, 0.35], (5, 9)), axis=1)     # uneven steps, repeated stamps
    batch = m.tensions_batch(pwm, time)
    for r in range(5):
        np.testing.assert_allclose(batch[r], _reference_map(m, pwm[r], time[r]), rtol=1e-12, atol=1e-15)
        assert np.array_equal(batch[r], m.tensions(pwm[r], time[r]))      # the rows do not change each other's rounding
    with pytest.raises(ValueError, match="must not decrease"):
        m.tensions_batch(pwm, time[:, ::-1])
    with pytest.raises(ValueError, match="time"):
        m.tensions_batch(pwm, time[:, :-1])
