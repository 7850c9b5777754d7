"""cosserat.calibrate_rig on frames that mostly carry a known tip force (a contact-heavy rig)."""
from dataclasses import replace

import numpy as np
import pytest

from cosserat import CalibrationFrame, PWMTensionMap, TendonRobot, calibrate_rig, solve_forward

CAMERA = (0.3, -0.2, 0.1)      # m in B: the residuals weighed per view direction, as a rig's calibration does


def _loaded_rig(n_free: int, n_loaded: int, factor: float = 0.92, seed: int = 5):
    """Frames of a rod whose modulus is ``factor`` x the declared one: n_free contact-free frames and n_loaded
    frames with known lateral tip forces (exact centrelines), and the PWM history they come from."""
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
    for k, tau in enumerate(true_map.static(pwm)):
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
