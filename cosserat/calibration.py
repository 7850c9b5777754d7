"""Calibrating a rig's model from frames whose tip force is known: the PWM → tension map, what the
datasheet gets wrong about the rod, and the statistical model that the estimator needs.

Frames with a known tip force — contact-free frames (F = 0) and, where a force sensor recorded them, contact
frames (F = the sensor's reading) — pin the model down:

1. **Map and rod.** Gauss–Newton (Levenberg–Marquardt) on the centreline misfit of every frame: the rod's
   forward solution under the mapped tensions and the known force against the observed points. Unknowns:
   the map's gain and deadband per motor, optionally its capstan friction h and lag time constant, and
   optionally the rod's Young's modulus and tendon offset, each with a Gaussian prior at the declared value
   (the datasheet's tolerance). On contact-free frames alone the modulus and the gains are nearly
   interchangeable (shape depends on τ/E); known contact forces separate them.
2. **Point noise.** The residuals left at the calibrated model — each frame's equilibrium under the mapped
   tensions and the known force, nothing fitted per frame — split into depth, lateral and along-rod
   components, give the :class:`cosserat.noise.PointNoise` by maximum likelihood. They hold every error the
   estimator meets: the reconstruction's, the map's tension error (a smooth, correlated shape error) and the
   rod model's own.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .actuation import PWMTensionMap
from .fit import matched_residuals
from .models import build_model
from .map_fit import fit_force_scale, fit_map, map_tensions, residual_sample, sequence_runs
from .noise import PointNoise, fit_point_noise_forms
from .robot import TendonRobot
from .validation import as_count, as_points, as_tolerance

__all__ = ["CalibrationFrame", "RigCalibration", "calibrate_rig", "measure_errors", "measure_error_forms",
           "measure_noise", "residual_samples", "contact_gap_std", "undetermined_motors"]

MIN_FREE_FRAMES = 20   # contact-free frames enough to calibrate the map on them alone
OUTLIER_FACTOR = 4.0   # noise measurement: frames beyond 4x the median RMS misfit are outliers, not noise


@dataclass(frozen=True)
class CalibrationFrame:
    """One frame with a known tip force: its row ``index`` in the PWM history, observed points (M, 3) m in B,
    the force (3,) N (zero for contact-free frames)."""

    index: int
    points: np.ndarray
    force: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class RigCalibration:
    """Result of :func:`calibrate_rig`: calibrated robot and map, the measured point noise, fit report.

    ``parameters`` maps each fitted quantity to (value, standard deviation); ``rms`` is the RMS point misfit (m).
    """

    robot: TendonRobot
    tension_map: PWMTensionMap
    noise: PointNoise | None
    rms: float
    iterations: int
    converged: bool
    message: str
    n_frames: int
    parameters: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """JSON-friendly report (SI units)."""
        m = self.tension_map
        return {"rms_m": self.rms, "iterations": self.iterations, "converged": self.converged,
                "message": self.message, "frames_used": self.n_frames,
                "youngs_modulus_Pa": self.robot.youngs_modulus, "tendon_offset_m": self.robot.tendon_offset,
                "gain": m.gain.tolist(), "deadband": m.deadband.tolist(), "hysteresis": float(m.hysteresis),
                "time_constant_s": float(m.time_constant), "pretension_N": float(m.pretension),
                "exponent": float(m.exponent), "pwm_scale": float(m.pwm_scale), "hold": m.hold,
                "parameters": {k: [float(v[0]), float(v[1])] for k, v in self.parameters.items()},
                "noise": None if self.noise is None else self.noise.as_dict()}


def calibrate_rig(robot: TendonRobot, pwm, frames: list, initial: PWMTensionMap, *, time=None, sequence=None,
                  camera_B=None, fit_hysteresis: bool = False, fit_time_constant: bool = False,
                  fit_modulus: bool = False, fit_tendon_offset: bool = False, modulus_tolerance: float = 0.06,
                  offset_tolerance: float = 3e-4, measure_noise: bool = True, max_iterations: int = 15,
                  tol: float = 1e-6, fit_pretension: bool = False, fit_exponent: bool = False,
                  whiten: bool | None = None) -> RigCalibration:
    """Fit the PWM → tension map (and optionally E and d) to frames with known tip forces; measure the noise.

    Takes the declared robot, PWM (T, n) of one or more whole sequences in time order (``time`` (T,) s and
    ``sequence`` (T,) labels as for the map's lag and friction), ``frames`` a list of CalibrationFrame
    (rows of that history with observed points and known forces), the starting map, the camera centre
    ``camera_B`` (3,) m in B (anisotropic weights and noise directions; None: isotropic), the parameters to fit,
    the priors' standard deviations (relative for the modulus, metres for the offset), whether to measure
    the point noise at the calibrated model (needs at least 4 frames) and whether to refit the map whitened by
    the noise its first fit leaves (``whiten``, needs at least 4 frames; default: as ``measure_noise``). Returns
    a RigCalibration; it is not converged, and says why, when a motor's gain and deadband are not determined by
    the frames (:func:`undetermined_motors`).

    Example
    -------
    >>> from cosserat import solve_forward
    >>> robot = TendonRobot()
    >>> truth = PWMTensionMap.linear(4, 0.03, deadband=10.0)
    >>> pwm = np.vstack([np.diag([60.0] * 4), np.diag([120.0] * 4)])
    >>> frames = [CalibrationFrame(k, solve_forward(robot, t).at(np.linspace(0, robot.length, 20)))
    ...           for k, t in enumerate(truth.tensions(pwm))]
    >>> cal = calibrate_rig(robot, pwm, frames, PWMTensionMap.linear(4, 0.02), measure_noise=False)
    >>> bool(cal.converged), np.round(cal.tension_map.deadband, 3).tolist()
    (True, [10.0, 10.0, 10.0, 10.0])
    """
    if not isinstance(robot, TendonRobot):
        raise ValueError(f"robot must be a TendonRobot, got {type(robot).__name__}")
    if not isinstance(initial, PWMTensionMap):
        raise ValueError(f"initial must be a PWMTensionMap, got {type(initial).__name__}")
    max_iterations = as_count("max_iterations", max_iterations, 1, 1000,
                              lambda k: "too long: every iteration solves the rod on every calibration frame")
    tol = as_tolerance("tol", tol, 1e-1, unit="(relative parameter change)", lower=1e-15)
    checked = []
    for f in frames:
        if not isinstance(f, CalibrationFrame):
            raise ValueError(f"frames must be CalibrationFrame objects (index, points, force), got {type(f).__name__}")
        checked.append(replace(f, points=as_points(f.points, 0.2 * robot.length)))
    frames = checked
    loaded = [f for f in frames if np.any(np.asarray(f.force, float) != 0)]
    camera = None if camera_B is None else np.asarray(camera_B, float)
    runs = sequence_runs(sequence, len(np.atleast_2d(pwm)))
    # stage 1: the map (and d), modulus at the declared value, independent weights per direction, on the
    # contact-free frames where there are enough of them (only the tendons load the rod: the cleanest view of
    # the map, and one in which the modulus cannot leak into the map), else on every frame with its force
    free = [f for f in frames if not np.any(np.asarray(f.force, float) != 0)]
    free_only = len(free) >= MIN_FREE_FRAMES
    base = free if free_only else frames
    # on contact-free frames the modulus and the map's gains trade against each other (shapes depend on τ/E):
    # there the modulus is fitted afterwards, alone (stage 3), as the one scale of modulus and tensions that
    # the known forces fix. Where the frames are mostly loaded (too few contact-free ones to fit the map on),
    # the map fitted at the declared modulus would absorb the modulus's error into the gains and stage 3
    # could not separate them again: the modulus is fitted with the map, its prior at the declared value
    joint = bool(fit_modulus and not free_only and len(loaded) >= 2)
    shape_kw = {"fit_pretension": fit_pretension, "fit_exponent": fit_exponent}
    st = fit_map(robot, pwm, base, initial, time, sequence, camera_B, fit_hysteresis, fit_time_constant,
                  fit_tendon_offset, offset_tolerance, max_iterations, tol, fit_modulus=joint,
                  modulus_tolerance=modulus_tolerance, **shape_kw)
    stage1_weights = st["weights"]
    noise = None
    if (measure_noise if whiten is None else whiten) and len(frames) >= 4:
        # stage 2: again, whitened by the noise those residuals show (errors correlated along the rod then
        # count once, so the priors keep what the data cannot tell apart)
        stage1_noise = _noise_at(st["robot"], st["map"], pwm, base, time, runs, camera)
        if stage1_noise is not None:
            st = fit_map(robot, pwm, base, st["map"], time, sequence, camera_B, fit_hysteresis,
                          fit_time_constant, fit_tendon_offset, offset_tolerance, max_iterations, tol,
                          start=st["robot"], noise=stage1_noise, fit_modulus=joint,
                          modulus_tolerance=modulus_tolerance, **shape_kw)
    m, rb = st["map"], st["robot"]
    params = dict(st["params"])
    # stage 3: the common scale of modulus and tensions, which shapes alone cannot see (they depend on τ/E),
    # fixed by the frames whose tip force the sensor measured. Independent per-direction weights here: a
    # noise model measured before this scale is known has absorbed the scale's own misfit as "noise"
    at_edge = False
    if fit_modulus and len(loaded) >= 2 and not joint:
        k, sd, at_edge = fit_force_scale(rb, m, pwm, loaded, time, sequence, camera_B, stage1_weights,
                                         modulus_tolerance)
        rb = replace(rb, youngs_modulus=rb.youngs_modulus * k)
        m = replace(m, gain=m.gain * k, pretension=m.pretension * k, saturation=m.saturation * k)
        params["log_modulus"] = (float(np.log(rb.youngs_modulus / robot.youngs_modulus)), sd)
    if measure_noise and len(frames) >= 4:
        noise = _noise_at(rb, m, pwm, frames, time, runs, camera)
    converged, message = st["converged"], st["message"]
    if at_edge:
        converged = False
        message = (f"the modulus scale reached the edge of its search (×{k:.3g}, ±{3 * modulus_tolerance:.0%} of "
                   f"the declared {robot.youngs_modulus:.4g} Pa): the loaded frames ask for more; the map fit: "
                   f"{message}")
    undetermined = undetermined_motors(np.atleast_2d(np.asarray(pwm, float)), np.array([f.index for f in frames]), m)
    if undetermined:
        converged, message = False, f"not determined by these frames: {undetermined}; the other parameters: {message}"
    return RigCalibration(rb, m, noise, st["rms"], st["iterations"], converged, message, st["n_frames"], params)


def _noise_at(robot, m, pwm, frames, time, runs, camera):
    """The PointNoise of frames (known forces) at a calibrated robot and map (see measure_errors), a constant
    std along the rod: the weights of the rig fit."""
    idx = np.array([int(f.index) for f in frames])
    tau = map_tensions(m, pwm, idx, time, runs)
    return measure_errors(build_model("cosserat", robot), tau, np.array([np.asarray(f.force, float) for f in frames]),
                          [np.asarray(f.points, float) for f in frames], camera, profile=False)


def residual_samples(side, tensions: np.ndarray, forces: np.ndarray, points: list, camera_B=None
                     ) -> tuple[list, list]:
    """(The ResidualSamples (list), the indices of their frames) of a model side's equilibria under known forces
    (F, 3) N and mapped tensions (F, n) N against the observed points (list of (M, 3) m in B), outlier frames
    left out; what :func:`measure_errors` fits a PointNoise to.

    Each frame's equilibrium under those loads is matched to its points and nothing is fitted per frame, so
    the residuals hold every error the estimator will face: reconstruction, the map's tension error and the
    model's own. A Gaussian model describes the inliers: failed reconstructions (beyond OUTLIER_FACTOR times
    the median RMS) are left out, to the estimator's misfit test ("points the model cannot explain").
    """
    samples, rms, index = [], [], []
    for i, (tau, F, pts) in enumerate(zip(np.asarray(tensions, float), np.asarray(forces, float), points)):
        x, ok = side.equilibrium(side.rest(F, tau), F, tau)
        if not ok:
            continue
        e, _, match = matched_residuals(side, x, F, tau, pts)
        samples.append(residual_sample(e, match, camera_B))
        rms.append(float(np.sqrt(np.mean(np.sum(e**2, axis=1)))))
        index.append(i)
    if not samples:
        return [], []
    limit = OUTLIER_FACTOR * float(np.median(rms))
    kept = [j for j, v in enumerate(rms) if v <= limit]
    return [samples[j] for j in kept], [index[j] for j in kept]


def measure_errors(side, tensions: np.ndarray, forces: np.ndarray, points: list, camera_B=None,
                   min_std: float = 2e-5, profile: bool = True):
    """PointNoise of a model side on frames with known forces and mapped tensions, or None with < 4 frames.

    Takes the side (any rod model), the tensions the calibrated map gives (F, n) N, the known forces (F, 3) N
    and the observed points (list of (M, 3) m in B); the residuals (:func:`residual_samples`) give the
    PointNoise by maximum likelihood (``cosserat.fit_point_noise``: depth, lateral and along-rod components seen
    from ``camera_B``; with ``profile`` each correlated std may vary along the rod), each std at least
    ``min_std`` (m; e.g. the reconstruction's resolution).
    """
    forms = measure_error_forms(side, tensions, forces, points, camera_B, min_std, profile)
    return None if forms is None else forms[0] if forms[1] is None else forms[1]


def measure_error_forms(side, tensions: np.ndarray, forces: np.ndarray, points: list, camera_B=None,
                        min_std: float = 2e-5, profile: bool = True):
    """(The PointNoise with a constant std along the rod, the one with a std profile or None where BIC keeps
    none) of a model side on frames with known forces, as :func:`measure_errors` measures them, or None with
    fewer than 4 frames (``cosserat.fit_point_noise_forms``)."""
    kept, _ = residual_samples(side, tensions, forces, points, camera_B)
    if len(kept) < 4:
        return None
    return fit_point_noise_forms(kept, camera_B=None if camera_B is None else tuple(np.asarray(camera_B, float)),
                                 min_std=min_std, length=side.robot.length, profile=profile)


def measure_noise(model, tensions, forces, points: list, camera_B=None, *, robot: TendonRobot | None = None,
                  min_std: float = 2e-5, profile: bool = True):
    """PointNoise measured on frames of known load for any rod model, or None with fewer than 4 usable frames.

    ``model`` is a name ("cosserat" | "pcc" | "prbm", then ``robot`` is the calibrated TendonRobot) or an
    estimator side; tensions (F, n) N, forces (F, 3) N in B, points a list of (M, 3) m in B (base → tip),
    ``camera_B`` (3,) m the camera centre in B (depth/lateral directions), ``min_std`` (m) the floor of every
    std. See :func:`measure_errors` (the same measurement on a side).
    """
    from .models import model_side
    tensions, forces = np.atleast_2d(np.asarray(tensions, float)), np.atleast_2d(np.asarray(forces, float))
    if forces.shape[1:] != (3,) or len(forces) != len(tensions) or len(points) != len(forces):
        raise ValueError(f"tensions ({tensions.shape}), forces ({forces.shape}, must be (F, 3)) and points "
                         f"({len(points)} frames) must describe the same frames")
    return measure_errors(model_side(model, robot), tensions, forces, list(points), camera_B, min_std=min_std,
                          profile=profile)


def contact_gap_std(side, tensions: np.ndarray, forces: np.ndarray, plate) -> float:
    """RMS gap (m) between the model's tip and the plate on contact frames with known forces (NaN if none).

    In contact the tip centre lies on the plate; how far the model's tip, under the mapped tensions and the
    sensor's force, lands from it measures the model's own error along the plate normal (mostly axial:
    the rod's compression depends on the sum of the tensions). The estimator's contact term must allow it.
    """
    gaps = []
    for tau, F in zip(np.asarray(tensions, float), np.asarray(forces, float)):
        if not np.any(F != 0):
            continue
        x, ok = side.equilibrium(side.rest(F, tau), F, tau)
        if not ok:
            continue
        _, P, _ = side.evaluate(x, F, tau)
        gaps.append(plate.gap(P[-1]))
    return float(np.sqrt(np.mean(np.square(gaps)))) if gaps else float("nan")


def undetermined_motors(pwm: np.ndarray, frames: np.ndarray, tension_map: PWMTensionMap) -> str:
    """Which motors' gain and deadband the calibration frames cannot determine, in words ('' if none).

    A motor whose PWM never exceeds the fitted deadband on any calibration frame carries no tension there,
    whatever its gain; one held at a single PWM level above it only fixes the product g (pwm - d).
    """
    out = []
    for i in range(pwm.shape[1]):
        levels = np.unique(pwm[frames, i])
        driven = levels[levels > tension_map.deadband[i]]
        if driven.size == 0:
            out.append(f"gain and deadband of motor {i} (its PWM never exceeds the deadband "
                       f"{tension_map.deadband[i]:.3g} on a calibration frame)")
        elif np.unique(pwm[:, i]).size < 2:
            out.append(f"gain and deadband of motor {i} separately (one PWM level, {driven[0]:.6g}, throughout)")
    return "; ".join(out)
