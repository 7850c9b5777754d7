"""The calibrated sensor: camera frame + PWM in, tip force with its covariance out, frame by frame.

A :class:`Sensor` holds everything a calibration measured (the calibrated robot and PWM map, the force prior,
the plate, the rod model's checked noise model) and the state of a live sequence: the PWM map's
:class:`cosserat.actuation.MapState` and the last trusted estimate (the next frame's warm start).
``reset()`` starts a new sequence. :func:`estimate_along` is the same estimate over a whole sequence of
reconstructed points, which the benchmark harness uses.
"""
from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

import cosserat
from rigdata.json_values import json_values

from . import io as sensor_io
from .calibration import CALIBRATION_FRAMES, CALIBRATION_ITERATIONS, SharedCalibration, calibrate_shared
from .error_model import ModelCalibration, calibrate_error_model, with_scale_uncertainty
from .reconstruction import FrameError, alignment_anchors, check_frame, frame_mask_depth, reconstruct_points
from .rig import Rig, rig_meta


class UncertaintyWarning(UserWarning):
    """A sensor's covariance cannot keep its promise (check not run or target not reached, rig not converged)."""


warnings.simplefilter("always", UncertaintyWarning)


@dataclass(frozen=True)
class Statistics:
    """What the estimator is fed beside a frame: noise model, tension prior, force prior, plate, contact prior."""

    noise: cosserat.PointNoise | None
    tension_prior: cosserat.TensionPrior | None
    prior: cosserat.ForcePrior
    plate: cosserat.Plate | None
    contact_probability: float
    std_scale: float = 1.0          # the coverage check's factor on the reported standard deviations
    force_scale_std: float = 0.0          # std of the rig's force scale (log E): σ² F Fᵀ in every covariance
    decision_temperature: float = 1.0     # the check's divisor of the posterior log-odds of contact

    @classmethod
    def of(cls, shared: SharedCalibration, model: ModelCalibration) -> "Statistics":
        """The statistics of a rig calibration and a rod model's error model."""
        return cls(model.noise, model.tension_prior, model.prior if model.prior is not None else shared.prior,
                   model.plate if model.plate is not None else shared.rig.plate, shared.contact_probability,
                   float(getattr(model, "std_scale", 1.0)), float(getattr(model, "force_scale_std", 0.0)),
                   float(getattr(model, "decision_temperature", 1.0)))


def estimate_one(estimator, robot, stats: Statistics, tau, points, tip_observed: bool, warm=None):
    """One frame's estimate -> (ForceEstimate or None, message); the message is "" only for a trusted estimate
    (converged, finite). None: the estimator refused the points (the message says why). The contact decision's
    log-odds are divided by ``stats.decision_temperature`` (the check's calibration of it). The covariance is the
    estimator's plus the force scale's ``stats.force_scale_std``² F Fᵀ, times ``stats.std_scale``² (the coverage
    check's factor)."""
    try:
        est = estimator(robot, tau, points, warm_start=warm, noise=stats.noise, tension_prior=stats.tension_prior,
                        prior=stats.prior, plate=stats.plate, contact_probability=stats.contact_probability,
                        decision_temperature=stats.decision_temperature, tip_observed=bool(tip_observed))
    except ValueError as e:                 # points the estimator refuses (it says why)
        return None, str(e)
    if stats.std_scale != 1.0 or stats.force_scale_std > 0.0:
        cov = with_scale_uncertainty(est.force, est.covariance, stats.force_scale_std)
        est = dataclasses.replace(est, covariance=cov * stats.std_scale**2)
    if est.converged and np.all(np.isfinite(est.force)):
        return est, ""
    return est, est.message or "not converged"


