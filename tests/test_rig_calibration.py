"""cosserat.calibrate_rig on frames that mostly carry a known tip force (a contact-heavy rig)."""
from dataclasses import replace

import numpy as np
import pytest

from cosserat import CalibrationFrame, PWMTensionMap, TendonRobot, calibrate_rig, solve_forward

CAMERA = (0.3, -0.2, 0.1)      # m in B: the residuals weighed per view direction, as a rig's calibration does


def _loaded_rig(n_free: int, n_loaded: int, factor: float = 0.92, seed: int = 5, motor0=None):
    """Frames of a rod whose modulus is ``factor`` x the declared one: n_free contact-free frames and n_loaded
    frames with known lateral tip forces (exact centrelines), and the PWM history they come from. ``motor0``
    (PWM (T,) -> tension (T,) N) replaces motor 0's map."""
    declared = TendonRobot()
    truth = replace(declared, youngs_modulus=declared.youngs_modulus * factor)
    true_map = PWMTensionMap(np.array([10.0, 15.0, 12.0, 8.0]), np.array([0.03, 0.025, 0.035, 0.03]),
                             np.full(4, np.inf))
    rng = np.random.default_rng(seed)
    n = n_free + n_loaded
    pwm = rng.uniform(20, 120, (n, 4))
    pwm[rng.uniform(size=(n, 4)) < 0.4] = 0.0
    s = np.linspace(0, declared.length, 25)
    frames = []
    tensions = true_map.static(pwm)
    if motor0 is not None:
        tensions[:, 0] = motor0(pwm[:, 0])
    for k, tau in enumerate(tensions):
        F = np.zeros(3) if k < n_free else np.append(rng.uniform(-0.4, 0.4, 2), rng.uniform(-0.1, 0.1))
        frames.append(CalibrationFrame(k, solve_forward(truth, tau, tip_force=F).at(s), F))
    return declared, truth, pwm, frames


def test_the_modulus_is_recovered_from_mostly_loaded_frames():
    # 2 contact-free frames, 10 with known forces: the map fitted at the declared modulus would absorb its
    # 8 % error into the gains; fitted together, the known forces fix it (exactly: the centrelines here are exact)
    declared, truth, pwm, frames = _loaded_rig(2, 10)
    cal = calibrate_rig(declared, pwm, frames, PWMTensionMap.linear(4, 0.02), fit_modulus=True,
                        measure_noise=False, max_iterations=30, camera_B=CAMERA)
    assert cal.converged, cal.message
    assert cal.robot.youngs_modulus == pytest.approx(truth.youngs_modulus, rel=1e-4)
    np.testing.assert_allclose(cal.tension_map.gain, [0.03, 0.025, 0.035, 0.03], rtol=1e-4)
    assert cal.rms < 1e-7


def test_contact_free_frames_alone_leave_the_modulus_at_its_declared_value():
    # shapes of an unloaded rod depend on tau / E only: without a known force nothing moves the modulus
    declared, _, pwm, frames = _loaded_rig(6, 0)
    cal = calibrate_rig(declared, pwm, frames, PWMTensionMap.linear(4, 0.02), fit_modulus=True,
                        measure_noise=False, camera_B=CAMERA)
    assert cal.converged, cal.message
    assert cal.robot.youngs_modulus == declared.youngs_modulus


def test_a_bound_is_a_constraint_of_the_step():
    # a quadratic cost whose unconstrained minimum has θ0 < 0, from θ0 = 0 (at its bound): the step holds θ0 and
    # minimises over θ1 given θ0 = 0 (the KKT point), where clipping the free step would not
    from cosserat.map_fit import bounded_step
    H = np.array([[2.0, 1.0], [1.0, 2.0]])
    target = np.array([-1.0, 1.0])                 # cost (θ - target)ᵀ H (θ - target) / 2
    theta = np.zeros(2)
    g = H @ (theta - target)
    step, free = bounded_step(H, g, 1e-12, np.diag(H), theta, bounded=1)
    assert free.tolist() == [False, True] and step[0] == 0.0
    assert step[1] == pytest.approx(target[1] + H[1, 0] * target[0] / H[1, 1])      # argmin over θ1 at θ0 = 0
    cost = lambda th: 0.5 * (th - target) @ H @ (th - target)
    clipped = np.maximum(theta - np.linalg.solve(H, g), [0.0, -np.inf])
    assert cost(theta + step) < cost(clipped)
    # away from the bound, or pulled inwards, nothing is held
    for th in (np.array([5.0, 0.0]), np.zeros(2)):
        gi = H @ (th - np.array([1.0, 1.0]))
        s, f = bounded_step(H, gi, 1e-12, np.diag(H), th, bounded=1)
        assert f.all()
        np.testing.assert_allclose(th + s, [1.0, 1.0], atol=1e-9)


