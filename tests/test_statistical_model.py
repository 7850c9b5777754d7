"""cosserat.StatisticalModel: the estimator's statistical model as one object, or its parts, not both."""
import numpy as np
import pytest

import cosserat
from cosserat import ForcePrior, StatisticalModel, TendonRobot, estimate_tip_force, solve_forward


def test_the_model_as_one_object_gives_the_estimate_of_its_parts():
    robot = TendonRobot()
    tau = [1.5, 0.0, 0.0, 0.3]
    pts = solve_forward(robot, tau, tip_force=(0.08, -0.03, 0.0)).at(np.linspace(0, robot.length, 25))
    pts = pts + np.random.default_rng(2).normal(0.0, 2e-4, pts.shape)
    prior = ForcePrior.isotropic(0.3)
    noise = cosserat.PointNoise.isotropic(2e-4)
    by_parts = estimate_tip_force(robot, tau, pts, prior=prior, noise=noise)
    as_one = estimate_tip_force(robot, tau, pts, statistics=StatisticalModel(noise=noise, prior=prior))
    assert by_parts.converged and as_one.converged
    np.testing.assert_array_equal(as_one.force, by_parts.force)
    np.testing.assert_array_equal(as_one.covariance, by_parts.covariance)
    wider = estimate_tip_force(robot, tau, pts, statistics=StatisticalModel(noise=noise.scaled(3.0), prior=prior))
    assert np.all(wider.std > as_one.std)                 # the object's noise is the one the estimate uses
    with pytest.raises(ValueError, match="not both"):
        estimate_tip_force(robot, tau, pts, statistics=StatisticalModel(prior=prior), noise=noise)


@pytest.mark.parametrize("kw, match", [({"prior": 1.0}, "prior must be a ForcePrior"),
                                       ({"contact_probability": 1.0}, "contact_probability"),
                                       ({"plate": "plate"}, "plate must be a Plate")])
def test_a_malformed_model_is_refused_naming_its_part(kw, match):
    with pytest.raises(ValueError, match=match):
        StatisticalModel(**kw)