def estimate_along(estimator, robot, stats: Statistics, tensions: np.ndarray, points: list,
                   tip_observed: np.ndarray, desc: str = "", progress: bool = False):
    """Warm-started estimates over one sequence -> (forces (T,3), std (T,3), valid (T,), seconds (T,), info, shapes,
    covariances (T,3,3) N^2); ``info["contact_probability"]`` (T,) is each frame's posterior probability of
    contact (NaN without a plate or an estimate).

    Each frame starts from the last trusted estimate (the estimator itself falls back to a cold start). A frame
    that does not converge, or has no points (None), is invalid and NaN: never used. ``shapes`` holds each valid
    frame's fitted centreline (K, 3) m in B.
    """
    T = len(points)
    forces, stds = np.full((T, 3), np.nan), np.full((T, 3), np.nan)
    covs = np.full((T, 3, 3), np.nan)
    valid, seconds = np.zeros(T, bool), np.zeros(T)
    p_contact = np.full(T, np.nan)
    prev, messages, shapes = None, {}, {}
    for k in tqdm(range(T), desc=desc, leave=False, disable=not progress):
        if points[k] is None:
            messages[k] = "no reconstruction"
            continue
        t0 = time.perf_counter()
        est, message = estimate_one(estimator, robot, stats, tensions[k], points[k], tip_observed[k], prev)
        seconds[k] = time.perf_counter() - t0
        if message:
            messages[k], prev = message, None
            continue
        forces[k], stds[k], valid[k], prev = est.force, est.std, True, est
        covs[k] = est.covariance
        p_contact[k] = est.contact_probability
        shapes[k] = est.shape.positions
    info = {"not_converged": int(T - valid.sum()), "messages": {str(k): v for k, v in list(messages.items())[:10]},
            "contact_probability": p_contact}
    if stats.plate is not None and valid.any():
        info["mean_contact_probability"] = float(np.nanmean(p_contact))
    return forces, stds, valid, seconds, info, shapes, covs


def _failed(message: str) -> cosserat.ForceEstimate:
    return cosserat.ForceEstimate(np.full(3, np.nan), False, float("nan"), None, np.full((3, 3), np.nan), message)


