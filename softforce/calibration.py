"""Calibrating the rig model on the frames of known load: the choice of frames, the rig calibration and the priors.

- **frames** — from the training sequences, a seeded draw of contact-free frames, contact frames and
  held-out check frames (the check frames never enter the fit; :mod:`softforce.error_model` uses them);
- **rig model** — ``cosserat.calibrate_rig`` on the frames whose tip force is known (contact-free frames,
  F = 0, and contact frames with the force sensor's reading): the PWM → tension map and Young's modulus
  (priors at the declared values); :func:`refit_rig` repeats that fit on a subset of those frames (the
  cross-validated check's folds);
- **priors** — the force prior is the training contact forces' mean and covariance; the prior probability
  of contact their frequency.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from tqdm.auto import tqdm

import cosserat
from cosserat.calibration import CalibrationFrame, calibrate_rig

from .reconstruction import reconstruct_points
from .rig import Rig

#: training frames of each kind used by the calibration (default, quick)
CALIBRATION_FRAMES = {False: {"free": 50, "contact": 50, "check": 80}, True: {"free": 24, "contact": 24, "check": 40}}
CALIBRATION_ITERATIONS = {False: 15, True: 8}
#: what ``cosserat.calibrate_rig`` fits (beside the modulus, fitted when some frame has a known force)
RIG_FIT = {"fit_hysteresis": True, "fit_time_constant": True, "fit_exponent": True, "fit_tendon_offset": False}
#: the datasheet's relative tolerance on Young's modulus: the modulus prior's std, and the force scale's
#: uncertainty when no frame of known load fixes it
MODULUS_TOLERANCE = 0.06


def contact_of(seq) -> np.ndarray:
    """Per-frame contact (T,) bool: the sequence's own flags, else |F| > 0 (the sensor reads a load)."""
    if "contact" in seq.keys():
        return np.asarray(seq["contact"], bool)
    return np.linalg.norm(np.asarray(seq["force"], float), axis=1) > 0


def frame_of(seq, key: str, k: int) -> np.ndarray:
    """Array ``key`` of frame k of a sequence, reading only that frame when the sequence supports it."""
    if hasattr(seq, "read"):
        return seq.read(key, slice(k, k + 1))[0]
    return seq[key][k]


def _pick(pairs: list, n: int, rng) -> list:
    if len(pairs) <= n:
        return list(pairs)
    return [pairs[i] for i in np.sort(rng.choice(len(pairs), n, replace=False))]


def truth_frames(train: list, counts: dict, seed: int = 0) -> dict:
    """{"calibration", "check"} frames (tensions, force, points, tip_observed, contact) from training sequences'
    true centrelines and tensions (the diagnostic rows fed the truth): 3 frames of every sequence (seeded), the
    first counts["free"] + counts["contact"] for the calibration, the next counts["check"] to check on."""
    rng = np.random.default_rng(seed)
    picks = []
    for seq in train:
        contact = contact_of(seq)
        tau, F, C = (np.asarray(seq[k], float) for k in ("tension", "force", "centreline"))
        for k in rng.choice(len(seq), min(len(seq), 3), replace=False):
            picks.append((tau[k], F[k] if contact[k] else np.zeros(3), C[k], True, bool(contact[k])))
    n_cal = counts["free"] + counts["contact"]
    order = rng.permutation(len(picks))
    return {"calibration": [picks[i] for i in order[:n_cal]],
            "check": [picks[i] for i in order[n_cal: n_cal + counts["check"]]]}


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
    """What every rod model on a rig shares: the calibrated rig model, priors and the frames used.

    ``frames`` kind ("calibration", "check") -> list of (tensions (n,), force (3,), points, tip_observed,
    contact); ``groups`` kind -> the training sequence index of each of those frames (for cross-validation).
    """

    rig: Rig
    robot: cosserat.TendonRobot
    tension_map: cosserat.PWMTensionMap
    prior: cosserat.ForcePrior
    contact_probability: float
    frames: dict
    record: dict = field(default_factory=dict)
    frame_ids: dict = field(default_factory=dict)   # kind -> [(sequence name, frame)] of the frames used
    groups: dict = field(default_factory=dict)
    fit_data: dict = field(default_factory=dict)    # what refit_rig needs (the fit's inputs); empty: no refit
    refits: dict = field(default_factory=dict)      # refit_rig's results, by the frames it kept


FAILED = "calibration failed"   # how a rig fit's record message begins when the fit raised (nominal model used)


def fit_failed(record: dict) -> bool:
    """True when a rig calibration's record says its fit failed outright (the declared robot and the initial map
    were returned: no estimate of its own), as opposed to stopping short of convergence."""
    return str(record.get("message", "")).startswith(FAILED)


