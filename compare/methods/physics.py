"""The physics methods: monocular reconstruction -> calibrated rig model -> the shared MAP estimator.

One class, :class:`PhysicsMethod`, configured by what it is fed: the rod model (Cosserat, PCC, PRB), where
the centreline comes from (the run's reconstruction, or the ground truth), where the tensions come from
(the calibrated PWM map, or the recorded truth) and which views (the run's backends, or ground-truth masks
and metric depth). The estimators proper are ``cosserat``, ``pcc`` and ``prbm``; the others are
diagnostic bounds, marked † in the tables.
"""
from __future__ import annotations

import copy
from dataclasses import replace
from functools import partial

import numpy as np

import cosserat as rod
import softforce
from cosserat import prbm as prb_model
from softforce import sensor as sf_sensor
from softforce.calibration import truth_frames

from .. import physics
from ..method import InputTypes, Method, Prediction
from ..registry import register
from softforce.views import ORACLE


class PhysicsMethod(Method):
    """A rod model's tip-force estimate on a rig calibrated from the training split.

    Class switches: ``model`` (a name ``cosserat.build_model`` takes: "cosserat" | "pcc" | "prbm" | one
    registered with ``cosserat.register_model``), ``shape_source`` ("reconstruction" | "truth"),
    ``tension_source`` ("map" | "truth"), ``robot_source`` ("calibrated" | "declared"), ``views`` (None:
    the run's backends; a ViewSpec otherwise).
    """

    family = "physics"
    uses_physics = True           # calibrated on the physics pipeline (compare.cells.PHYSICS_VERSION)
    inputs = InputTypes(multi_inputs=True, pwm_info=True, time_series=False)
    sensor = "Monocular-vision (mask + depth) + PWM"
    model = "cosserat"
    shape_source = "reconstruction"
    tension_source = "map"
    robot_source = "calibrated"

    def fit(self, train, meta):
        """Calibrate the rig model and this rod model's error model on the training split (shared per run)."""
        super().fit(train, meta)
        need = [k for k, on in (("centreline", self.shape_source == "truth"),
                                ("tension", self.tension_source == "truth")) if on]
        for seq in train[:1]:
            missing = [k for k in need if k not in seq.keys()]
            if missing:
                raise ValueError(f"{self.name} needs ground-truth {missing} arrays; the dataset has none")
        self.label_views = getattr(getattr(train[0], "views", None), "label", "raw") if train else "raw"
        self.shared = physics.calibrate(train, meta, self.config, self.label_views)
        estimator, side = rod.estimator_of(self.model), partial(rod.build_model, self.model)
        self.estimator = estimator
        self.robot = self.shared.robot if self.robot_source == "calibrated" else self.shared.rig.robot
        self.errors = physics.calibrate_model(self.shared, self.model, side(self.shared.robot), estimator,
                                              self.config, self.label_views)
        if self.shape_source == "truth":
            # the true centreline: its error model (the datasheet rod's misfit) measured on true training
            # centrelines with their true tensions, checked on others, like every physics row's
            self.errors = physics.calibrate_model(self.shared, f"{self.model}-truth", side(self.robot),
                                                  estimator, self.config, self.label_views,
                                                  frames=_true_frames(train, self.config), robot=self.robot)
        if self.tension_source == "truth":
            self.errors = replace(self.errors, tension_prior=None)
        depth = getattr(getattr(getattr(train[0], "views", None), "spec", None), "depth", "oracle") if train else "oracle"
        self.pipeline = sf_sensor.from_calibration(self.model, meta, self.shared, self.errors, depth, self.config.seed,
                                                 robot=self.robot)
        self.uncertainty_note = self.pipeline.uncertainty_note
        self.record("error_model", self.errors.record)
        self.record("robot", {"source": self.robot_source, "youngs_modulus_Pa": self.robot.youngs_modulus,
                              "tendon_offset_m": self.robot.tendon_offset})

    def predict(self, sequence) -> Prediction:
        """Reconstruct (or read the true centreline), map PWM to tensions, estimate frame by frame (warm start);
        computed once per run, views and sequence (config.cache.estimates: the hybrid methods reuse it)."""
        key = (self.name, self.label_views, sequence.name)
        cache = self.config.cache.estimates
        if key not in cache:
            cache[key] = self._estimate(sequence)
        p = cache[key]
        return Prediction(p.forces, p.valid, p.frame_seconds, copy.deepcopy(p.info), std=p.std,
                          covariance=p.covariance, contact=p.contact)

    def _estimate(self, sequence) -> Prediction:
        T = len(sequence)
        if self.shape_source == "truth":
            points = list(np.asarray(sequence["centreline"], float))
            observed, rec_s, failed = np.ones(T, bool), np.zeros(T), {}
        else:
            rec = physics.reconstruct_sequence(sequence, self.shared.rig, self.config, self.label_views)
            points, observed, rec_s, failed = rec.points, rec.tip_observed, rec.seconds, rec.failed
        if self.tension_source == "truth":
            tau = np.asarray(sequence["tension"], float)
        else:
            tau = self.pipeline.tension_map.tensions(np.asarray(sequence["pwm"], float),
                                                   np.asarray(sequence["time"], float))
        forces, std, valid, seconds, info, shapes, cov = softforce.estimate_along(
            self.pipeline.estimator, self.pipeline.robot, self.pipeline.stats, tau, points, observed,
            desc=f"{self.name} {sequence.name}", progress=self.config.progress)
        contact = info.pop("contact_probability")
        self.config.cache.fitted_shapes[(self.name, sequence.name)] = shapes
        info["reconstruction_failed"] = len(failed)
        info["stage_seconds"] = {"reconstruction": rec_s, "inverse": seconds}
        return Prediction(forces, valid, seconds + rec_s, info, std=std, covariance=cov, contact=contact)


