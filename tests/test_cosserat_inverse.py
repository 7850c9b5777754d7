"""Tip-force estimation: forward -> inverse round trips, noise, partial views, bad input."""
import numpy as np
import pytest

from cosserat import PointNoise, TendonRobot, estimate_tip_force, solve_forward

ROBOT = TendonRobot()
RNG = np.random.default_rng(42)
CASES = [(RNG.uniform(0, 3, 4), RNG.uniform(-0.3, 0.3, 3)) for _ in range(3)]


def observe(shape, n=40, upto=1.0):
    return shape.at(np.linspace(0, upto * ROBOT.length, n))


@pytest.mark.parametrize("tau, force", CASES)
def test_noise_free_round_trip_recovers_the_force(tau, force):
    truth = solve_forward(ROBOT, tau, tip_force=force)
    est = estimate_tip_force(ROBOT, tau, observe(truth))
    assert est.converged, est.message
    np.testing.assert_allclose(est.force, force, atol=1e-3)       # issue: within 1 mN
    assert np.max(np.abs(est.force - force)) < 1e-6                # in practice far better
    assert est.residual < 1e-9
    np.testing.assert_allclose(est.shape.positions, truth.positions, atol=1e-9)


def test_unknown_arc_lengths_and_uneven_sampling():
    tau, force = CASES[0]
    truth = solve_forward(ROBOT, tau, tip_force=force)
    s = np.sort(RNG.uniform(0, ROBOT.length, 25))
    s[0] = 0.0
    est = estimate_tip_force(ROBOT, tau, truth.at(s))
    assert est.converged
    np.testing.assert_allclose(est.force, force, atol=1e-6)


def test_partial_view_of_the_rod_still_fits():
    tau, force = np.array([2.0, 0, 0, 1.0]), np.array([-0.15, 0.1, 0.0])
    truth = solve_forward(ROBOT, tau, tip_force=force)
    est = estimate_tip_force(ROBOT, tau, observe(truth, 30, upto=0.75))
    assert est.converged
    np.testing.assert_allclose(est.force, force, atol=1e-5)


def test_point_noise_gives_percent_level_lateral_error_and_honest_covariance():
    rng = np.random.default_rng(7)
    errors, stds = [], []
    for tau, force in CASES:
        truth = solve_forward(ROBOT, tau, tip_force=force)
        pts = observe(truth, 50)
        pts[1:] += rng.normal(0, 0.3e-3, pts[1:].shape)
        est = estimate_tip_force(ROBOT, tau, pts)
        assert est.converged
        assert est.residual == pytest.approx(0.3e-3 * np.sqrt(2), rel=0.35)   # normal part of the 3-D noise
        errors.append(est.force - force)
        stds.append(est.std)
    errors, stds = np.array(errors), np.array(stds)
    assert np.sqrt(np.mean(errors[:, :2] ** 2)) < 0.06   # a few percent of 1 N laterally (RMS)
    assert np.all(np.abs(errors) < 5 * stds)             # the covariance explains the error
    assert np.all(stds[:, 2] > stds[:, :2].max(axis=1))  # the axial component is the least observable


def test_warm_start_from_previous_frame():
    tau, force = CASES[1]
    first = estimate_tip_force(ROBOT, tau, observe(solve_forward(ROBOT, tau, tip_force=force)))
    nxt = force + np.array([0.01, -0.01, 0.005])
    pts = observe(solve_forward(ROBOT, tau, tip_force=nxt))
    warm = estimate_tip_force(ROBOT, tau, pts, warm_start=first)
    cold = estimate_tip_force(ROBOT, tau, pts)
    assert warm.converged and warm.iterations <= cold.iterations
    np.testing.assert_allclose(warm.force, nxt, atol=1e-6)


def test_non_convergence_is_flagged():
    tau, force = CASES[2]
    pts = observe(solve_forward(ROBOT, tau, tip_force=force))
    est = estimate_tip_force(ROBOT, tau, pts, max_iterations=1)
    assert not est.converged
    assert est.message


@pytest.mark.parametrize("points, match", [
    (np.zeros((2, 3)), "at least 3"), (np.zeros((5, 2)), r"shape \(M, 3\)"),
    (np.full((5, 3), np.nan), "finite"), (np.array([[0, 0, 0.1], [0, 0, 0.12], [0, 0, 0.15]]), "near the base"),
])
def test_bad_points(points, match):
    with pytest.raises(ValueError, match=match):
        estimate_tip_force(ROBOT, np.zeros(4), points)


def test_bad_tensions_and_warm_start():
    pts = observe(solve_forward(ROBOT, np.zeros(4)))
    with pytest.raises(ValueError, match="tensions"):
        estimate_tip_force(ROBOT, [-1, 0, 0, 0], pts)
    with pytest.raises(ValueError, match="warm_start"):
        estimate_tip_force(ROBOT, np.zeros(4), pts, warm_start="previous")


def test_an_uncertain_end_keeps_a_too_long_reconstruction_from_biasing_the_axial_force():
    tau, force = np.array([2.0, 0.0, 0.0, 0.5]), np.array([-0.1, 0.05, -0.05])
    truth = solve_forward(ROBOT, tau, tip_force=force)
    pts = observe(truth, 40)
    tangent = truth.tangents[-1] / np.linalg.norm(truth.tangents[-1])
    pts = np.vstack([pts, pts[-1] + 0.002 * tangent])          # the reconstruction overshoots the tip by 2 mm
    trusting = estimate_tip_force(ROBOT, tau, pts, noise=PointNoise.isotropic(1e-4))
    sceptical = estimate_tip_force(ROBOT, tau, pts, noise=PointNoise(lateral_white=1e-4, depth_white=1e-4,
                                                                       end_std=3e-3))
    assert sceptical.converged
    err = np.abs(sceptical.force - force)
    assert np.linalg.norm(err) < 5e-3
    assert np.all(err <= 2 * sceptical.std)                    # and its covariance says how little it knows
    assert sceptical.std[2] > 10 * sceptical.std[:2].max()     # about the axial force above all
    # a model that trusts the ends reads the 2 mm as an axial force of the order of EA * 2 mm / L
    assert np.linalg.norm(trusting.force - force) > 100 * np.linalg.norm(err)