def rig_converged(record: dict) -> tuple[bool, str]:
    """(False, why) when a rig calibration's record says its fit did not converge (the iteration limit, no descent
    step, a map the frames leave undetermined) or failed, else (True, "")."""
    message = str(record.get("message", ""))
    if fit_failed(record) or not record.get("converged", True):
        return False, message or "not converged"
    return True, ""


def calibrate_shared(train: list, meta: dict, *, counts: dict, seed: int = 0, max_iterations: int = 15,
                     progress: bool = False, label: str = "") -> SharedCalibration:
    """Calibrate the rig model on training sequences (each with "mask", "depth" (m), "pwm", "time", "force").

    ``counts`` {"free", "contact", "check"}: how many frames of each kind to draw (seeded by ``seed``);
    ``max_iterations`` the rig fit's limit. Returns the SharedCalibration (its ``record`` says how it went).
    """
    t0 = time.perf_counter()
    rig = Rig.from_meta(meta)
    robot = rig.robot
    rng = np.random.default_rng(seed)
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
    if not used:
        raise ValueError("no training frame to calibrate on (the training sequences are empty)")
    pwm = np.concatenate([np.asarray(train[i]["pwm"], float) for i in used])
    times = np.concatenate([np.asarray(train[i]["time"], float) for i in used])
    labels = np.concatenate([np.full(len(train[i]), i) for i in used])
    offset = dict(zip(used, np.cumsum([0] + [len(train[i]) for i in used[:-1]])))
    observed = {}
    for i, k in tqdm(pick_free + pick_touch + pick_check, desc="calibration: reconstruct frames", leave=False,
                     disable=not progress):
        seq = train[i]
        try:
            pts, tip_obs, _ = reconstruct_points(frame_of(seq, "mask", k), frame_of(seq, "depth", k), rig)
        except ValueError:
            continue
        observed[(i, k)] = (pts, tip_obs, np.asarray(frame_of(seq, "force", k), float), bool(contact_of(seq)[k]))
    cal_pairs = [p for p in pick_free + pick_touch if p in observed]
    # the force is the sensor's reading (docs/conventions.md: frames.csv holds the tip force), also on a frame not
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
    if progress:
        print(f"calibrating the rig model on {len(frames)} training frames ({label}) ...", flush=True)
    fit_data = {"robot": robot, "pwm": pwm, "time": times, "sequence": labels, "frames": frames,
                "initial": initial, "camera_B": rig.camera_B, "max_iterations": int(max_iterations),
                "history": {i: (np.asarray(train[i]["pwm"], float), np.asarray(train[i]["time"], float))
                            for i in used}}
    robot_c, tmap, fit = _fit_rig(fit_data, frames, max_iterations)
    record.update(fit)
    if progress:
        print(f"rig model ({label}): Young's modulus {robot_c.youngs_modulus / 1e6:.4g} MPa (declared "
              f"{robot.youngs_modulus / 1e6:.4g}, fit's std {100 * fitted_scale_std(record)[0]:.2g} %); "
              f"{record.get('message', '')}", flush=True)
    fit_data["loads"] = [(np.asarray(s["force"], float), contact_of(s)) for s in train]
    prior, pc = priors_of(fit_data["loads"], rig.plate is not None, robot_c)
    record.update(force_prior={"mean_N": list(prior.mean), "std_N": prior.std.tolist()}, contact_probability=pc,
                  seconds=time.perf_counter() - t0)
    groups, seq_of = {}, {}
    fit_data["pairs"] = {"calibration": cal_pairs, "check": [p for p in pick_check if p in observed]}
    for kind, pairs in fit_data["pairs"].items():
        groups[kind] = frames_under(tmap, fit_data, kind, observed)
        seq_of[kind] = [int(i) for i, _ in pairs]
    fit_data["observed"] = observed
    ids = {kind: [(str(train[i].name), int(k)) for i, k in pairs]
           for kind, pairs in (("calibration", pick_free + pick_touch), ("check", pick_check))}
    return SharedCalibration(rig, robot_c, tmap, prior, pc, groups, record, ids, seq_of, fit_data)


def fitted_scale_std(record: dict) -> tuple[float, str]:
    """The standard deviation of log(modulus) that a rig calibration's ``record`` gives -> (std, where it comes
    from): its own fit's (the Gauss–Newton curvature under the measured noise), or the datasheet's
    MODULUS_TOLERANCE when no frame of known load fixed the modulus. A fit that did not converge (the modulus at
    the edge of its search, the iteration limit) says nothing of where its optimum lies: then at least the
    datasheet's tolerance and the distance the fit moved the modulus from its declared value. Shapes fix only
    τ/E and F/E: this is the uncertainty of the one scale that every force estimate on the rig shares
    (softforce.error_model adds it to the covariance)."""
    fitted = (record.get("parameters") or {}).get("log_modulus")
    if fitted is None or not np.isfinite(fitted[1]):
        return MODULUS_TOLERANCE, "the datasheet's tolerance (no frame of known load fixed the modulus)"
    if not rig_converged(record)[0]:
        return (max(float(fitted[1]), abs(float(fitted[0])), MODULUS_TOLERANCE),
                "the rig fit did not converge: at least the datasheet's tolerance and the modulus's departure from it")
    return float(fitted[1]), "the rig fit's"