class Sensor:
    """A calibrated monocular tip-force sensor for one rig and rod model (see the module docstring).

    ``model`` ("cosserat" | "pcc" | "prbm"), ``meta`` the rig's description (dataset meta: robot, camera,
    plane, tip_cap, ...), ``robot`` the calibrated TendonRobot, ``tension_map`` the calibrated PWM map,
    ``stats`` the estimator's Statistics, ``depth_kind`` ("metric" | "relative_inverse") what frame["depth"]
    holds, ``seed`` the depth alignment's RANSAC seed, ``record`` the calibration's report (JSON values; its
    ``uncertainty_note`` says what the covariance cannot promise, "" when nothing).
    """

    def __init__(self, model: str, meta: dict, robot: cosserat.TendonRobot, tension_map: cosserat.PWMTensionMap,
                 stats: Statistics, depth_kind: str = "metric", seed: int = 0, record: dict | None = None):
        self.model = model
        self.estimator = cosserat.estimator_of(model)
        self.meta = rig_meta(meta)
        self.rig = Rig.from_meta(self.meta)
        self.robot, self.tension_map, self.stats = robot, tension_map, stats
        self.depth_kind, self.seed = depth_kind, int(seed)
        self.record = dict(record or {})
        self._anchors = alignment_anchors(self.meta) if depth_kind == "relative_inverse" else None
        self.reset()

    @property
    def uncertainty_note(self) -> str:
        """What this sensor's covariance cannot promise ("" when its coverage check ran and reached its target)."""
        return str(self.record.get("uncertainty_note", ""))

    def reset(self) -> None:
        """Start a new sequence: the PWM map's state and the warm start are cleared."""
        self._map_state = None
        self._warm = None
        self.seconds = {}

    def tensions(self, pwm, time=None) -> np.ndarray:
        """The next PWM sample (n,) at ``time`` s -> body tensions (n,) N (advances the map's state)."""
        tau, self._map_state = self.tension_map.step(self._map_state, pwm, time)
        return tau

    def estimate(self, frame, tensions=None) -> cosserat.ForceEstimate:
        """One frame {"pwm" (n,), "time" s, "depth" (H,W), "mask" (H,W) bool or "rgb" (H,W,3)} -> ForceEstimate
        (force (3,) N in B, covariance, std, converged). A frame whose rod cannot be reconstructed or whose
        estimate does not converge returns converged False, NaN force and the reason in ``message``.
        ``tensions`` (n,) N replaces the PWM map's (a rig that measures them; "pwm" is then not needed).
        ``self.seconds`` holds the frame's {"reconstruction", "estimate"} times (s)."""
        check_frame(frame, self.depth_kind)          # a malformed frame is refused before the map advances
        if tensions is None:
            if "pwm" not in frame:
                raise ValueError("frame needs 'pwm' (one PWM value per motor)")
            tau = self.tensions(frame["pwm"], frame.get("time"))
        else:
            tau = np.asarray(tensions, float)
        t0 = time.perf_counter()
        try:
            mask, depth = frame_mask_depth(frame, self.depth_kind, self._anchors, self.seed)
            pts, observed, _ = reconstruct_points(mask, depth, self.rig)
        except FrameError:
            raise
        except ValueError as e:
            self._warm = None
            self.seconds = {"reconstruction": time.perf_counter() - t0, "estimate": 0.0}
            return _failed(f"no reconstruction: {e}")
        t1 = time.perf_counter()
        est = self.estimate_points(tau, pts, observed)
        self.seconds = {"reconstruction": t1 - t0, "estimate": time.perf_counter() - t1}
        return est

    def estimate_points(self, tensions, points, tip_observed: bool = True) -> cosserat.ForceEstimate:
        """Tensions (n,) N and reconstructed points (M, 3) m in B (base → tip) -> ForceEstimate, warm-started
        from the last trusted one."""
        est, message = estimate_one(self.estimator, self.robot, self.stats, tensions, points, tip_observed,
                                    self._warm)
        self._warm = None if message else est
        if est is None:
            return _failed(message)
        return est

    # --- file ---------------------------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the sensor to ``path`` (versioned JSON + arrays, checksummed; no pickle)."""
        m, s = self.tension_map, self.stats
        payload = {
            "model": self.model, "meta": self.meta, "depth_kind": self.depth_kind, "seed": self.seed,
            "robot": dataclasses.asdict(self.robot),
            "tension_map": {k: getattr(m, k) for k in ("hysteresis", "time_constant", "pretension", "exponent",
                                                         "pwm_scale", "hold")},
            "noise": None if s.noise is None else dataclasses.asdict(s.noise),
            "tension_prior": None if s.tension_prior is None else dataclasses.asdict(s.tension_prior),
            "prior": {"mean": list(s.prior.mean), "covariance": [list(r) for r in s.prior.covariance]},
            "plate": None if s.plate is None else dataclasses.asdict(s.plate),
            "contact_probability": s.contact_probability, "std_scale": s.std_scale, "force_scale_std": s.force_scale_std,
            "decision_temperature": s.decision_temperature,
            "record": json_values(self.record, keep_nonfinite=True)}
        arrays = {"deadband": m.deadband, "gain": m.gain, "saturation": m.saturation}
        sensor_io.write_archive(path, payload, arrays)

    @classmethod
    def load(cls, path) -> "Sensor":
        """The Sensor saved at ``path``; ValueError names the file and what is wrong with it."""
        p, a = sensor_io.read_archive(path)
        try:
            robot = cosserat.TendonRobot.from_dict(p["robot"])
            tmap = cosserat.PWMTensionMap(a["deadband"], a["gain"], a["saturation"], **p["tension_map"])
            noise = None if p["noise"] is None else cosserat.PointNoise(
                **{k: tuple(v) if k == "camera_B" and v is not None else v for k, v in p["noise"].items()})
            tprior = None if p["tension_prior"] is None else cosserat.TensionPrior(**p["tension_prior"])
            prior = cosserat.ForcePrior(tuple(p["prior"]["mean"]), tuple(map(tuple, p["prior"]["covariance"])))
            plate = None if p["plate"] is None else cosserat.Plate(**p["plate"])
            stats = Statistics(noise, tprior, prior, plate, float(p["contact_probability"]), float(p["std_scale"]),
                               float(p.get("force_scale_std", 0.0)),     # version 1 files: no force-scale term
                               float(p.get("decision_temperature", 1.0)))   # versions 1-2: the evidence as it is
            return cls(p["model"], p["meta"], robot, tmap, stats, p["depth_kind"], p["seed"], p["record"])
        except (KeyError, TypeError) as e:
            raise ValueError(f"sensor file {path}: field {e} missing or malformed") from None