def test_a_motor_whose_data_ask_for_a_negative_deadband_converges_at_zero():
    # motor 0 pulls from its first PWM step (tension 0.03 (pwm + 10) N above 0): the best map has its deadband
    # at the bound 0, and the fit must converge there rather than creep along a clipped step
    robot, _, pwm, frames = _loaded_rig(16, 0, factor=1.0, motor0=lambda p: np.where(p > 0, 0.03 * (p + 10.0), 0.0))
    cal = calibrate_rig(robot, pwm, frames, PWMTensionMap.linear(4, 0.02, deadband=10.0), measure_noise=False,
                        max_iterations=15, camera_B=CAMERA)
    assert cal.converged, cal.message
    assert cal.tension_map.deadband[0] == 0.0
    np.testing.assert_allclose(cal.tension_map.gain[1:], [0.025, 0.035, 0.03], rtol=0.05)   # the others' gains


def test_the_predicted_decrease_is_scale_free():
    # a residual whose Jacobian columns differ by 1e7 in scale (a gain in N/PWM beside a deadband in PWM): the
    # Gauss–Newton decrease gᵀH⁻¹g is the squared norm of r's projection on J's columns, whatever their units
    from cosserat.map_fit import predicted_decrease
    rng = np.random.default_rng(2)
    J = rng.normal(size=(50, 4)) * np.array([1e4, 1e4, 1e-3, 1e-3])
    r = rng.normal(size=50)
    Q, _ = np.linalg.qr(J)
    exact = float(np.sum((Q.T @ r) ** 2))
    H, g = J.T @ J, J.T @ r
    free = np.ones(4, bool)
    assert predicted_decrease(H, g, np.diag(H).copy(), free) == pytest.approx(exact, rel=1e-8)
    held = np.array([True, True, True, False])            # the last parameter held at its bound
    Qh, _ = np.linalg.qr(J[:, held])
    assert predicted_decrease(H, g, np.diag(H).copy(), held) == pytest.approx(float(np.sum((Qh.T @ r) ** 2)), rel=1e-8)


def test_the_whitened_stage_does_not_need_the_final_noise_measurement():
    # whiten=True runs the second, whitened fit without measuring the noise at the result: the same robot and
    # map as a calibration that also measures it, and no noise reported
    declared, _, pwm, frames = _loaded_rig(2, 10)
    rng = np.random.default_rng(1)
    frames = [replace(f, points=f.points + rng.normal(0, 5e-4, f.points.shape)) for f in frames]
    kw = {"fit_modulus": True, "max_iterations": 8, "camera_B": CAMERA}
    full = calibrate_rig(declared, pwm, frames, PWMTensionMap.linear(4, 0.02), measure_noise=True, **kw)
    lean = calibrate_rig(declared, pwm, frames, PWMTensionMap.linear(4, 0.02), measure_noise=False, whiten=True,
                         **kw)
    plain = calibrate_rig(declared, pwm, frames, PWMTensionMap.linear(4, 0.02), measure_noise=False, **kw)
    assert full.noise is not None and lean.noise is None
    assert lean.robot.youngs_modulus == full.robot.youngs_modulus
    np.testing.assert_array_equal(lean.tension_map.gain, full.tension_map.gain)
    assert plain.robot.youngs_modulus != full.robot.youngs_modulus     # the whitened stage moved the fit
