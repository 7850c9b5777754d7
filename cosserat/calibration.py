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
from .forward import solve_forward
from .inverse import CosseratSide
from .noise import PointNoise, ResidualSample, directions, fit_point_noise, whitening
from .robot import TendonRobot
from .validation import as_count, as_points, as_tolerance

__all__ = ["CalibrationFrame", "RigCalibration", "calibrate_rig", "measure_errors", "measure_noise", "contact_gap_std",
           "undetermined_motors"]

# finite-difference steps per parameter kind: gain N/PWM, deadband PWM, hysteresis (-), time constant s,
# log modulus (-), tendon offset m
_FD_STEP = {"gain": 1e-7, "deadband": 1e-4, "hysteresis": 1e-6, "time_constant": 1e-6, "log_modulus": 1e-4,
            "tendon_offset": 1e-6, "pretension": 1e-6, "exponent": 1e-6}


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


def _sequences(sequence, T: int) -> list[np.ndarray]:
    """Frame indices of each sequence, in order of first appearance, from labels (T,) (None: one sequence)."""
    if sequence is None:
        return [np.arange(T)]
    labels = np.asarray(sequence)
    if labels.shape != (T,):
        raise ValueError(f"sequence must hold one label per PWM frame, shape ({T},), got {labels.shape}")
    _, first = np.unique(labels, return_index=True)
    return [np.flatnonzero(labels == labels[i]) for i in np.sort(first)]


def _varied(robot: TendonRobot, log_modulus: float, offset: float) -> TendonRobot:
    return replace(robot, youngs_modulus=robot.youngs_modulus * float(np.exp(log_modulus)),
                   tendon_offset=float(offset))


MIN_FREE_FRAMES = 20   # contact-free frames enough to calibrate the map on them alone
OUTLIER_FACTOR = 4.0   # noise measurement: frames beyond 4x the median RMS misfit are outliers, not noise
ALONG_WEIGHT = 0.05    # the end points' along-rod residuals weigh this much (20x their measured std)
PREDICTED_DECREASE = 1e-3  # a Gauss–Newton step predicted to lower the weighted cost (≈ χ²) by less moves every
                           # parameter by a few % of its std: a minimum (the rod solves' tolerance hides less)
ROBUST_FRAME = 3.0     # frames whose RMS misfit exceeds 3x the median are down-weighted (failed reconstructions)


class _Weights:
    """Weights of the calibration residuals: 1/σ per direction (depth, lateral, along; anisotropic iid) and a
    robust per-frame factor min(1, 3 median / rms) that keeps failed reconstructions from steering the fit."""

    def __init__(self, camera_B, noise: PointNoise | None = None):
        self.camera_B = camera_B
        self.sd = None            # (depth, lateral, along) m; None: unit weights (metres)
        self.frame = {}           # frame index -> factor (robust), 1 when absent
        self.noise = noise        # a measured PointNoise: whiten with it (correlated errors count once)

    def apply(self, e, J, match, j=None):
        """Weighted residual rows (r,) and Jacobian (r, p) of point residuals e (M, 3), J (M, 3, p) of frame j."""
        w = self.frame.get(j, 1.0)
        r, A = self._apply(e, J, match)
        return w * r, w * A

    def _apply(self, e, J, match):
        # the first and last points always carry an along-rod row (zero where matched inside the curve: the
        # residuals of matched_residuals have no tangential part there), so the row count never changes.
        # Those rows are down-weighted ALONG_WEIGHT: the rod's length (its axial strain) depends on the sum of
        # the tensions, which is what the map gets least right, and would bias the modulus; bending is fitted
        ends = np.zeros(len(e), bool)
        ends[[0, -1]] = True
        if self.noise is not None:
            W = whitening(self.noise, match.s, match.points, match.tangents, ends)
            r, A = W.rows(e, J)
            r[-2:] *= ALONG_WEIGHT
            A[-2:] *= ALONG_WEIGHT
            return r, A
        if self.camera_B is None or self.sd is None:
            return e.ravel(), J.reshape(-1, J.shape[2])
        d, l = directions(match.points, match.tangents, self.camera_B)
        end = np.flatnonzero(ends)
        t = match.tangents[end]
        along = ALONG_WEIGHT / self.sd[2]
        rows = [np.einsum("ij,ij->i", e, d) / self.sd[0], np.einsum("ij,ij->i", e, l) / self.sd[1],
                np.einsum("ij,ij->i", e[end], t) * along]
        jacs = [np.einsum("ijp,ij->ip", J, d) / self.sd[0], np.einsum("ijp,ij->ip", J, l) / self.sd[1],
                np.einsum("ijp,ij->ip", J[end], t) * along]
        return np.concatenate(rows), np.vstack(jacs)

    def update(self, res: list) -> None:
        """Re-estimate the three scales (m, robust, floored at 1 µm) and the frame factors from residuals
        res (list of (e, J, match) or None, one per frame)."""
        items = [(j, x) for j, x in enumerate(res) if x is not None]
        if not items:
            return
        if self.camera_B is not None and self.noise is None:
            samples = [_sample(e, mt, self.camera_B) for _, (e, _, mt) in items]
            comp = [np.concatenate([getattr(s, k) for s in samples]) for k in ("depth", "lateral", "along_end")]
            self.sd = tuple(max(float(1.4826 * np.median(np.abs(c))) if c.size else 1e-3, 1e-6) for c in comp)
        rms = {}
        for j, (e, J, mt) in items:
            r, _ = self._apply(e, np.zeros(e.shape + (1,)), mt)
            rms[j] = float(np.sqrt(np.mean(r**2)))
        med = float(np.median(list(rms.values())))
        self.frame = {j: min(1.0, ROBUST_FRAME * med / v) if v > 0 else 1.0 for j, v in rms.items()}

    @property
    def outliers(self) -> int:
        """Frames down-weighted as outliers."""
        return sum(w < 1.0 for w in self.frame.values())


