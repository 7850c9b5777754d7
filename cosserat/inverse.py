"""Inverse statics of any rod model: the tip force that makes the model match an observed centreline.

The model supplies its model side (shooting residual or virtual-work balance, centreline and derivatives;
see :mod:`cosserat.models`); the statistical estimate itself — noise model, priors, plate contact,
uncertainty — is the shared estimator of :mod:`cosserat.estimation`, the same for every model.
"""
from __future__ import annotations

from .models import RodModel, as_model
from .robot import TendonRobot
from .solution import ForceEstimate


def estimate_tip_force(model: RodModel | TendonRobot, tensions, points, *, warm_start=None, n_steps: int | None = None,
                       **options) -> ForceEstimate:
    """Tip force (3,) N in B that makes ``model`` under tensions (n,) N match ordered points (M, 3) m in B.

    ``model`` is any model of :func:`cosserat.build_model`, or a TendonRobot: the Cosserat rod at ``n_steps``
    RK4 steps (default 20). The points run base → tip with unknown arc lengths (matched by closest point; a
    partial view is fine). ``warm_start`` takes the previous frame's estimate (or Shape) of the same model.
    The estimate is the MAP of :mod:`cosserat.estimation`; ``options`` are its keyword options: ``noise``
    a PointNoise (default: independent errors whose scale is estimated from the fit's own residual),
    ``prior`` a ForcePrior (default isotropic, std 3 EI/L²), ``tension_prior`` a TensionPrior (default: the
    tensions are exact), ``plate`` a cosserat.Plate (contact and free hypotheses compared by their evidence;
    ``contact_probability`` the prior probability of contact), ``tip_observed`` True when the last point is
    the tip centre itself (not an occluded end), ``max_iterations``; or ``statistics``, a
    StatisticalModel holding noise, priors, plate and contact probability in one object. The result carries the posterior
    covariance (N²) and ``converged``; a failed fit says why in ``message``.

    Example
    -------
    >>> import numpy as np
    >>> from cosserat import solve_forward
    >>> robot = TendonRobot()
    >>> truth = solve_forward(robot, [2.0, 0, 0, 0], tip_force=(0.1, -0.05, 0.0))
    >>> est = estimate_tip_force(robot, [2.0, 0, 0, 0], truth.at(np.linspace(0, robot.length, 30)))
    >>> bool(est.converged and np.allclose(est.force, (0.1, -0.05, 0.0), atol=1e-6))
    True
    """
    return as_model(model, n_steps=n_steps).estimate(tensions, points, warm_start=warm_start, **options)
