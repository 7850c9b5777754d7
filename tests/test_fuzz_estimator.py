"""Points that do not determine the tip force (too few, collinear along the base tangent, identical) must
give ``converged=False`` with the reason, for every estimator (issue #15); points that determine part of it
give that part, and the rest back at the prior with the prior's spread (never a confident guess).
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cosserat
from cosserat import TendonRobot, pcc, prbm

ROBOT = TendonRobot()
ESTIMATORS = {"cosserat": cosserat.estimate_tip_force, "pcc": pcc.estimate_tip_force,
              "prbm": prbm.estimate_tip_force}


def _not_determined(est):
    assert not est.converged, f"converged with F = {est.force}"
    assert est.message and est.message != "converged"


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_three_points_along_the_axis(name):
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [0.0, 0.0, 0.10]])
    _not_determined(ESTIMATORS[name](ROBOT, np.zeros(4), pts))        # was: converged, Fz = 28.5 N


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_identical_points(name):
    pts = np.tile([[0.0, 0.0, 0.001]], (40, 1))
    _not_determined(ESTIMATORS[name](ROBOT, [1.0, 0, 0, 0], pts))     # was (PRB): converged to F = 0


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_points_collinear_with_the_base_tangent_over_part_of_the_rod(name):
    # a straight, slack rod seen over its first 8 cm: no lateral force (it would bend what is seen), and
    # nothing about the axial one (the tip is not seen): that part must come back at the prior, with its spread
    pts = np.stack([np.zeros(20), np.zeros(20), np.linspace(0.0, 0.08, 20)], axis=1)
    prior = cosserat.ForcePrior.isotropic(0.5)
    noise = cosserat.PointNoise.isotropic(2e-4)
    est = ESTIMATORS[name](ROBOT, np.zeros(4), pts, noise=noise, prior=prior)
    assert est.converged, est.message
    assert np.all(np.abs(est.force[:2]) <= 2 * est.std[:2]) and np.all(est.std[:2] < 0.05)
    assert abs(est.force[2]) < 0.05 and est.std[2] > 0.8 * 0.5     # undetermined: the prior, not a guess


@settings(max_examples=10, deadline=None)
@given(name=st.sampled_from(list(ESTIMATORS)), m=st.integers(3, 6), spread=st.floats(0.0, 1e-6))
def test_a_few_nearly_coincident_points(name, m, spread):
    rng = np.random.default_rng(m)
    pts = np.array([0.0, 0.0, 0.0005]) + spread * rng.standard_normal((m, 3))
    _not_determined(ESTIMATORS[name](ROBOT, [0.5, 0, 0, 0], pts))


def test_points_of_a_real_shape_still_converge():
    """The control case (not pending): a bent rod's centreline determines the force."""
    truth = cosserat.solve_forward(ROBOT, [1.0, 0, 0, 0], tip_force=(0.05, 0.0, 0.0))
    est = cosserat.estimate_tip_force(ROBOT, [1.0, 0, 0, 0], truth.at(np.linspace(0, ROBOT.length, 30)))
    assert est.converged and np.allclose(est.force, (0.05, 0.0, 0.0), atol=1e-4)


# ------------------------------------------------------------------ many points: bounded cost
def test_average_points_keeps_the_ends_and_counts_every_point():
    from cosserat.noise import MAX_FIT_POINTS, average_points
    truth = cosserat.solve_forward(ROBOT, [1.0, 0, 0, 0])
    pts = truth.at(np.linspace(0, ROBOT.length, 5000))
    red, counts = average_points(pts)
    assert len(red) <= MAX_FIT_POINTS and counts.sum() == 5000
    np.testing.assert_array_equal(red[[0, -1]], pts[[0, -1]])
    assert counts[0] == counts[-1] == 1
    # means of short stretches of a smooth curve lie on it (sagitta of a 0.75 mm stretch: well below 1 µm;
    # the polyline's points are 30 µm apart)
    dist = np.min(np.linalg.norm(red[:, None] - pts[None], axis=2), axis=1)
    assert dist.max() < 1.6e-5
    small = pts[:: 50]
    same, none = average_points(small)
    assert none is None and np.array_equal(same, small)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_twenty_thousand_points_estimate(name):
    """20 000 noisy points (was: a 20 000 x 20 000 kernel, MemoryError) give the model's force on the exact shape."""
    truth = cosserat.solve_forward(ROBOT, [2.0, 0, 0, 0], tip_force=(0.1, -0.05, 0.0))
    exact = ESTIMATORS[name](ROBOT, [2.0, 0, 0, 0], truth.at(np.linspace(0, ROBOT.length, 100)))
    rng = np.random.default_rng(3)
    pts = truth.at(np.linspace(0, ROBOT.length, 20000)) + rng.normal(0, 3e-4, (20000, 3))
    pts[0] = 0.0
    est = ESTIMATORS[name](ROBOT, [2.0, 0, 0, 0], pts)
    assert est.converged, est.message
    assert est.n_points == 20000
    assert 2e-4 < est.residual < 8e-4            # RMS over all 20 000 points: the 0.3 mm noise (x sqrt 3 in 3-D)
    lateral = np.abs(est.force[:2] - exact.force[:2])
    assert np.all(lateral < 0.01), (est.force, exact.force)


def test_more_points_than_the_limit_are_refused():
    from cosserat.noise import MAX_POINTS
    pts = np.zeros((MAX_POINTS + 1, 3))
    pts[:, 2] = np.linspace(0, ROBOT.length, MAX_POINTS + 1)
    with pytest.raises(ValueError, match=r"points: .*exceed the limit of 100000"):
        cosserat.estimate_tip_force(ROBOT, np.zeros(4), pts)