def _sample(e, match, camera_B) -> ResidualSample:
    d, l = directions(match.points, match.tangents, camera_B)
    end = np.flatnonzero(~match.interior)
    return ResidualSample(match.s.copy(), np.einsum("ij,ij->i", e, d), np.einsum("ij,ij->i", e, l),
                          np.einsum("ij,ij->i", e[end], match.tangents[end]))


def calibrate_rig(robot: TendonRobot, pwm, frames: list, initial: PWMTensionMap, *, time=None, sequence=None,
                  camera_B=None, fit_hysteresis: bool = False, fit_time_constant: bool = False,
                  fit_modulus: bool = False, fit_tendon_offset: bool = False, modulus_tolerance: float = 0.06,
                  offset_tolerance: float = 3e-4, measure_noise: bool = True, max_iterations: int = 15,
                  tol: float = 1e-6, fit_pretension: bool = False, fit_exponent: bool = False) -> RigCalibration:
    """Fit the PWM → tension map (and optionally E and d) to frames with known tip forces; measure the noise.

    Takes the declared robot, PWM (T, n) of one or more whole sequences in time order (``time`` (T,) s and
    ``sequence`` (T,) labels as for the map's lag and friction), ``frames`` a list of CalibrationFrame
    (rows of that history with observed points and known forces), the starting map, the camera centre
    ``camera_B`` (3,) m in B (anisotropic weights and noise directions; None: isotropic), the parameters to fit,
    the priors' standard deviations (relative for the modulus, metres for the offset), and whether to measure
    the point noise (needs at least 4 frames). Returns a RigCalibration; it is not converged, and says why,
    when a motor's gain and deadband are not determined by the frames (:func:`undetermined_motors`).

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
    runs = _sequences(sequence, len(np.atleast_2d(pwm)))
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
    st = _fit_map(robot, pwm, base, initial, time, sequence, camera_B, fit_hysteresis, fit_time_constant,
                  fit_tendon_offset, offset_tolerance, max_iterations, tol, fit_modulus=joint,
                  modulus_tolerance=modulus_tolerance, **shape_kw)
    stage1_weights = st["weights"]
    noise = None
    if measure_noise and len(frames) >= 4:
        # stage 2: again, whitened by the noise those residuals show (errors correlated along the rod then
        # count once, so the priors keep what the data cannot tell apart)
        noise = _noise_at(st["robot"], st["map"], pwm, base, time, runs, camera)
        if noise is not None:
            st = _fit_map(robot, pwm, base, st["map"], time, sequence, camera_B, fit_hysteresis,
                          fit_time_constant, fit_tendon_offset, offset_tolerance, max_iterations, tol,
                          start=st["robot"], noise=noise, fit_modulus=joint, modulus_tolerance=modulus_tolerance,
                          **shape_kw)
    m, rb = st["map"], st["robot"]
    params = dict(st["params"])
    # stage 3: the common scale of modulus and tensions, which shapes alone cannot see (they depend on τ/E),
    # fixed by the frames whose tip force the sensor measured. Independent per-direction weights here: a
    # noise model measured before this scale is known has absorbed the scale's own misfit as "noise"
    if fit_modulus and len(loaded) >= 2 and not joint:
        k, sd = _fit_force_scale(rb, m, pwm, loaded, time, sequence, camera_B, stage1_weights, modulus_tolerance)
        rb = replace(rb, youngs_modulus=rb.youngs_modulus * k)
        m = replace(m, gain=m.gain * k, pretension=m.pretension * k, saturation=m.saturation * k)
        params["log_modulus"] = (float(np.log(rb.youngs_modulus / robot.youngs_modulus)), sd)
    if measure_noise and len(frames) >= 4:
        noise = _noise_at(rb, m, pwm, frames, time, runs, camera)
    converged, message = st["converged"], st["message"]
    undetermined = undetermined_motors(np.atleast_2d(np.asarray(pwm, float)), np.array([f.index for f in frames]), m)
    if undetermined:
        converged, message = False, f"not determined by these frames: {undetermined}; the other parameters: {message}"
    return RigCalibration(rb, m, noise, st["rms"], st["iterations"], converged, message, st["n_frames"], params)


def _noise_at(robot, m, pwm, frames, time, runs, camera):
    """The PointNoise of frames (known forces) at a calibrated robot and map (see measure_errors)."""
    idx = np.array([int(f.index) for f in frames])
    tau = _map_tensions(m, pwm, idx, time, runs)
    return measure_errors(CosseratSide(robot), tau, np.array([np.asarray(f.force, float) for f in frames]),
                          [np.asarray(f.points, float) for f in frames], camera)


def _map_tensions(m: PWMTensionMap, pwm, idx, time, runs) -> np.ndarray:
    """Tensions (F, n) N of the PWM history rows idx under map m (each sequence run through the map)."""
    tau = np.empty_like(pwm)
    for r in runs:
        tau[r] = m.tensions(pwm[r], None if time is None else time[r])
    return tau[idx]


def _fit_force_scale(robot, m, pwm, frames, time, sequence, camera_B, weights, tolerance):
    """The common scale k of modulus and tensions that best explains frames with known forces (log-normal prior
    of std ``tolerance`` at 1): a grid over log k refined by a parabola; returns (k, std of log k)."""
    idx = np.array([int(f.index) for f in frames])
    runs = _sequences(sequence, len(pwm))
    tau0 = _map_tensions(m, pwm, idx, time, runs)
    w = _Weights(None if camera_B is None else np.asarray(camera_B, float), weights.noise)
    w.sd = weights.sd
    warms = {}

    def cost(logk):
        k = float(np.exp(logk))
        rb = replace(robot, youngs_modulus=robot.youngs_modulus * k)
        side = CosseratSide(rb)
        total, res = 0.0, []
        for j, f in enumerate(frames):
            sh = solve_forward(rb, tau0[j] * k, tip_force=f.force, warm_start=warms.get(j))
            if not sh.converged:
                res.append(None)
                continue
            warms[j] = sh
            e, J, match = matched_residuals(side, sh.base_loads, np.asarray(f.force, float), tau0[j] * k,
                                            np.asarray(f.points, float))
            res.append((e, None, match))
        if not w.frame:
            w.update(res)
        for j, x in enumerate(res):
            if x is None:
                total += 1e6                     # a load the model cannot carry at this scale
                continue
            r, _ = w.apply(x[0], np.zeros(x[0].shape + (1,)), x[2], j)
            total += float(r @ r)
        return total + (logk / tolerance) ** 2

    grid = np.linspace(-3 * tolerance, 3 * tolerance, 9)
    values = np.array([cost(g) for g in grid])
    b = int(np.argmin(values))
    lo, hi = max(b - 1, 0), min(b + 1, len(grid) - 1)
    x3 = np.linspace(grid[lo], grid[hi], 5)
    v3 = np.array([cost(g) for g in x3])
    a2, a1, _ = np.polyfit(x3, v3, 2)
    best = float(np.clip(-a1 / (2 * a2), x3[0], x3[-1])) if a2 > 0 else float(x3[int(np.argmin(v3))])
    sd = float(np.sqrt(2.0 / (2 * a2))) if a2 > 0 else float(tolerance)    # cost = χ²: curvature/2 = 1/σ²
    return float(np.exp(best)), sd


def _fit_map(robot, pwm, frames, initial, time, sequence, camera_B, fit_hysteresis, fit_time_constant,
             fit_tendon_offset, offset_tolerance, max_iterations, tol, start=None, noise=None,
             fit_modulus=False, modulus_tolerance=0.06, fit_pretension=False, fit_exponent=False) -> dict:
    """Levenberg–Marquardt on the map (and E, d, priors at the declared ``robot``'s) over frames with known
    forces, from the map ``initial`` and the robot ``start``; whitened by ``noise`` when given."""
    start = robot if start is None else start
    pwm = np.atleast_2d(np.asarray(pwm, dtype=float))
    n = robot.n_tendons
    if pwm.ndim != 2 or pwm.shape[1] != n:
        raise ValueError(f"pwm must have shape (T, {n}), got {pwm.shape}")
    if not np.all(np.isfinite(pwm)):
        raise ValueError("pwm must be finite")
    T = len(pwm)
    if len(initial.gain) != n:
        raise ValueError(f"initial map has {len(initial.gain)} motors, the robot {n} tendons")
    if time is not None:
        time = np.asarray(time, dtype=float)
        if time.shape != (T,) or not np.all(np.isfinite(time)):
            raise ValueError(f"time must be finite with shape ({T},), got shape {time.shape}")
    elif fit_time_constant or initial.time_constant > 0:
        raise ValueError("time (s) is required to fit or apply a lag time constant")
    runs = _sequences(sequence, T)
    if time is not None and any(np.any(np.diff(time[r]) < 0) for r in runs):
        raise ValueError("time must be non-decreasing within each sequence")
    frames = list(frames)
    if len(frames) < 2:
        raise ValueError("calibration needs at least 2 frames with known tip forces and observed points")
    for f in frames:
        if not (0 <= int(f.index) < T):
            raise ValueError(f"calibration frame index {f.index} outside the PWM history (T = {T})")
    idx = np.array([int(f.index) for f in frames])
    forces = np.array([np.asarray(f.force, float).reshape(3) for f in frames])
    pts = [np.asarray(f.points, float) for f in frames]
    if not np.any(np.abs(pwm[idx]) > 0):
        raise ValueError("calibration frames need non-zero PWM: with every motor at rest the map's gains are "
                         "not observable")

    kinds = (["gain"] * n + ["deadband"] * n + ["hysteresis"] * bool(fit_hysteresis)
             + ["time_constant"] * bool(fit_time_constant) + ["pretension"] * bool(fit_pretension)
             + ["exponent"] * bool(fit_exponent) + ["log_modulus"] * bool(fit_modulus)
             + ["tendon_offset"] * bool(fit_tendon_offset))
    steps = np.array([_FD_STEP[k] for k in kinds])
    if fit_time_constant and initial.time_constant == 0:
        # the lag's sensitivity vanishes to all orders at tc = 0: start at a quarter of the sampling interval
        dt = np.concatenate([np.diff(time[r]) for r in runs])
        initial = replace(initial, time_constant=0.25 * float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.05)
    map_kinds = [k for k in kinds if k in ("hysteresis", "time_constant", "pretension", "exponent")]
    prior_sd = {"log_modulus": float(modulus_tolerance), "tendon_offset": float(offset_tolerance)}
    prior_mean = {"log_modulus": 0.0, "tendon_offset": robot.tendon_offset}

    def unpack(theta):
        th = dict()
        for k in ("log_modulus", "tendon_offset"):
            if k in kinds:
                th[k] = float(theta[kinds.index(k)])
        m = replace(initial, gain=np.maximum(theta[:n], 0.0), deadband=np.maximum(theta[n:2 * n], 0.0),
                    **{k: (float(np.clip(theta[kinds.index(k)], 0.3, 3.0)) if k == "exponent" else
                           max(float(theta[kinds.index(k)]), 0.0)) for k in map_kinds})
        rb = _varied(robot, th.get("log_modulus", 0.0), th.get("tendon_offset", robot.tendon_offset))
        return m, rb

    def map_tensions(m):
        return _map_tensions(m, pwm, idx, time, runs)

    weights = _Weights(None if camera_B is None else np.asarray(camera_B, float), noise)
    warms: dict = {}

    def frame_residuals(rb, tau, want_jac, key):
        """Per-frame (e, dres/dτ, match) lists at robot rb and tensions (F, n); None where a solve fails."""
        side = CosseratSide(rb)
        out = []
        for j in range(len(idx)):
            shape = solve_forward(rb, tau[j], tip_force=forces[j], warm_start=warms.get((key, j)))
            if not shape.converged:
                out.append(None)
                continue
            warms[(key, j)] = shape
            e, J, match = matched_residuals(side, shape.base_loads, forces[j], tau[j], pts[j])
            out.append((e, J[:, :, 3:] if want_jac else None, match))
        return out

    def stack(res):
        rows, jacs = [], []
        for j, item in enumerate(res):
            if item is None:
                continue
            e, J, match = item
            r, A = weights.apply(e, J if J is not None else np.zeros(e.shape + (n,)), match, j)
            rows.append(r)
            jacs.append(A)
        return rows, jacs

    def evaluate(theta, want_jac, keep=None):
        """Residual rows of the frames whose forward solve succeeds (only ``keep`` ones when given: a trial
        step is judged on the frames of the point it starts from, and fails if one of them fails)."""
        m, rb = unpack(theta)
        tau = map_tensions(m)
        res = frame_residuals(rb, tau, want_jac, "base")
        if keep is not None:
            res = [x if keep[j] else None for j, x in enumerate(res)]
        rows, jacs = stack(res)
        ok = [r is not None for r in res]
        prior_rows = [(theta[kinds.index(k)] - prior_mean[k]) / prior_sd[k] for k in prior_sd if k in kinds]
        r = np.concatenate(rows + [np.asarray(prior_rows, float)])
        if not want_jac:
            return r, None, ok, res
        # map parameters: chain rule through the tensions (central differences of the map: no rod solves)
        cols = []
        for j, h in enumerate(steps[:2 * n + len(map_kinds)]):
            hi, lo = theta.copy(), theta.copy()
            hi[j] += h
            lo[j] = max(lo[j] - h, 0.0)
            cols.append((map_tensions(unpack(hi)[0]) - map_tensions(unpack(lo)[0])) / (hi[j] - lo[j]))
        dtau = np.stack(cols, axis=-1) if cols else np.zeros((len(idx), n, 0))
        blocks = [A @ dtau[j] for j, A in zip([j for j in range(len(idx)) if ok[j]], jacs)]
        J = np.vstack(blocks)
        # rod parameters: central differences over varied robots (each a new compiled problem)
        rod_cols = []
        for k in ("log_modulus", "tendon_offset"):
            if k not in kinds:
                continue
            j = kinds.index(k)
            col = []
            for sign in (1.0, -1.0):
                th = theta.copy()
                th[j] += sign * steps[j]
                m2, rb2 = unpack(th)
                res2 = frame_residuals(rb2, tau, False, (k, sign))
                # a frame whose solve fails at the varied robot keeps its base residual (no derivative)
                r2, _ = stack([(res2[i] if res2[i] is not None else res[i]) if ok[i] else None
                               for i in range(len(idx))])
                col.append(np.concatenate(r2))
            rod_cols.append((col[0] - col[1]) / (2 * steps[j]))
        if rod_cols:
            J = np.hstack([J, np.stack(rod_cols, axis=1)])
        P = np.zeros((len(prior_rows), len(kinds)))
        for i, k in enumerate([k for k in prior_sd if k in kinds]):
            P[i, kinds.index(k)] = 1.0 / prior_sd[k]
        return r, np.vstack([J, P]), ok, res

    theta = np.concatenate([initial.gain, initial.deadband] + [[getattr(initial, k)] for k in map_kinds]
                           + [[float(np.log(start.youngs_modulus / robot.youngs_modulus))]] * bool(fit_modulus)
                           + [[start.tendon_offset]] * bool(fit_tendon_offset))
    lam, converged, message = 1e-3, False, ""
    r, J, ok, res = evaluate(theta, True)
    weights.update(res)
    r, J, ok, res = evaluate(theta, True)
    it = 0
    for it in range(1, max_iterations + 1):
        if it in (3, 7):                      # re-weight as the model improves (scales, outlier frames)
            weights.update(res)
            r, J, ok, res = evaluate(theta, True)
        cost = float(r @ r)
        H, g = J.T @ J, J.T @ r
        D = np.maximum(np.diag(H), 1e-12 * max(float(np.max(np.diag(H))), 1e-30))
        step_taken = False
        for _ in range(10):
            dtheta = -np.linalg.solve(H + lam * np.diag(D), g)
            trial = theta + dtheta
            trial[:2 * n + len(map_kinds)] = np.maximum(trial[:2 * n + len(map_kinds)], 0.0)
            r_new, _, ok_new, _ = evaluate(trial, False, keep=ok)
            if ok_new == ok and float(r_new @ r_new) < cost:
                step_taken = True
                break
            lam *= 10
        if not step_taken:
            predicted = float(g @ np.linalg.lstsq(H, g, rcond=1e-12)[0])
            whitened = weights.noise is not None or weights.sd is not None     # the cost is then a χ²
            converged = predicted <= max(1e-10 * cost, PREDICTED_DECREASE * whitened) or cost < 1e-20
            message = "converged (no further decrease)" if converged else "no descent step found"
            break
        lam = max(lam / 3, 1e-9)
        rel = np.max(np.abs(trial - theta) / (np.abs(theta) + steps * 10))
        theta = trial
        r, J, ok, res = evaluate(theta, True)
        if rel < tol:
            converged, message = True, "converged"
            break
    else:
        message = f"iteration limit {max_iterations} reached"
    m, rb = unpack(theta)
    pos = [x for x in res if x is not None]
    rms = float(np.sqrt(np.mean(np.concatenate([np.sum(e**2, axis=1) for e, _, _ in pos])))) if pos else np.inf
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((len(kinds), len(kinds)), np.inf)
    params = {}
    for i, k in enumerate(kinds):
        label = f"{k}_{i}" if k in ("gain", "deadband") else k
        if k in ("gain", "deadband"):
            label = f"{k}_{i % n}"
        params[label] = (float(theta[i]), float(np.sqrt(max(cov[i, i], 0.0))))
    params["outlier_frames"] = (float(weights.outliers), 0.0)
    return {"map": m, "robot": rb, "rms": rms, "iterations": it, "converged": bool(converged), "message": message,
            "n_frames": int(sum(ok)), "params": params, "weights": weights}


def measure_errors(side, tensions: np.ndarray, forces: np.ndarray, points: list, camera_B=None,
                   min_std: float = 2e-5):
    """PointNoise of a model side on frames with known forces and mapped tensions, or None with < 4 frames.

    Takes the side (any rod model), the tensions the calibrated map gives (F, n) N, the known forces (F, 3) N
    and the observed points (list of (M, 3) m in B). Each frame's equilibrium under those loads is matched to
    its points and nothing is fitted per frame, so the residuals hold every error the estimator will face —
    reconstruction, the map's tension error and the model's own — and their depth, lateral and along-rod
    components (view from ``camera_B``) give the PointNoise by maximum likelihood, each std at least
    ``min_std`` (m; e.g. the reconstruction's resolution).
    """
    samples, rms = [], []
    for tau, F, pts in zip(np.asarray(tensions, float), np.asarray(forces, float), points):
        x, ok = side.equilibrium(side.rest(F, tau), F, tau)
        if not ok:
            continue
        e, _, match = matched_residuals(side, x, F, tau, pts)
        samples.append(_sample(e, match, camera_B))
        rms.append(float(np.sqrt(np.mean(np.sum(e**2, axis=1)))))
    if len(samples) < 4:
        return None
    # a Gaussian model describes the inliers; failed reconstructions (far beyond the rest) are left out and
    # left to the estimator's misfit test ("points the model cannot explain")
    limit = OUTLIER_FACTOR * float(np.median(rms))
    kept = [smp for smp, v in zip(samples, rms) if v <= limit]
    return fit_point_noise(kept, camera_B=None if camera_B is None else tuple(np.asarray(camera_B, float)),
                           min_std=min_std)


def measure_noise(model, tensions, forces, points: list, camera_B=None, *, robot: TendonRobot | None = None,
                  min_std: float = 2e-5):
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
    return measure_errors(model_side(model, robot), tensions, forces, list(points), camera_B, min_std=min_std)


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
