"""The calibrated physics pipeline of a dataset, as ``compare.run`` calibrates it, for the benchmarks."""
from __future__ import annotations

from compare import physics
from compare.methods.physics import MODELS
from compare.views import ViewSpec, Views


def calibrated(ds, config, model: str = "cosserat"):
    """Dataset + RunConfig -> (views, shared rig calibration, the model's estimate_tip_force, its error model),
    all fitted on the training split seen through the run's default backends."""
    train = ds.split("train")
    views = Views(ViewSpec(), ds.meta, train)
    shared = physics.calibrate([views.wrap(s) for s in train], ds.meta, config, views.label)
    estimator, side = MODELS[model]
    errors = physics.calibrate_model(shared, model, side(shared.robot), estimator, config, views.label)
    return views, shared, estimator, errors
