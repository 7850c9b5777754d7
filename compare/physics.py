"""The physics rows' steps inside a run: the softforce pipeline, cached and recorded for the run.

The science lives in :mod:`softforce` (rig, reconstruction, calibration, error model, sensor); this module
keeps what belongs to the harness: the run's caches (reconstructions per views and sequence, one rig
calibration per views, one error model per rod model), the frame counts of the run's mode, and the records
that go to the manifest.
"""
from __future__ import annotations

import time

import numpy as np
from tqdm.auto import tqdm

from softforce.calibration import (CALIBRATION_FRAMES, CALIBRATION_ITERATIONS, SharedCalibration,  # noqa: F401
                                   calibrate_shared, contact_of, frame_of, initial_tension_map)
from softforce.error_model import (COVERAGE_TARGET, ModelCalibration, calibrate_error_model,  # noqa: F401
                                   coverage_tolerance, error_model_summary)
from softforce.reconstruction import N_POINTS, reconstruct_points  # noqa: F401
from softforce.rig import Rig, resolution, robot_from_meta  # noqa: F401
from softforce import sensor as _sensor

from .method import Reconstructed


def reconstruct_sequence(seq, rig: Rig, config, label: str, desc: str = "reconstruct") -> Reconstructed:
    """All frames of a (viewed) sequence -> Reconstructed (points, tip_observed, seconds, failed), cached in
    config.cache.reconstruction by (views label, sequence name)."""
    cache = config.cache.reconstruction
    key = (label, seq.name)
    if key in cache:
        return cache[key]
    mask, depth = seq["mask"], seq["depth"]
    points, seconds, failed = [], np.zeros(len(seq)), {}
    observed = np.zeros(len(seq), bool)
    for k in tqdm(range(len(seq)), desc=f"{desc} {seq.name}", leave=False, disable=not config.progress):
        t0 = time.perf_counter()
        try:
            pts, observed[k], _ = reconstruct_points(mask[k], depth[k], rig)
        except ValueError as e:
            pts, failed[k] = None, str(e)
        seconds[k] = time.perf_counter() - t0
        points.append(pts)
    cache[key] = Reconstructed(points, observed, seconds, failed)
    return cache[key]


def calibrate(train: list, meta: dict, config, label: str) -> SharedCalibration:
    """Calibrate the rig model on the training split as the views ``label`` show it (cached for the run)."""
    cache = config.cache.calibration
    if label not in cache:
        counts = getattr(config, "calibration_frames", None) or CALIBRATION_FRAMES[bool(config.quick)]
        shared = calibrate_shared(train, meta, counts=counts, seed=config.seed,
                                  max_iterations=CALIBRATION_ITERATIONS[bool(config.quick)],
                                  progress=config.progress, label=label)
        config.records.setdefault("calibration", {})[label] = shared.record
        cache[label] = shared
    return cache[label]


def calibrate_model(shared: SharedCalibration, name: str, side, estimator, config, label: str,
                    frames: dict | None = None, robot=None) -> ModelCalibration:
    """A rod model's checked error model (softforce.error_model), cached per (views label, name) for the run."""
    cache = config.cache.model_calibration
    key = (label, name)
    if key not in cache:
        cache[key] = calibrate_error_model(shared, name, side, estimator, frames=frames, robot=robot,
                                           progress=config.progress)
        if config.progress:
            print(f"{name}: {error_model_summary(cache[key].record)}", flush=True)
    return cache[key]


def estimate_along(estimator, shared: SharedCalibration, model: ModelCalibration, tensions: np.ndarray,
                   points: list, tip_observed: np.ndarray, desc: str = "", progress: bool = True):
    """softforce.estimate_along with the statistics of a rig calibration and a rod model's error model."""
    return _sensor.estimate_along(estimator, shared.robot, _sensor.Statistics.of(shared, model), tensions, points,
                                  tip_observed, desc=desc, progress=progress)
