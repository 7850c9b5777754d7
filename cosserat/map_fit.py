"""The rig fit's inner part: Levenberg–Marquardt of the PWM → tension map (and the rod's modulus and tendon
offset) on the centreline misfit of frames with known tip forces, its residual weights, and the separate fit of
the common scale of modulus and tensions. :func:`cosserat.calibration.calibrate_rig` runs these stages.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .actuation import PWMTensionMap
from .fit import matched_residuals
from .forward import solve_forward
from .models import build_model
from .newton import damped_step
from .noise import PointNoise, ResidualSample, directions, whitening
from .robot import TendonRobot

__all__ = ["fit_map", "fit_force_scale", "map_tensions", "sequence_runs", "residual_sample"]

# finite-difference steps per parameter kind: gain N/PWM, deadband PWM, hysteresis (-), time constant s,
# log modulus (-), tendon offset m
_FD_STEP = {"gain": 1e-7, "deadband": 1e-4, "hysteresis": 1e-6, "time_constant": 1e-6, "log_modulus": 1e-4,
            "tendon_offset": 1e-6, "pretension": 1e-6, "exponent": 1e-6}


ALONG_WEIGHT = 0.05    # the end points' along-rod residuals weigh this much (20x their measured std)
PREDICTED_DECREASE = 1e-3  # a Gauss–Newton step predicted to lower the weighted cost (≈ χ²) by less moves every
                           # parameter by a few % of its std: a minimum (the rod solves' tolerance hides less);
                           # the fit stops after such a step (or when no step descends and the prediction is that)
STALL_PREDICTED = 0.1     # a step that lowers χ² by < PREDICTED_DECREASE where < 0.1 was predicted has reached the
                          # rod solves' resolution (each parameter within ~0.3 of its std of the minimum)
ROBUST_FRAME = 3.0     # frames whose RMS misfit exceeds 3x the median are down-weighted (failed reconstructions)


def sequence_runs(sequence, T: int) -> list[np.ndarray]:
    """Frame indices of each sequence, in order of first appearance, from labels (T,) (None: one sequence)."""
    if sequence is None:
        return [np.arange(T)]
    labels = np.asarray(sequence)
    if labels.shape != (T,):
        raise ValueError(f"sequence must hold one label per PWM frame, shape ({T},), got {labels.shape}")
    _, first = np.unique(labels, return_index=True)
    return [np.flatnonzero(labels == labels[i]) for i in np.sort(first)]


def _solve(robot: TendonRobot, tensions, force, warm):
    """The rod's equilibrium under tensions (n,) N and tip force (3,) N from the warm start ``warm`` (a Shape or
    None), solved once more cold when it fails from there (a neighbour's solution can mislead)."""
    shape = solve_forward(robot, tensions, tip_force=force, warm_start=warm)
    if not shape.converged and warm is not None:
        shape = solve_forward(robot, tensions, tip_force=force)
    return shape


def bounded_step(H, g, lam, D, theta, bounded: int):
    """The damped Gauss–Newton step of parameters θ (p,) whose first ``bounded`` entries must stay >= 0 -> (step
    (p,) to add, free (p,) bool). A parameter at its bound that the step would push below it is held there
    (active) and the step solved for the others; repeated until no held parameter is pushed out (the bound is
    a constraint of the step, not a clip after it, which would leave a step the linear model never chose)."""
    p = len(theta)
    free = np.ones(p, bool)
    at_bound = np.zeros(p, bool)
    at_bound[:bounded] = theta[:bounded] <= 0.0
    for _ in range(p + 1):
        step = np.zeros(p)
        step[free] = -damped_step(H[np.ix_(free, free)], g[free], lam, D[free])
        pushed = free & at_bound & (step < 0.0)
        if not pushed.any():
            break
        free &= ~pushed
    return step, free


def predicted_decrease(H, g, D, free) -> float:
    """gᵀH⁻¹g over the parameters ``free`` (p,) bool: the cost decrease of the Gauss–Newton step of H = JᵀJ (p, p),
    g = Jᵀr (p,), computed in the damping's scaling D (p,) > 0 (gains of ~1e-3 N/PWM beside deadbands of ~10 PWM
    give H a condition number of ~1e14, and a pseudo-inverse of H itself drops the directions that carry the
    decrease)."""
    sc = 1.0 / np.sqrt(D[free])
    Hs, gs = H[np.ix_(free, free)] * np.outer(sc, sc), g[free] * sc
    return float(gs @ np.linalg.lstsq(Hs, gs, rcond=1e-12)[0])


def _varied(robot: TendonRobot, log_modulus: float, offset: float) -> TendonRobot:
    return replace(robot, youngs_modulus=robot.youngs_modulus * float(np.exp(log_modulus)),
                   tendon_offset=float(offset))


class _RowMap:
    """The fixed linear map from one frame's point residuals e (M, 3) to its weighted rows: per-point depth and
    lateral directions (or a whitening), the end points' tangents, each row's weight."""

    def __init__(self, white=None, d=None, l=None, t=None, end=None, sd=None):
        self.white, self.d, self.l, self.t, self.end, self.sd = white, d, l, t, end, sd

    def rows(self, e, J):
        if self.white is not None:
            r, A = self.white.rows(e, J)
            r[-2:] *= ALONG_WEIGHT
            A[-2:] *= ALONG_WEIGHT
            return r, A
        if self.d is None:
            return e.ravel(), J.reshape(-1, J.shape[2])
        along = ALONG_WEIGHT / self.sd[2]
        end = self.end
        rows = [np.einsum("ij,ij->i", e, self.d) / self.sd[0], np.einsum("ij,ij->i", e, self.l) / self.sd[1],
                np.einsum("ij,ij->i", e[end], self.t) * along]
        jacs = [np.einsum("ijp,ij->ip", J, self.d) / self.sd[0], np.einsum("ijp,ij->ip", J, self.l) / self.sd[1],
                np.einsum("ijp,ij->ip", J[end], self.t) * along]
        return np.concatenate(rows), np.vstack(jacs)


class _Weights:
    """Weights of the calibration residuals: 1/σ per direction (depth, lateral, along; anisotropic iid) and a
    robust per-frame factor min(1, 3 median / rms) that keeps failed reconstructions from steering the fit.

    Each frame's weighting (its directions and tangents, or its whitening) depends on where the points match the
    model curve. It is taken at the iterate (``refresh``) and held while trial steps from it are judged, as
    iteratively re-weighted least squares does: the Gauss–Newton model, whose Jacobian holds the weighting
    fixed, then predicts exactly the cost it is judged by (a weighting that moved with every trial added a term
    the Jacobian does not see, and stopped the fit where no step seemed to descend).
    """

    def __init__(self, camera_B, noise: PointNoise | None = None):
        self.camera_B = camera_B
        self.sd = None            # (depth, lateral, along) m; None: unit weights (metres)
        self.frame = {}           # frame index -> factor (robust), 1 when absent
        self.noise = noise        # a measured PointNoise: whiten with it (correlated errors count once)
        self._maps = {}           # frame index -> its _RowMap at the last refresh

    def apply(self, e, J, match, j=None, refresh: bool = True):
        """Weighted residual rows (r,) and Jacobian (r, p) of point residuals e (M, 3), J (M, 3, p) of frame j;
        ``refresh`` False: the frame's weighting as last refreshed (judging a trial step)."""
        w = self.frame.get(j, 1.0)
        r, A = self._apply(e, J, match, j, refresh)
        return w * r, w * A

    def _map(self, match):
        # the first and last points always carry an along-rod row (zero where matched inside the curve: the
        # residuals of matched_residuals have no tangential part there), so the row count never changes.
        # Those rows are down-weighted ALONG_WEIGHT: the rod's length (its axial strain) depends on the sum of
        # the tensions, which is what the map gets least right, and would bias the modulus; bending is fitted
        ends = np.zeros(len(match.s), bool)
        ends[[0, -1]] = True
        if self.noise is not None:
            return _RowMap(white=whitening(self.noise, match.s, match.points, match.tangents, ends))
        if self.camera_B is None or self.sd is None:
            return _RowMap()
        d, l = directions(match.points, match.tangents, self.camera_B)
        end = np.flatnonzero(ends)
        return _RowMap(d=d, l=l, t=match.tangents[end], end=end, sd=self.sd)

    def _apply(self, e, J, match, j=None, refresh=True):
        held = None if (refresh or j is None) else self._maps.get(j)
        if held is None:
            held = self._map(match)
            if j is not None:
                self._maps[j] = held
        return held.rows(e, J)

    def update(self, res: list) -> None:
        """Re-estimate the three scales (m, robust, floored at 1 µm) and the frame factors from residuals
        res (list of (e, J, match) or None, one per frame)."""
        items = [(j, x) for j, x in enumerate(res) if x is not None]
        if not items:
            return
        if self.camera_B is not None and self.noise is None:
            samples = [residual_sample(e, mt, self.camera_B) for _, (e, _, mt) in items]
            comp = [np.concatenate([getattr(s, k) for s in samples]) for k in ("depth", "lateral", "along_end")]
            self.sd = tuple(max(float(1.4826 * np.median(np.abs(c))) if c.size else 1e-3, 1e-6) for c in comp)
        rms = {}
        for j, (e, J, mt) in items:
            r, _ = self._apply(e, np.zeros(e.shape + (1,)), mt, j)
            rms[j] = float(np.sqrt(np.mean(r**2)))
        med = float(np.median(list(rms.values())))
        self.frame = {j: min(1.0, ROBUST_FRAME * med / v) if v > 0 else 1.0 for j, v in rms.items()}

    @property
    def outliers(self) -> int:
        """Frames down-weighted as outliers."""
        return sum(w < 1.0 for w in self.frame.values())


def residual_sample(e, match, camera_B) -> ResidualSample:
    d, l = directions(match.points, match.tangents, camera_B)
    end = np.flatnonzero(~match.interior)
    return ResidualSample(match.s.copy(), np.einsum("ij,ij->i", e, d), np.einsum("ij,ij->i", e, l),
                          np.einsum("ij,ij->i", e[end], match.tangents[end]))


def map_tensions(m: PWMTensionMap, pwm, idx, time, runs) -> np.ndarray:
    """Tensions (F, n) N of the PWM history rows idx under map m (each sequence run through the map)."""
    tau = np.empty_like(pwm)
    by_length: dict = {}
    for r in runs:
        by_length.setdefault(len(r), []).append(r)
    for group in by_length.values():          # the sequences of one length through the map at once
        rows = np.stack(group)
        tau[rows] = m.tensions_batch(pwm[rows], None if time is None else time[rows])
    return tau[idx]


def fit_force_scale(robot, m, pwm, frames, time, sequence, camera_B, weights, tolerance):
    """The common scale k of modulus and tensions that best explains frames with known forces (log-normal prior
    of std ``tolerance`` at 1): a grid over log k (±3 ``tolerance``) refined by a parabola; returns (k, std of
    log k, whether the minimum lies at the edge of the grid, i.e. the frames ask for a larger change)."""
    idx = np.array([int(f.index) for f in frames])
    runs = sequence_runs(sequence, len(pwm))
    tau0 = map_tensions(m, pwm, idx, time, runs)
    w = _Weights(None if camera_B is None else np.asarray(camera_B, float), weights.noise)
    w.sd = weights.sd
    warms = {}

    def frame_costs(logk):
        """Each frame's weighted misfit (F,) at scale exp(logk); NaN where the rod's solve fails."""
        k = float(np.exp(logk))
        rb = replace(robot, youngs_modulus=robot.youngs_modulus * k)
        side = build_model("cosserat", rb)
        res = []
        for j, f in enumerate(frames):
            sh = _solve(rb, tau0[j] * k, f.force, warms.get(j))
            if not sh.converged:
                res.append(None)
                continue
            warms[j] = sh
            e, J, match = matched_residuals(side, sh.base_loads, np.asarray(f.force, float), tau0[j] * k,
                                            np.asarray(f.points, float))
            res.append((e, None, match))
        if not w.frame:
            w.update(res)
        out = np.full(len(frames), np.nan)
        for j, x in enumerate(res):
            if x is not None:
                r, _ = w.apply(x[0], np.zeros(x[0].shape + (1,)), x[2], j)
                out[j] = float(r @ r)
        return out

    def totals(xs, per_frame):
        """The cost at each log k of xs over the frames solved at every one of them (one objective)."""
        good = np.all(np.isfinite(per_frame), axis=0)
        if not np.any(good):
            raise ValueError("the force-scale fit failed: no frame's rod solve converged at every scale tried")
        return per_frame[:, good].sum(axis=1) + (np.asarray(xs) / tolerance) ** 2, good

    grid = np.linspace(-3 * tolerance, 3 * tolerance, 9)
    per_grid = np.array([frame_costs(g) for g in grid])
    values, _ = totals(grid, per_grid)
    b = int(np.argmin(values))
    lo, hi = max(b - 1, 0), min(b + 1, len(grid) - 1)
    x3 = np.linspace(grid[lo], grid[hi], 5)
    # the refinement's parabola is fitted on the frames solved at every scale, the grid's and its own
    per3 = np.array([frame_costs(g) for g in x3])
    _, good = totals(np.concatenate([grid, x3]), np.vstack([per_grid, per3]))
    v3 = per3[:, good].sum(axis=1) + (x3 / tolerance) ** 2
    a2, a1, _ = np.polyfit(x3, v3, 2)
    best = float(np.clip(-a1 / (2 * a2), x3[0], x3[-1])) if a2 > 0 else float(x3[int(np.argmin(v3))])
    sd = float(np.sqrt(2.0 / (2 * a2))) if a2 > 0 else float(tolerance)    # cost = χ²: curvature/2 = 1/σ²
    at_edge = b in (0, len(grid) - 1) and best in (float(grid[0]), float(grid[-1]))
    return float(np.exp(best)), sd, bool(at_edge)


def fit_map(robot, pwm, frames, initial, time, sequence, camera_B, fit_hysteresis, fit_time_constant,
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
    runs = sequence_runs(sequence, T)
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

    def frame_tensions(m):
        return map_tensions(m, pwm, idx, time, runs)

    weights = _Weights(None if camera_B is None else np.asarray(camera_B, float), noise)
    warms: dict = {}

    def frame_residuals(rb, tau, want_jac, key):
        """Per-frame (e, dres/dτ, match) lists at robot rb and tensions (F, n); None where a solve fails."""
        side = build_model("cosserat", rb)
        out = []
        for j in range(len(idx)):
            shape = _solve(rb, tau[j], forces[j], warms.get((key, j)))
            if not shape.converged:
                out.append(None)
                continue
            warms[(key, j)] = shape
            e, J, match = matched_residuals(side, shape.base_loads, forces[j], tau[j], pts[j])
            out.append((e, J[:, :, 3:] if want_jac else None, match))
        return out

    def stack(res, refresh):
        rows, jacs = [], []
        for j, item in enumerate(res):
            if item is None:
                continue
            e, J, match = item
            r, A = weights.apply(e, J if J is not None else np.zeros(e.shape + (n,)), match, j, refresh)
            rows.append(r)
            jacs.append(A)
        return rows, jacs

    def evaluate(theta, want_jac, keep=None):
        """Residual rows of the frames whose forward solve succeeds (only ``keep`` ones when given: a trial
        step is judged on the frames of the point it starts from, and fails if one of them fails)."""
        m, rb = unpack(theta)
        tau = frame_tensions(m)
        res = frame_residuals(rb, tau, want_jac, "base")
        if keep is not None:
            res = [x if keep[j] else None for j, x in enumerate(res)]
        rows, jacs = stack(res, refresh=want_jac)      # a trial step is judged at the iterate's weighting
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
            cols.append((frame_tensions(unpack(hi)[0]) - frame_tensions(unpack(lo)[0])) / (hi[j] - lo[j]))
        dtau = np.stack(cols, axis=-1) if cols else np.zeros((len(idx), n, 0))
        blocks = [A @ dtau[j] for j, A in zip([j for j in range(len(idx)) if ok[j]], jacs)]
        J = np.vstack(blocks)
        # rod parameters: forward differences over varied robots (each a new compiled problem; the steps are
        # 1e-4 of the modulus and 1 µm of the offset, far inside the residuals' curvature)
        rod_cols = []
        base_rows = np.concatenate(rows)
        for k in ("log_modulus", "tendon_offset"):
            if k not in kinds:
                continue
            j = kinds.index(k)
            th = theta.copy()
            th[j] += steps[j]
            m2, rb2 = unpack(th)
            res2 = frame_residuals(rb2, tau, False, k)
            # a frame whose solve fails at the varied robot keeps its base residual (no derivative)
            r2, _ = stack([(res2[i] if res2[i] is not None else res[i]) if ok[i] else None
                           for i in range(len(idx))], refresh=False)
            rod_cols.append((np.concatenate(r2) - base_rows) / steps[j])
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
        bounded = 2 * n + len(map_kinds)      # gains, deadbands and the map's shape parameters are >= 0
        # the Gauss–Newton step's decrease, over the parameters it may move (not those held at their bound)
        free = bounded_step(H, g, 1e-9, D, theta, bounded)[1]
        predicted = predicted_decrease(H, g, D, free)
        whitened = weights.noise is not None or weights.sd is not None     # the cost is then a χ²
        step_taken = False
        for _ in range(10):
            trial = theta + bounded_step(H, g, lam, D, theta, bounded)[0]
            # a free parameter's step may still cross its bound: it stops there (and is held from the next step)
            trial[:bounded] = np.maximum(trial[:bounded], 0.0)
            r_new, _, ok_new, _ = evaluate(trial, False, keep=ok)
            if ok_new == ok and float(r_new @ r_new) < cost:
                step_taken = True
                break
            lam *= 10
        if not step_taken:
            converged = predicted <= max(1e-10 * cost, PREDICTED_DECREASE * whitened) or cost < 1e-20
            message = ("converged (no further decrease)" if converged else
                       f"no descent step found; its linear model predicted a {'χ²' if whitened else 'cost'} "
                       f"decrease of {predicted:.3g}")
            break
        lam = max(lam / 3, 1e-9)
        rel = np.max(np.abs(trial - theta) / (np.abs(theta) + steps * 10))
        theta = trial
        r, J, ok, res = evaluate(theta, True)
        if rel < tol or (whitened and predicted <= PREDICTED_DECREASE):
            converged, message = True, "converged"
            break
        if whitened and cost - float(r_new @ r_new) < PREDICTED_DECREASE and predicted < STALL_PREDICTED:
            converged = True
            message = (f"converged (χ² stopped decreasing at the rod solves' resolution; the step's predicted "
                       f"decrease {predicted:.2g})")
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
