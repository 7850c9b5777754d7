"""cosserat: physics of tendon-driven continuum robots in CasADi.

Forward statics and tip-force estimation with a Cosserat rod (Rucker & Webster 2011 tendon coupling),
a piecewise-constant-curvature model, a pseudo-rigid-body chain (pinocchio), plate contact with friction, and the PWM → tension actuation map.
Units are SI and frames are those of docs/conventions.md.

The three models are built by name, ``model = build_model("pcc", robot, n_segments=4)``, and every entry point
takes one: ``solve_forward(model, tensions, tip_force)`` -> Shape, ``estimate_tip_force(model, tensions,
points, warm_start=...)`` -> ForceEstimate (a TendonRobot in place of a model is the Cosserat rod).
"""
from . import actuation, pcc, prbm
from .actuation import PWMTensionMap
from .calibration import calibrate_rig, measure_noise, CalibrationFrame, RigCalibration
from .models import MODEL_NAMES, RodModel, available_models, build_model, estimator_of, register_model
from .contact import ContactState, Plate, solve_plane_contact
from .estimation import ForcePrior, StatisticalModel, TensionPrior
from .noise import PointNoise, fit_point_noise
from .forward import CosseratModel, solve_forward
from .inverse import estimate_tip_force
from .pcc import PCCModel
from .prbm import PRBModel
from .robot import TendonRobot
from .solution import ForceEstimate, Shape

__all__ = ["TendonRobot", "Shape", "ForceEstimate", "build_model", "RodModel", "CosseratModel", "PCCModel",
           "PRBModel", "MODEL_NAMES", "available_models", "register_model", "solve_forward", "estimate_tip_force",
           "estimator_of", "ContactState", "solve_plane_contact", "Plate", "PointNoise", "fit_point_noise",
           "ForcePrior", "TensionPrior", "StatisticalModel", "PWMTensionMap", "calibrate_rig",
           "CalibrationFrame", "RigCalibration", "measure_noise", "pcc", "prbm", "actuation"]
