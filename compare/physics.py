"""The physics pipelines' shared steps: the rig as the dataset describes it, the monocular reconstruction,
the calibration of the model on the training split, and the warm-started estimate along a sequence.

Nothing here assumes a rig: robot (the declared, datasheet values), camera, plate and tip geometry all come
from the dataset's meta. What the datasheet gets wrong and how wrong the reconstruction is are measured on
the training split (:func:`calibrate`), never tuned to a simulator:

- **rig model** — cosserat.calibration.calibrate_rig on training frames whose tip force is known (contact-free
  frames, F = 0, and contact frames with the force sensor's reading): the PWM → tension map, Young's modulus
  and the tendon offset (priors at the declared values);
- **priors** — the force prior is the training contact forces' mean and covariance; the prior probability of
  contact their frequency;
- **error model, per rod model** — cosserat.calibration.measure_errors: the point noise (depth/lateral,
  correlated along the rod, end errors) and the tension map's error, from the same frames;
- **uncertainty check** — the full estimator on held-out training frames with known forces: if fewer than
  95 % of the force components lie within 2σ, the error model is scaled up until they do (the factor is
  reported). The covariance is a promise; this is where it is kept.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from tqdm.auto import tqdm

import cosserat
import shape
from cosserat.calibration import CalibrationFrame, calibrate_rig, contact_gap_std, measure_errors

from .method import Reconstructed

N_POINTS = 30                     # reconstructed centreline points handed to the inverse
#: training frames of each kind used by the calibration (default run, --quick)
CALIBRATION_FRAMES = {False: {"free": 50, "contact": 50, "check": 80}, True: {"free": 24, "contact": 24, "check": 40}}
CALIBRATION_ITERATIONS = {False: 15, True: 8}
COVERAGE_TARGET = 0.95            # held-out 2σ coverage the error model is scaled to reach
RESOLUTION_PX = 0.1               # the floor of the measured point noise, in pixels at the rod (resolution)
INFLATION_STEPS = (1.0, 1.25, 1.6, 2.0, 2.5, 3.2, 4.0, 5.0, 6.5, 8.0)
PRIOR_INFLATION_STEPS = (1.5, 2.0, 3.0)   # then the force prior's std too, with the noise at its largest


def _scaled_prior(prior: cosserat.ForcePrior, factor: float) -> cosserat.ForcePrior:
    """The force prior with its standard deviations multiplied by ``factor`` (same mean)."""
    if factor == 1.0:
        return prior
    return cosserat.ForcePrior(prior.mean, tuple(map(tuple, (np.asarray(prior.covariance) * factor**2).tolist())))
PLATE_POSITION_STD = 5e-4         # m: the calibrated plate's position uncertainty (the rig's calibration)


# --- the rig -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rig:
    """The rig as a dataset declares it: robot (datasheet), camera, plate and tip geometry (SI, frames of B/C)."""

    robot: cosserat.TendonRobot
    K: np.ndarray
    R_CB: np.ndarray
    t_CB: np.ndarray
    base_uv: np.ndarray
    camera_B: np.ndarray
    plate: cosserat.Plate | None
    plane_C: tuple | None
    tip_cap: str

    @classmethod
    def from_meta(cls, meta: dict) -> "Rig":
        """The Rig of a dataset's meta (robot, camera, optional plane, tip_cap); ValueError names what is missing."""
        if "robot" not in meta:
            raise ValueError("meta must hold 'robot' (TendonRobot keyword arguments)")
        robot = cosserat.TendonRobot(**{k: (tuple(v) if k == "gravity" else v) for k, v in dict(meta["robot"]).items()})
        cam = meta.get("camera")
        if not cam or any(k not in cam for k in ("K", "R_CB", "t_CB")):
            raise ValueError("meta must hold 'camera' with K, R_CB and t_CB")
        K, R, t = (np.asarray(cam[k], dtype=float) for k in ("K", "R_CB", "t_CB"))
        t = t.reshape(3)
        tip_cap = meta.get("tip_cap", "flat")
        if tip_cap not in ("flat", "round"):
            raise ValueError(f"meta['tip_cap'] must be 'flat' or 'round', got {tip_cap!r}")
        plate = cosserat.Plate.from_meta(meta.get("plane"), PLATE_POSITION_STD)
        plane_C = None if plate is None else shape.plane_to_camera(plate.point, plate.normal, R, t)
        return cls(robot, K, R, t, shape.base_pixel(K, R, t), -R.T @ t, plate, plane_C, tip_cap)