def load(path) -> Sensor:
    """The Sensor saved at ``path`` by Sensor.save (verified: format, version, checksums)."""
    return Sensor.load(path)


def warn_uncertainty(name: str, note: str, stream=None) -> None:
    """Print a warning line on the console (stderr) when ``note`` is not empty."""
    if note:
        print(f"warning: {name}: its uncertainty cannot be promised: {note}", file=stream or sys.stderr, flush=True)


def calibrate(dataset, model: str = "cosserat", *, sequences=None, views=None, quick: bool = False, seed: int = 0,
              frames: dict | None = None, progress: bool = False) -> Sensor:
    """Calibrate a Sensor on a dataset's training split (or the named ``sequences``) -> Sensor.

    ``model`` "cosserat" | "pcc" | "prbm"; ``views`` a softforce.views.ViewSpec (segmentation and depth
    backends, default as compare.run: the dataset's estimated masks and its relative depth aligned on the rig);
    ``quick`` the smaller frame counts of compare.run --quick; ``frames`` {"free", "contact", "check"} counts
    instead; ``seed`` seeds the draw of frames and the depth alignment. Needs the training frames' forces.
    Warns (UncertaintyWarning, and a console line) when the covariance cannot keep its promise.
    """
    from .views import ViewSpec, Views
    cosserat.models.model_class(model)
    meta = dataset.meta
    if sequences is not None:
        train = [dataset[n] for n in sequences]
    else:
        train = list(dataset.split("train"))
    if not train:
        raise ValueError("no training sequence to calibrate on")
    v = Views(views or ViewSpec(), meta, train, seed=seed)
    shared = calibrate_shared([v.wrap(s) for s in train], meta, counts=frames or CALIBRATION_FRAMES[bool(quick)],
                              seed=seed, max_iterations=CALIBRATION_ITERATIONS[bool(quick)], progress=progress,
                              label=v.label)
    errors = calibrate_error_model(shared, model, cosserat.build_model(model, shared.robot),
                                   cosserat.estimator_of(model), progress=progress)
    sensor = from_calibration(model, meta, shared, errors, v.spec.depth, seed)
    if sensor.uncertainty_note:
        warn_uncertainty(model, sensor.uncertainty_note)
        warnings.warn(f"{model}: {sensor.uncertainty_note}", UncertaintyWarning, stacklevel=2)
    return sensor


def depth_kind_of(depth_backend: str, meta: dict) -> str:
    """What a Sensor's frame["depth"] holds for a views depth backend: relative depth for "relative" and "dpt"
    (aligned per frame), else the dataset's declared meta["depth_kind"] (default "metric")."""
    if depth_backend in ("relative", "dpt"):
        return "relative_inverse"
    return str(meta.get("depth_kind", "metric"))


def from_calibration(model: str, meta: dict, shared: SharedCalibration, errors: ModelCalibration,
                     depth_backend: str = "oracle", seed: int = 0, robot=None) -> Sensor:
    """A Sensor from a rig calibration and a rod model's error model (``robot`` overrides the calibrated one)."""
    record = {"rig": shared.record, "error_model": errors.record,
              "uncertainty_note": errors.record.get("uncertainty_note", "")}
    return Sensor(model, meta, shared.robot if robot is None else robot, shared.tension_map,
                  Statistics.of(shared, errors), depth_kind_of(depth_backend, meta), seed, record)