def priors_of(loads: list, plate: bool, robot: cosserat.TendonRobot) -> tuple[cosserat.ForcePrior, float]:
    """The force prior and the prior probability of contact of training sequences ``loads`` [(forces (T, 3) N,
    contact (T,) bool)]: with a plate the contact forces' mean and covariance (the contact hypothesis's), without
    one every frame's; the robot's default prior below 5 forces. The probability is clipped to 0.02 … 0.98."""
    F = np.concatenate([f[c] if plate else f for f, c in loads] + [np.zeros((0, 3))])
    if len(F) >= 5:
        prior = cosserat.ForcePrior(tuple(F.mean(0)), tuple(map(tuple, (np.cov(F.T) + 1e-6 * np.eye(3)).tolist())))
    else:
        prior = cosserat.ForcePrior.for_robot(robot)
    pc = float(np.clip(np.mean(np.concatenate([c for _, c in loads] + [np.zeros(0, bool)])), 0.02, 0.98))
    return prior, pc


def _fit_rig(data: dict, frames: list, max_iterations: int):
    """``cosserat.calibrate_rig`` on ``frames`` (CalibrationFrame) with a calibration's inputs ``data``, from its
    initial map and with its whitened second stage -> (robot, tension map, record); a failed fit gives the
    declared robot and the initial map, and says so. No noise is measured at the result: each rod model
    measures its own (softforce.error_model)."""
    try:
        cal = calibrate_rig(data["robot"], data["pwm"], frames, data["initial"],
                            time=data["time"], sequence=data["sequence"], camera_B=data["camera_B"],
                            fit_modulus=any(np.any(f.force) for f in frames), measure_noise=False, whiten=True,
                            max_iterations=max_iterations, modulus_tolerance=MODULUS_TOLERANCE, **RIG_FIT)
    except ValueError as e:
        return data["robot"], data["initial"], {"converged": False,
                                                "message": f"{FAILED}, nominal model used: {e}"}
    record = cal.as_dict()
    record.pop("noise", None)              # None: not measured here
    return cal.robot, cal.tension_map, record


def frames_under(tmap: cosserat.PWMTensionMap, data: dict, kind: str, observed: dict | None = None) -> list:
    """A calibration's frames of ``kind`` ("calibration" | "check") as (tensions, force, points, tip_observed,
    contact) tuples, their tensions under the map ``tmap`` (each frame's whole sequence mapped)."""
    observed = data["observed"] if observed is None else observed
    pairs = data["pairs"][kind]
    tau = {i: tmap.tensions(*data["history"][i]) for i in sorted({i for i, _ in pairs})}
    return [(tau[i][k], observed[(i, k)][2], observed[(i, k)][0], observed[(i, k)][1], observed[(i, k)][3])
            for i, k in pairs]


def refit_rig(shared: SharedCalibration, keep, max_iterations: int | None = None):
    """The rig fit repeated on the calibration frames at positions ``keep`` (of shared.frames["calibration"])
    only, by the whole calibration's own procedure (its initial map, its whitened second stage, its iteration
    limit unless ``max_iterations``) -> (robot, tension map, record with "frames_used": the kept frames'
    (sequence index, frame)); cached on ``shared``. The cross-validated check's folds and the force scale's
    jackknife are then replicates of the fit they check (where the frames determine the map weakly, a fit by
    another procedure lands elsewhere, and the check would vouch for another model than the one it checks).
    Raises ValueError when the calibration holds no fit inputs (a loaded or hand-made one)."""
    data = shared.fit_data
    if not data:
        raise ValueError("this rig calibration holds no fit inputs (fit_data) to refit on")
    max_iterations = data["max_iterations"] if max_iterations is None else max_iterations
    keep = tuple(sorted(int(j) for j in keep))
    key = (keep, int(max_iterations))
    if key not in shared.refits:
        robot, tmap, record = _fit_rig(data, [data["frames"][j] for j in keep], max_iterations)
        record["frames_used"] = [tuple(map(int, data["pairs"]["calibration"][j])) for j in keep]
        shared.refits[key] = (robot, tmap, record)
    return shared.refits[key]