def robot_from_meta(meta: dict) -> cosserat.TendonRobot:
    """The declared TendonRobot of meta["robot"] (keyword arguments, SI)."""
    return Rig.from_meta(meta).robot


def reconstruct_points(mask, depth, rig: Rig, n_points: int = N_POINTS):
    """One frame's mask (H,W) bool and z-depth (H,W) m -> (points (M,3) m in B base→tip, tip_observed, Reconstruction).

    Uses the rig's rod length, tip cap and plate; keeps the points that depth supports. ``tip_observed`` is
    True when the last point is the visible tip centre (not cut by the image border, an occluder or the
    plate). Raises ValueError when the rod cannot be reconstructed.
    """
    rec = shape.reconstruct(np.asarray(mask, bool), np.asarray(depth, float), rig.K, rig.base_uv,
                            rod_radius=rig.robot.radius, n_points=n_points, rod_length=rig.robot.length,
                            tip_cap=rig.tip_cap, plane=rig.plane_C)
    pts = rec.to_base(rig.R_CB, rig.t_CB)
    if rec.valid.sum() >= max(4, n_points // 3):
        pts = pts[rec.valid]
    gap = float(np.linalg.norm(pts[0]))
    if gap > 0.2 * rig.robot.length:
        raise ValueError(f"the reconstructed rod starts {gap * 1e3:.1f} mm from the calibrated base (a failed "
                         "segmentation or depth alignment)")
    tip_observed = not (rec.tip_occluded or rec.tip_on_plane) and bool(rec.valid[-1])
    return pts, tip_observed, rec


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


def frame_of(seq, key: str, k: int) -> np.ndarray:
    """Array ``key`` of frame k of a sequence, reading only that frame when the sequence supports it."""
    if hasattr(seq, "read"):
        return seq.read(key, slice(k, k + 1))[0]
    return seq[key][k]


# --- calibration on the training split ------------------------------------------------------------------
def contact_of(seq) -> np.ndarray:
    """Per-frame contact (T,) bool: the sequence's own flags, else |F| > 0 (the sensor reads a load)."""
    if "contact" in seq.keys():
        return np.asarray(seq["contact"], bool)
    return np.linalg.norm(np.asarray(seq["force"], float), axis=1) > 0


def _pick(pairs: list, n: int, rng) -> list:
    if len(pairs) <= n:
        return list(pairs)
    return [pairs[i] for i in np.sort(rng.choice(len(pairs), n, replace=False))]


def initial_tension_map(meta: dict, n: int, scan=None) -> tuple[cosserat.PWMTensionMap, str]:
    """The map the calibration starts from and how it was chosen.

    The dataset's actuation datasheet (meta["actuation"]["tension_max"] / pwm_max) when it has one; otherwise
    the linear gain among 0.5 … 50 N at full PWM that best explains the contact-free frames ``scan``
    (callable gain -> misfit), so that no rig constant is assumed. The map's ``hold`` (how the drive moved
    between logged PWM samples) is the rig's declared meta["pwm_hold"], default "linear".
    """
    pwm_max = float(meta.get("pwm_max") or 0.0)
    if not pwm_max > 0:
        raise ValueError("meta['pwm_max'] must be a positive number (the PWM at full command)")
    hold = meta.get("pwm_hold", "linear")
    if hold not in cosserat.actuation.HOLDS:
        raise ValueError(f"meta['pwm_hold'] must be one of {cosserat.actuation.HOLDS}, got {hold!r}")
    act = meta.get("actuation") or {}
    if "tension_max" in act:
        return (replace(cosserat.PWMTensionMap.linear(n, float(act["tension_max"]) / pwm_max), pwm_scale=pwm_max,
                        hold=hold), "datasheet: actuation.tension_max / pwm_max")
    if scan is None:
        raise ValueError("the dataset gives no actuation datasheet (meta['actuation']['tension_max']) and no frames "
                         "to scan the gain on")
    gains = np.geomspace(0.5, 50.0, 13) / pwm_max
    misfit = np.array([scan(g) for g in gains])
    if not np.any(np.isfinite(misfit)):
        raise ValueError("no training frame could be explained by any linear PWM map (0.5-50 N at full PWM)")
    g = float(gains[int(np.argmin(misfit))])
    return (replace(cosserat.PWMTensionMap.linear(n, g), pwm_scale=pwm_max, hold=hold),
            f"scanned: {g * pwm_max:.2f} N at full PWM fits best")


@dataclass
class SharedCalibration:
    """What every physics method of a run shares: the calibrated rig model, priors and the frames used."""

    rig: Rig
    robot: cosserat.TendonRobot
    tension_map: cosserat.PWMTensionMap
    prior: cosserat.ForcePrior
    contact_probability: float
    frames: dict            # kind -> list of (tensions (n,), force (3,), points, tip_observed, contact)
    record: dict = field(default_factory=dict)
    frame_ids: dict = field(default_factory=dict)   # kind -> [(sequence name, frame)] of the frames used


@dataclass
class ModelCalibration:
    """A rod model's error model on this rig: noise, tension error, the coverage check's scale factor, and
    the plate as this model should see it (its contact term's std includes the model's own tip error)."""

    noise: cosserat.PointNoise | None
    tension_prior: cosserat.TensionPrior | None
    inflation: float
    record: dict = field(default_factory=dict)
    plate: cosserat.Plate | None = None
    prior: cosserat.ForcePrior | None = None     # the force prior this model uses (tempered if it had to be)


def calibrate(train: list, meta: dict, config, label: str) -> SharedCalibration:
    """Calibrate the rig model on the training split as the views ``label`` show it (cached for the run)."""
    cache = config.cache.calibration
    if label in cache:
        return cache[label]
    t0 = time.perf_counter()
    rig = Rig.from_meta(meta)
    robot = rig.robot
    counts = getattr(config, "calibration_frames", None) or CALIBRATION_FRAMES[bool(config.quick)]
    rng = np.random.default_rng(config.seed)
    free, touch = [], []
    for i, seq in enumerate(train):
        c = contact_of(seq)
        free.extend((i, int(k)) for k in np.flatnonzero(~c))
        touch.extend((i, int(k)) for k in np.flatnonzero(c))
    pick_free = _pick(free, counts["free"], rng)
    pick_touch = _pick(touch, counts["contact"], rng)
    rest = [p for p in free + touch if p not in set(pick_free) | set(pick_touch)]
    pick_check = _pick(rest, counts["check"], rng)
    used = sorted({i for i, _ in pick_free + pick_touch + pick_check})
    pwm = np.concatenate([np.asarray(train[i]["pwm"], float) for i in used])
    times = np.concatenate([np.asarray(train[i]["time"], float) for i in used])
    labels = np.concatenate([np.full(len(train[i]), i) for i in used])
    offset = dict(zip(used, np.cumsum([0] + [len(train[i]) for i in used[:-1]])))
    observed = {}
    for i, k in tqdm(pick_free + pick_touch + pick_check, desc="calibration: reconstruct frames", leave=False,
                     disable=not config.progress):
        seq = train[i]
        try:
            pts, tip_obs, _ = reconstruct_points(frame_of(seq, "mask", k), frame_of(seq, "depth", k), rig)
        except ValueError:
            continue
        observed[(i, k)] = (pts, tip_obs, np.asarray(frame_of(seq, "force", k), float), bool(contact_of(seq)[k]))
    cal_pairs = [p for p in pick_free + pick_touch if p in observed]
    # the force is the sensor's reading (CONVENTIONS: frames.csv holds the tip force), also on a frame not
    # flagged as plate contact: a rig may load the tip otherwise (free400 hangs loads on a free tip)
    frames = [CalibrationFrame(int(offset[i] + k), observed[(i, k)][0], observed[(i, k)][2]) for i, k in cal_pairs]
    n = robot.n_tendons

    scan_frames = ([f for f in frames if not np.any(f.force)] + [f for f in frames if np.any(f.force)])[:8]

    def scan(gain):
        """Mean point misfit (m) of a few frames with known forces under a linear map of this gain."""
        m = cosserat.PWMTensionMap.linear(n, gain)
        errs = []
        for f in scan_frames:
            sh = cosserat.solve_forward(robot, m.static(pwm[f.index])[0], tip_force=f.force)
            if sh.converged:
                errs.append(np.mean(np.min(np.linalg.norm(f.points[:, None] - sh.positions[None], axis=2), axis=1)))
        return float(np.mean(errs)) if errs else np.inf

    initial, how = initial_tension_map(meta, n, scan)
    record = {"frames_requested": {k: len(v) for k, v in (("free", pick_free), ("contact", pick_touch),
                                                            ("check", pick_check))},
              "frames_reconstructed": len(observed), "initial_map": how, "initial_gain": initial.gain.tolist(),
              "declared_robot": {"youngs_modulus": robot.youngs_modulus, "tendon_offset": robot.tendon_offset}}
    if config.progress:
        print(f"calibrating the rig model on {len(frames)} training frames ({label}) ...", flush=True)
    has_forces = any(np.any(f.force) for f in frames)
    try:
        cal = calibrate_rig(robot, pwm, frames, initial, time=times, sequence=labels, camera_B=rig.camera_B,
                            fit_hysteresis=True, fit_time_constant=True, fit_modulus=has_forces,
                            fit_exponent=True,
                            fit_tendon_offset=False, measure_noise=True,
                            max_iterations=CALIBRATION_ITERATIONS[bool(config.quick)])
        robot_c, tmap = cal.robot, cal.tension_map
        record.update(cal.as_dict())
        record.pop("noise", None)              # each rod model measures its own (calibrate_model)
    except ValueError as e:
        robot_c, tmap = robot, initial
        record.update(converged=False, message=f"calibration failed, nominal model used: {e}")
    # priors from the training split: contact forces (mean, covariance) and how often the tip touches
    # (with a plate, the prior is the contact hypothesis's: contact frames; without one, every frame's load)
    F = np.concatenate([np.asarray(s["force"], float)[contact_of(s) if rig.plate is not None else slice(None)]
                        for s in train] + [np.zeros((0, 3))])
    if len(F) >= 5:
        prior = cosserat.ForcePrior(tuple(F.mean(0)), tuple(map(tuple, (np.cov(F.T) + 1e-6 * np.eye(3)).tolist())))
    else:
        prior = cosserat.ForcePrior.for_robot(robot_c)
    pc = float(np.clip(np.mean(np.concatenate([contact_of(s) for s in train])), 0.02, 0.98))
    record.update(force_prior={"mean_N": list(prior.mean), "std_N": prior.std.tolist()}, contact_probability=pc,
                  seconds=time.perf_counter() - t0)
    tau_all = {}
    for i in used:
        tau_all[i] = tmap.tensions(np.asarray(train[i]["pwm"], float), np.asarray(train[i]["time"], float))
    groups = {}
    for kind, pairs in (("calibration", cal_pairs), ("check", [p for p in pick_check if p in observed])):
        groups[kind] = [(tau_all[i][k], observed[(i, k)][2],
                         observed[(i, k)][0], observed[(i, k)][1], observed[(i, k)][3]) for i, k in pairs]
    ids = {kind: [(str(train[i].name), int(k)) for i, k in pairs]
           for kind, pairs in (("calibration", pick_free + pick_touch), ("check", pick_check))}
    shared = SharedCalibration(rig, robot_c, tmap, prior, pc, groups, record, ids)
    config.records.setdefault("calibration", {})[label] = record
    cache[label] = shared
    return shared


def resolution(rig: Rig) -> float:
    """The reconstruction's resolution (m): RESOLUTION_PX pixels' footprint at the rod's mid-length.

    The floor of every measured noise std: a few training frames whose errors happen to be smooth must not
    yield a white noise of microns, under which any later frame's sub-pixel kink reads as a misfit of tens of σ.
    """
    mid = np.array([0.0, 0.0, 0.5 * rig.robot.length])
    f = float(np.sqrt(rig.K[0, 0] * rig.K[1, 1]))
    return RESOLUTION_PX * float(np.linalg.norm(np.asarray(rig.camera_B, float) - mid)) / f


def coverage_tolerance(n: int) -> float:
    """One binomial standard error of a 2σ coverage measured on n force components at the target rate."""
    return float(np.sqrt(COVERAGE_TARGET * (1.0 - COVERAGE_TARGET) / max(int(n), 1)))


def calibrate_model(shared: SharedCalibration, name: str, side, estimator, config, label: str,
                    frames: dict | None = None, robot=None) -> ModelCalibration:
    """Measure a rod model's error model (noise, tension error) and check its coverage on held-out frames.

    ``side`` is the model's estimator side at ``robot`` (default the calibrated one), ``estimator`` its
    estimate_tip_force; ``frames`` {"calibration": [...], "check": [...]} of (tensions, force, points,
    tip_observed, contact) tuples (default: the shared calibration's).
    """
    cache = config.cache.model_calibration
    key = (label, name)
    if key in cache:
        return cache[key]
    t0 = time.perf_counter()
    frames = shared.frames if frames is None else frames
    robot = shared.robot if robot is None else robot
    cal = frames["calibration"]
    record = {}
    tprior, noise = None, None          # the map's tension error is part of the measured point noise
    if len(cal) >= 4:
        noise = measure_errors(side, np.array([c[0] for c in cal]), np.array([c[1] for c in cal]),
                               [c[2] for c in cal], shared.rig.camera_B, min_std=resolution(shared.rig))
    plate = shared.rig.plate
    gap = float("nan")
    if plate is not None and len(cal) >= 4:
        # a diagnostic: how far the model's tip lands from the plate under the known forces. Widening the
        # contact term by it was measured to lose more (the lateral force the plate pins) than it gains:
        # testbed |Fc| MRE 2.4 -> 3.7 %, second-source coverage unchanged; the coverage check below decides
        gap = contact_gap_std(side, np.array([c[0] for c in cal]), np.array([c[1] for c in cal]), plate)
    record["measured"] = {"noise": None if noise is None else noise.as_dict(), "contact_gap_rms_m": gap,
                          "plate_position_std_m": None if plate is None else plate.position_std}
    check = frames["check"]
    inflation, prior_inflation, coverage = 1.0, 1.0, float("nan")
    tried = []
    prior = shared.prior

    def check_coverage(factor, pfactor):
        nz = noise.scaled(factor)
        tp = None if tprior is None else cosserat.TensionPrior(tprior.absolute * factor, tprior.relative * factor)
        pl = None if plate is None else replace(plate, position_std=plate.position_std * factor)
        pr = _scaled_prior(shared.prior, pfactor)
        z = []
        for tau, F, pts, tip_obs, _ in check:
            try:
                est = estimator(robot, tau, pts, noise=nz, tension_prior=tp, prior=pr, plate=pl,
                                contact_probability=shared.contact_probability, tip_observed=tip_obs)
            except ValueError:
                continue
            if est.converged:
                z.append(np.abs(est.force - F) <= 2 * est.std + 1e-9)
        cov = float(np.mean(z)) if z else float("nan")
        tried.append([factor, pfactor, cov, len(z)])
        return cov

    def reached(cov) -> bool:
        """The held-out coverage is not below the target by more than its sampling error (one binomial
        standard error over the checked force components): a plateau a step short of 0.95 is not bought
        with a doubled noise scale, whose only other effect is a worse estimate."""
        n = 3 * tried[-1][3] if tried else 0
        return bool(np.isfinite(cov) and n and cov >= COVERAGE_TARGET - coverage_tolerance(n))

    if noise is not None and len(check) >= 10:
        # the measured error model first; if even 8x the noise does not cover the held-out errors, what the
        # data cannot see is mis-stated too: temper the force prior as well
        steps = [(f, 1.0) for f in INFLATION_STEPS] + [(INFLATION_STEPS[-1], p) for p in PRIOR_INFLATION_STEPS]
        for factor, pfactor in steps:
            coverage = check_coverage(factor, pfactor)
            inflation, prior_inflation = factor, pfactor
            if reached(coverage):
                break
        noise = noise.scaled(inflation)
        if tprior is not None:
            tprior = cosserat.TensionPrior(tprior.absolute * inflation, tprior.relative * inflation)
        if plate is not None:
            plate = replace(plate, position_std=plate.position_std * inflation)
        prior = _scaled_prior(shared.prior, prior_inflation)
    record.update(inflation=inflation, prior_inflation=prior_inflation, check_coverage_2sigma=coverage,
                  check_frames=len(check), tried=tried, seconds=time.perf_counter() - t0,
                  coverage_tolerance=coverage_tolerance(3 * tried[-1][3]) if tried and tried[-1][3] else None,
                  coverage_target_reached=reached(coverage))
    if not record["coverage_target_reached"] and config.progress and np.isfinite(coverage):
        print(f"compare: {name}: held-out 2-sigma coverage {coverage:.2f} below {COVERAGE_TARGET} even with the "
              "error model and prior tempered: its uncertainty is optimistic on this rig", flush=True)
    out = ModelCalibration(noise, tprior, inflation, record, plate, prior)
    cache[key] = out
    return out


# --- along a sequence ----------------------------------------------------------------------------------
def estimate_along(estimator, shared: SharedCalibration, model: ModelCalibration, tensions: np.ndarray,
                   points: list, tip_observed: np.ndarray, desc: str = "", progress: bool = True):
    """Warm-started estimates over one sequence -> (forces (T,3), std (T,3), valid (T,), seconds (T,), info, shapes,
    covariances (T,3,3) N^2).

    ``estimator(robot, tau, pts, warm_start, **statistics)`` is a tip-force estimator (Cosserat, PCC, PRB), fed
    the calibrated robot, priors, plate and error model. Each frame starts from the last converged estimate
    (the estimator itself falls back to a cold start). A frame that does not converge, or has no points, is
    invalid and NaN: never used. ``shapes`` holds each valid frame's fitted centreline (K, 3) m in B.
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
        try:
            est = estimator(shared.robot, tensions[k], points[k], prev, noise=model.noise,
                            tension_prior=model.tension_prior,
                            prior=model.prior if model.prior is not None else shared.prior,
                            plate=model.plate if model.plate is not None else shared.rig.plate,
                            contact_probability=shared.contact_probability, tip_observed=bool(tip_observed[k]))
        except ValueError as e:                 # points the estimator refuses (it says why): an invalid frame
            seconds[k] = time.perf_counter() - t0
            messages[k], prev = str(e), None
            continue
        seconds[k] = time.perf_counter() - t0
        if est.converged and np.all(np.isfinite(est.force)):
            forces[k], stds[k], valid[k], prev = est.force, est.std, True, est
            covs[k] = est.covariance
            p_contact[k] = est.contact_probability
            shapes[k] = est.shape.positions
        else:
            messages[k] = est.message or "not converged"
            prev = None
    info = {"not_converged": int(T - valid.sum()), "messages": {str(k): v for k, v in list(messages.items())[:10]}}
    if shared.rig.plate is not None and valid.any():
        info["mean_contact_probability"] = float(np.nanmean(p_contact))
    return forces, stds, valid, seconds, info, shapes, covs
