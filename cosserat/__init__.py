"""cosserat: physics of tendon-driven continuum robots in CasADi.

Forward statics and tip-force estimation with a Cosserat rod (Rucker & Webster 2011 tendon coupling),
a piecewise-constant-curvature model, a pseudo-rigid-body chain (pinocchio), plate contact with friction, and the PWM → tension actuation map.
Units are SI and frames are those of docs/conventions.md.
"""
from . import actuation, pcc, prbm
from .actuation import PWMTensionMap
from .calibration import calibrate_rig, measure_noise, CalibrationFrame, RigCalibration
from .models import MODEL_NAMES, estimator_of, model_side
from .contact import ContactState, Plate, solve_plane_contact
from .estimation import ForcePrior, StatisticalModel, TensionPrior
from .noise import PointNoise, fit_point_noise
from .forward import solve_forward
from .inverse import estimate_tip_force
from .robot import TendonRobot
from .solution import ForceEstimate, Shape

__all__ = ["TendonRobot", "Shape", "ForceEstimate", "solve_forward", "estimate_tip_force", "ContactState",
           "solve_plane_contact", "Plate", "PointNoise", "fit_point_noise", "ForcePrior", "TensionPrior", "StatisticalModel", "PWMTensionMap",
           "calibrate_rig", "CalibrationFrame", "RigCalibration", "measure_noise", "MODEL_NAMES", "estimator_of",
           "model_side", "pcc", "prbm", "actuation"]
