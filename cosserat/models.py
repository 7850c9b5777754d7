"""The three rod models by name: their tip-force estimator and the estimator side that the calibration needs.

``"cosserat"`` (the Cosserat rod, :func:`cosserat.estimate_tip_force`), ``"pcc"`` (piecewise constant
curvature, :mod:`cosserat.pcc`) and ``"prbm"`` (pseudo-rigid-body chain, :mod:`cosserat.prbm`); each
estimator takes the same arguments and returns a ForceEstimate.
"""
from __future__ import annotations

MODEL_NAMES = ("cosserat", "pcc", "prbm")


def _check(name) -> str:
    if not isinstance(name, str) or name not in MODEL_NAMES:
        raise ValueError(f"model must be one of {MODEL_NAMES}, got {name!r}")
    return name


def estimator_of(name: str):
    """The estimate_tip_force function of a rod model name ("cosserat" | "pcc" | "prbm")."""
    _check(name)
    if name == "cosserat":
        from .inverse import estimate_tip_force
        return estimate_tip_force
    if name == "pcc":
        from .pcc import estimate_tip_force
        return estimate_tip_force
    from .prbm import estimate_tip_force
    return estimate_tip_force


def model_side(model, robot=None):
    """The estimator side (the model's equilibrium and shape at given loads) of a model name at a TendonRobot,
    or ``model`` itself when it is already a side (has ``equilibrium``)."""
    if hasattr(model, "equilibrium"):
        return model
    _check(model)
    from .robot import TendonRobot
    if not isinstance(robot, TendonRobot):
        raise ValueError(f"robot must be a TendonRobot when model is a name, got {type(robot).__name__}")
    if model == "cosserat":
        from .inverse import CosseratSide
        return CosseratSide(robot)
    if model == "pcc":
        from . import pcc
        return pcc.PCCSide(pcc.pcc_problem(robot))
    from . import prbm
    return prbm.PRBSide(prbm.prb_chain(robot))