def _true_frames(train, config) -> dict:
    """The training split's true-centreline frames (softforce.calibration.truth_frames) at the run's counts."""
    counts = getattr(config, "calibration_frames", None) or physics.CALIBRATION_FRAMES[bool(config.quick)]
    return truth_frames(train, counts, config.seed)


@register
class CosseratMethod(PhysicsMethod):
    """Cosserat rod on the monocular reconstruction."""

    name = "cosserat"
    label = "Cosserat (monocular)"
    description = ("the run's mask + depth -> 3-D centreline (shape.reconstruct) -> rig model calibrated on the "
                   "training split (PWM map, modulus, tendon offset, error model) -> MAP Cosserat estimate with "
                   "plate contact vs free by evidence, warm-started along the sequence")


@register
class PCCMethod(PhysicsMethod):
    """Piecewise constant curvature (4 arcs, virtual work) on the monocular reconstruction."""

    name = "pcc"
    label = "PCC (monocular)"
    model = "pcc"
    description = "as cosserat, with the piecewise-constant-curvature model (4 arcs, virtual-work statics)"


@register
class PRBMethod(PhysicsMethod):
    """Pseudo-rigid-body chain (pinocchio) on the monocular reconstruction."""

    name = "prbm"
    label = "PRB (monocular)"
    model = "prbm"
    description = (f"as cosserat, with the pseudo-rigid-body model (pinocchio chain of {prb_model.DEFAULT_JOINTS} "
                   "3-DOF spring joints, k = EI/h, GJ/h)")


@register
class CosseratMetricDepth(PhysicsMethod):
    """The Cosserat pipeline fed ground-truth masks and metric depth (an RGB-D bound)."""

    name = "cosserat-metric"
    label = "Cosserat (true mask + metric depth)"
    uses_ground_truth = True
    views = ORACLE
    sensor = "True mask + metric depth + PWM"
    description = ("as cosserat, fed the ground-truth mask and metric depth instead of the run's backends "
                   "(calibrated on the same views): what a perfect RGB-D sensor would give")


@register
class CosseratTrueTension(PhysicsMethod):
    """The Cosserat pipeline with the recorded body tensions instead of the calibrated map."""

    name = "cosserat-tension"
    label = "Cosserat (monocular shape, true tension)"
    uses_ground_truth = True
    tension_source = "truth"
    inputs = InputTypes(multi_inputs=True, pwm_info=None, time_series=False)
    sensor = "Monocular-vision (mask + depth) + true tension"
    description = ("as cosserat, with the recorded body tensions instead of the calibrated PWM map: "
                   "the gap to cosserat is the map's share of the error")


@register
class CosseratOracle(PhysicsMethod):
    """Cosserat estimate on the true centreline and tensions with the declared (datasheet) robot."""

    name = "cosserat-oracle"
    label = "Cosserat (true shape + tension, datasheet rod)"
    uses_ground_truth = True
    shape_source = "truth"
    tension_source = "truth"
    robot_source = "declared"
    inputs = InputTypes(multi_inputs=None, pwm_info=None, time_series=False)
    sensor = "Ground-truth centreline + tension"
    description = ("ground-truth centreline and body tensions with the declared robot: the error left is "
                   "what the datasheet gets wrong (and the solver's), not the sensing's")
