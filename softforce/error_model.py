"""A rod model's error model on a rig, and the check that keeps its covariance a promise.

- **noise** — measured by maximum likelihood on the calibration frames
  (``cosserat.calibration.measure_error_forms``):
  the point noise (depth/lateral, correlated along the rod, end errors) at the calibrated model under the
  known loads, which holds the reconstruction's errors, the map's tension error and the model's own (a model
  that cannot represent the rig shows a larger noise); once with a constant std along the rod, and once with a
  std profile along it where BIC keeps one;
- **check** — the full estimator on frames of known load that the noise was not measured on. First which of
  the two: the profile where its estimates of those frames' known forces beat the constant std's by twice the
  paired standard error, else the constant std. Then the noise scale (×1 … ×4 of the measured noise) whose
  estimates of those frames' known forces are best, where its gain over the measured noise exceeds twice its
  standard error (else the measured noise); with a plate, the contact decision's temperature (the divisor of
  the posterior log-odds of contact, 1 … 8) whose decisions on those frames have the smallest log loss, where
  its gain over 1 exceeds twice its standard error (:func:`better_decision_temperature`; a sure and wrong
  decision reports F = 0 with σ ≈ 0, which no factor on σ covers); then,
  if fewer than 95 % of their force components lie within 2σ, the reported standard deviations are scaled
  up by the smallest factor that covers a new component within 2σ 95 % of the time (:func:`covering_scale`: the
  split-conformal rank of the checked components, which keeps that promise where they are few; up to ×8,
  beyond which the force prior is tempered too). Both factors are reported. (Widening σ by inflating
  the noise alone was measured to cost accuracy and contact decisions.) Frames that are free and estimated free (F =
  0 with σ ≈ 0, covered by construction) do not count; a contact frame read as free counts as missed. Where the
  frames carry their training sequences (:func:`by_sequences`: a calibration's own frames always do) the check is
  cross-validated over whole sequences, each fold calibrated without its sequences' frames (rig model, noise,
  priors: see :func:`_cv_folds`) and checked on all of them, calibration and check frames alike: other frames of a
  sequence the calibration has seen share its loads and depth alignment, and a check on them was measured to promise
  more than held on new sequences. Frames without sequence labels are checked on their ``MIN_CHECK_FRAMES`` or more
  held-out check frames, else cross-validated over blocks of frames. A check on too few force components to resolve
  its target never counts as reached.
  When the target cannot be reached, resolved or checked, :func:`uncertainty_note` says so, and so does
  every table and console that shows it.
- **force scale** — shapes fix only τ/E and F/E, so the modulus (with the map's gains, fitted with it) is one
  scale that every force estimate on the rig shares: its uncertainty σ (of log E) enters each covariance as
  σ² F Fᵀ (:func:`with_scale_uncertainty`), before the check. σ is the rig fit's own, or, where the check's
  folds refit the rig model, the jackknife over those refits when that is larger (the fit's curvature does
  not see errors shared by a sequence's frames).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

import cosserat
from cosserat.calibration import contact_gap_std, measure_error_forms

from .calibration import (SharedCalibration, fit_failed, fitted_scale_std, frames_under, priors_of, refit_rig,
                          rig_converged)
from .rig import resolution

COVERAGE_TARGET = 0.95            # held-out 2σ coverage the error model is scaled to reach
NOISE_STEPS = (1.0, 1.25, 1.6, 2.0, 2.5, 3.2, 4.0)   # of the measured noise, chosen by the check's accuracy
MAX_STD_SCALE = 8.0               # the widest factor on the reported standard deviations before the prior is tempered
PRIOR_INFLATION_STEPS = (1.5, 2.0, 3.0)   # then the force prior's std too
DECISION_TEMPERATURES = (1.0, 2.0, 4.0, 8.0)   # divisors of the contact decision's log-odds the check tries
MIN_CHECK_FRAMES = 10             # check frames without sequence labels below which the check is cross-validated
CV_FOLDS = 5                      # folds of the cross-validated check (over training sequences)
MIN_NOISE_FRAMES = 4              # frames a noise measurement needs
MAX_CHECK_TOLERANCE = 0.05        # a check whose binomial tolerance exceeds this cannot resolve its target
TRIVIAL_STD = 1e-9                # N: an estimate this certain of F = 0 is the free hypothesis


def scaled_prior(prior: cosserat.ForcePrior, factor: float) -> cosserat.ForcePrior:
    """The force prior with its standard deviations multiplied by ``factor`` (same mean)."""
    if factor == 1.0:
        return prior
    return cosserat.ForcePrior(prior.mean, tuple(map(tuple, (np.asarray(prior.covariance) * factor**2).tolist())))


def with_scale_uncertainty(force, covariance, force_scale_std: float) -> np.ndarray:
    """Force (3,) N, its covariance (3, 3) N² and the std of the rig's force scale (log E) -> covariance (3, 3)
    N² + force_scale_std² F Fᵀ (the force estimate's uncertainty through the modulus and map scale it was made at).

    >>> round(float(np.sqrt(with_scale_uncertainty([0.1, 0.0, 0.0], np.zeros((3, 3)), 0.05)[0, 0])), 12)  # 5 % of 0.1 N
    0.005
    """
    F, C = np.asarray(force, float), np.asarray(covariance, float)
    if force_scale_std <= 0.0 or not np.all(np.isfinite(F)):
        return C
    return C + force_scale_std**2 * np.outer(F, F)


def jackknife_std(values) -> float:
    """Leave-one-group-out estimates (n,) -> their jackknife standard error sqrt((n-1)/n Σ (v - mean)²) (NaN
    below 2 values).

    >>> round(jackknife_std([1.0, 2.0, 3.0]), 6)
    1.154701
    """
    v = np.asarray(values, float)
    if v.size < 2:
        return float("nan")
    return float(np.sqrt((v.size - 1) / v.size * np.sum((v - v.mean()) ** 2)))


def scale_uncertainty(rig_record: dict, refits: list) -> tuple[float, str]:
    """The std of the force scale (log E) -> (std, how it was measured): the rig fit's own, or the jackknife
    over the check's per-fold rig refits (``refits``: their records, with "youngs_modulus_Pa") when larger. A
    fold whose fit failed (it returns the declared robot) has no estimate and does not count."""
    fitted, how = fitted_scale_std(rig_record)
    logs = [np.log(r["youngs_modulus_Pa"]) for r in refits
            if r.get("youngs_modulus_Pa") and not fit_failed(r)]
    jack = jackknife_std(logs)
    if np.isfinite(jack) and jack > fitted:
        return jack, f"jackknife over {len(logs)} per-fold rig refits"
    return fitted, how


def paired_gain(base: dict, other: dict) -> tuple[float, float]:
    """{frame: error norm N} of two error models on the same frames -> (mean of base − other over the frames
    both estimated, N; its standard error, N; inf with fewer than two such frames)."""
    common = sorted(set(base) & set(other))
    d = np.array([base[k] - other[k] for k in common])
    if len(d) < 2:
        return float("nan"), float("inf")
    return float(np.mean(d)), float(np.std(d, ddof=1) / np.sqrt(len(d)))


def better_noise_scale(norms: dict) -> tuple[float, list]:
    """{noise factor: {frame: error norm N}} -> (the factor to use, [[factor, mean norm, paired gain's standard
    error]]): the one with the smallest mean error, if its gain over the measured noise (factor 1) exceeds
    twice the standard error of the paired per-frame differences; else 1 (the maximum-likelihood noise)."""
    base = norms[1.0]
    table, best, best_mean = [], 1.0, float(np.mean(list(base.values()))) if base else np.inf
    for f, n in norms.items():
        gain, se = paired_gain(base, n)
        mean = float(np.mean(list(n.values()))) if n else np.inf
        table.append([f, mean, se])
        if f != 1.0 and gain > 2 * se and mean < best_mean:
            best, best_mean = f, mean
    return best, table


def decision_log_loss(log_odds, contact, temperature: float) -> np.ndarray:
    """Posterior log-odds of contact (n,), the true contact flags (n,) bool and a temperature -> each frame's
    log loss (n,) of the contact decision whose log-odds are divided by the temperature (nats).

    >>> decision_log_loss([-20.0], [True], 1.0).round(3).tolist(), decision_log_loss([-20.0], [True], 8.0).round(3).tolist()
    ([20.0], [2.579])
    """
    z = np.asarray(log_odds, float) / float(temperature)
    y = np.asarray(contact, bool)
    return np.logaddexp(0.0, np.where(y, -z, z))         # -log σ(z) for contact, -log σ(-z) for free


def better_decision_temperature(log_odds, contact) -> tuple[float, list]:
    """Posterior log-odds of contact (n,) and true contact flags (n,) of checked frames -> (the temperature to use,
    [[temperature, mean log loss, paired gain's standard error]]): the one of DECISION_TEMPERATURES with the
    smallest mean log loss of the contact decision, if its gain over 1 (the evidence as it is) exceeds twice the
    standard error of the paired per-frame differences; else 1. Never below 1: a check too small to see a wrong
    decision does not make the decisions sharper."""
    lam, y = np.asarray(log_odds, float), np.asarray(contact, bool)
    base = decision_log_loss(lam, y, 1.0)
    table, best, best_mean = [], 1.0, float(np.mean(base)) if len(base) else np.inf
    for t in DECISION_TEMPERATURES:
        loss = decision_log_loss(lam, y, t)
        d = base - loss
        se = float(np.std(d, ddof=1) / np.sqrt(len(d))) if len(d) >= 2 else float("inf")
        mean = float(np.mean(loss)) if len(loss) else np.inf
        table.append([t, mean, se])
        if t != 1.0 and len(d) >= 2 and float(np.mean(d)) > 2 * se and mean < best_mean:
            best, best_mean = t, mean
    return best, table


def coverage_2sigma(errors, std) -> float:
    """Errors (N, 3) N and standard deviations (N, 3) N (any equal shapes) -> the fraction of components with
    |error| <= 2 std, over those where both are finite (NaN if none). Every coverage the project reports (the
    check here, metrics.csv, the hybrids' calibration) is this one.

    >>> coverage_2sigma([[0.1, 0.0, 0.5]], [[0.1, 0.1, 0.1]])
    0.6666666666666666
    """
    e, s = _finite_components(errors, std)
    return float(np.mean(e <= 2.0 * s)) if e.size else float("nan")


def _finite_components(errors, std) -> tuple[np.ndarray, np.ndarray]:
    """(|error|, std) flattened, over the components where both are finite; ValueError on unequal shapes."""
    e, s = np.asarray(errors, float).ravel(), np.asarray(std, float).ravel()
    if e.shape != s.shape:
        raise ValueError(f"errors ({np.shape(errors)}) and std ({np.shape(std)}) must have the same shape")
    ok = np.isfinite(e) & np.isfinite(s)
    return np.abs(e[ok]), s[ok]


def covering_scale(errors, std, target: float = COVERAGE_TARGET) -> float:
    """Errors (N, 3) N and standard deviations (N, 3) N -> the smallest factor c >= 1 on the standard deviations
    that covers a new component within 2cσ with probability ``target``: the ⌈(n + 1) target⌉-th smallest of the
    n checked ratios |e| / 2σ (where both are finite; the split-conformal rank, which keeps that promise on a
    few checked components, where the ⌈n target⌉-th, the checked components' own coverage, falls short by about
    1 / n); the largest when n is too small for that rank; inf where a component with σ = 0 has a non-zero
    error; 1 when no component is finite.

    >>> covering_scale([[0.1, 0.0, 0.3]], [[0.1, 0.1, 0.1]], target=1 / 2)
    1.0
    >>> round(covering_scale([[0.1, 0.0, 0.3]], [[0.1, 0.1, 0.1]]), 6)
    1.5
    """
    e, s = _finite_components(errors, std)
    if not e.size:
        return 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(e == 0.0, 0.0, e / (2.0 * s))
    m = min(max(int(np.ceil(target * (len(r) + 1) - 1e-9)), 1), len(r))     # the conformal rank, at most n
    k = m - 1
    c = max(1.0, float(np.partition(r, k)[k]))
    while np.isfinite(c) and np.sum(e <= 2.0 * c * s) < m:     # rounding of the division: the next float up
        c = float(np.nextafter(c, np.inf))
    return c


def coverage_tolerance(n: int) -> float:
    """One binomial standard error of a 2σ coverage measured on n force components at the target rate."""
    return float(np.sqrt(COVERAGE_TARGET * (1.0 - COVERAGE_TARGET) / max(int(n), 1)))


def resolves_target(n: int) -> bool:
    """True when a coverage measured on n force components resolves the target: its binomial standard error
    is at most MAX_CHECK_TOLERANCE (n ≥ 19), so that 0.95 is told from 0.85 at two standard errors."""
    return bool(n) and coverage_tolerance(n) <= MAX_CHECK_TOLERANCE


def trivially_covered(force, std) -> bool:
    """True for a free frame (true force (3,) N zero) estimated as free with certainty (std (3,) N ≈ 0)."""
    return bool(not np.any(np.asarray(force, float)) and np.all(np.asarray(std, float) <= TRIVIAL_STD))


@dataclass
class ModelCalibration:
    """A rod model's error model on this rig: noise, tension error, the noise's scale factor, the plate as this
    model sees it, the force prior it uses (tempered if it had to be) and ``std_scale``, the factor on the
    reported standard deviations that the coverage check found (1: the estimator's own covariance),
    ``force_scale_std``, the std of the rig's force scale (log E) whose σ² F Fᵀ each covariance carries, and
    ``decision_temperature``, the check's divisor of the posterior log-odds of contact (1: as the evidence says)."""

    noise: cosserat.PointNoise | None
    tension_prior: cosserat.TensionPrior | None
    inflation: float
    record: dict = field(default_factory=dict)
    plate: cosserat.Plate | None = None
    prior: cosserat.ForcePrior | None = None
    std_scale: float = 1.0
    force_scale_std: float = 0.0
    decision_temperature: float = 1.0


def _measure(side, frames: list, rig) -> dict | None:
    """The noise measured on frames of known load {form: PointNoise}, or None with too few frames: "constant"
    (maximum likelihood, a constant std along the rod) and, where the residuals support one, "profile" (the
    std following a profile along the rod), for the check to choose between."""
    if len(frames) < MIN_NOISE_FRAMES:
        return None
    forms = measure_error_forms(side, np.array([c[0] for c in frames]), np.array([c[1] for c in frames]),
                                [c[2] for c in frames], rig.camera_B, min_std=resolution(rig))
    if forms is None:
        return None
    constant, profiled = forms
    return {"constant": constant} if profiled is None else {"constant": constant, "profile": profiled}


def by_sequences(frames: dict, groups: dict) -> bool:
    """True when ``groups`` labels every calibration and check frame with its training sequence and they span at
    least two sequences: the check can then hold out whole sequences."""
    labels_cal = list(groups.get("calibration") or [])
    labels_chk = list(groups.get("check") or [])
    return (len(labels_cal) == len(frames["calibration"]) and len(labels_chk) == len(frames["check"])
            and len(set(labels_cal + labels_chk)) >= 2)


def _cv_partition(frames: dict, groups: dict) -> tuple[list, str]:
    """Cross-validation folds [(positions of the calibration frames to fit on, positions of the held-out
    calibration frames, positions of the held-out check frames, the held-out training sequences or None)] over
    training sequences (over contiguous blocks of calibration frames when all come from one sequence), and how
    they were made."""
    cal, check = frames["calibration"], frames["check"]
    labels_cal = list(groups.get("calibration") or [])
    labels_chk = list(groups.get("check") or [])
    if not by_sequences(frames, groups):
        blocks = min(CV_FOLDS, max(2, len(cal) // MIN_NOISE_FRAMES))
        labels_cal = [int(j * blocks // max(len(cal), 1)) for j in range(len(cal))]
        labels_chk = [j % blocks for j in range(len(check))]
        how, by_sequence = f"{blocks} blocks of calibration frames", False
    else:
        by_sequence = True
        how = f"{len(set(labels_cal + labels_chk))} training sequences"
    seqs = sorted(set(labels_cal + labels_chk))
    n_folds = min(CV_FOLDS, len(seqs))
    fold_of = {s: j % n_folds for j, s in enumerate(seqs)}
    parts = [([j for j, s in enumerate(labels_cal) if fold_of[s] != f],
              [j for j, s in enumerate(labels_cal) if fold_of[s] == f],
              [j for j, s in enumerate(labels_chk) if fold_of[s] == f],
              {s for s in seqs if fold_of[s] == f} if by_sequence else None) for f in range(n_folds)]
    return parts, f"cross-validated over {how} ({n_folds} folds)"


def _cv_folds(shared: SharedCalibration, name: str, side, frames: dict, groups: dict, robot,
              refit: bool) -> tuple[list, str, list]:
    """Cross-validation folds [({form: noise} (see _measure), the fold's held-out frames, robot, force prior,
    contact probability)], how they were made, and each fold's rig refit record. With ``refit`` the rig model (map,
    modulus) is refitted on the other folds' calibration frames only (softforce.calibration.refit_rig), the held-out
    frames' tensions are those of that fold's map, the noise is measured at that fold's model and (folds by
    sequence) the priors are the other sequences': nothing a held-out frame's estimate uses has seen it. Without
    (frames that are not the rig calibration's, or a rod model not given by name) only the noise is."""
    parts, how = _cv_partition(frames, groups)
    folds, refits = [], []
    for train_j, held_j, check_j, held_seqs in parts:
        cal, check, fold_robot, fold_side = frames["calibration"], frames["check"], robot, side
        prior, pc = shared.prior, shared.contact_probability
        if refit:
            fold_robot, tmap, rec = refit_rig(shared, train_j)
            fold_side = cosserat.build_model(name, fold_robot)
            cal, check = (frames_under(tmap, shared.fit_data, k) for k in ("calibration", "check"))
            if held_seqs is not None:
                prior, pc = priors_of([x for i, x in enumerate(shared.fit_data["loads"]) if i not in held_seqs],
                                      shared.rig.plate is not None, fold_robot)
            refits.append({k: rec.get(k) for k in ("converged", "message", "frames_used")} |
                          {"youngs_modulus_Pa": fold_robot.youngs_modulus})
        forms = _measure(fold_side, [cal[j] for j in train_j], shared.rig)
        held = [cal[j] for j in held_j] + [check[j] for j in check_j]
        if forms is not None and held:
            folds.append((forms, held, fold_robot, prior, pc))
    if refit:
        stopped = sum(not r.get("converged") for r in refits)
        how += (f", rig model refitted per fold (at most {shared.fit_data['max_iterations']} iterations"
                + (f"; {stopped} of {len(refits)} fits not converged)" if stopped else ")"))
    return folds, how, refits


def calibrate_error_model(shared: SharedCalibration, name: str, side, estimator, *, frames: dict | None = None,
                          groups: dict | None = None, robot=None, progress: bool = False) -> ModelCalibration:
    """Measure a rod model's error model (noise) and check its coverage on frames it was not measured on.

    ``side`` is the model's estimator side at ``robot`` (default the calibrated one), ``estimator`` its
    estimate_tip_force; ``frames`` {"calibration": [...], "check": [...]} of (tensions, force, points,
    tip_observed, contact) tuples (default: the shared calibration's) and ``groups`` their training
    sequence indices (for the cross-validated check). A cross-validated check on the shared calibration's own
    frames, robot and a model ``name`` of cosserat.MODEL_NAMES refits the rig model per fold (else only the
    noise). The record's ``uncertainty_note`` says what the check could not promise (empty when it ran,
    resolved and reached its target).
    """
    t0 = time.perf_counter()
    own = frames is None                 # the rig calibration's own frames: the cross-validation refits it
    if frames is None:
        frames, groups = shared.frames, shared.groups if groups is None else groups
    groups = groups or {}
    robot = shared.robot if robot is None else robot
    cal, check = frames["calibration"], frames["check"]
    rig = shared.rig
    record = {}
    tprior = None                        # the map's tension error is part of the measured point noise
    forms = _measure(side, cal, rig)
    noise = None if forms is None else forms["constant"]
    plate = rig.plate
    gap = float("nan")
    if plate is not None and len(cal) >= MIN_NOISE_FRAMES:
        # a diagnostic: how far the model's tip lands from the plate under the known forces. Widening the
        # contact term by it was measured to lose more (the lateral force the plate pins) than it gains;
        # the coverage check below decides
        gap = contact_gap_std(side, np.array([c[0] for c in cal]), np.array([c[1] for c in cal]), plate)
    record["measured"] = {"noise": None if noise is None else noise.as_dict(),
                          "noise_profile": forms["profile"].as_dict() if forms and "profile" in forms else None,
                          "contact_gap_rms_m": gap,
                          "plate_position_std_m": None if plate is None else plate.position_std}
    if noise is None:
        folds, how = [], "not run: fewer than 4 calibration frames"
    elif len(check) >= MIN_CHECK_FRAMES and not by_sequences(frames, groups):
        folds = [(forms, check, robot, shared.prior, shared.contact_probability)]
        how = f"held out: {len(check)} check frames"
    else:
        refit = own and robot is shared.robot and bool(shared.fit_data) and name in cosserat.MODEL_NAMES
        folds, how, record["fold_refits"] = _cv_folds(shared, name, side, frames, groups, robot, refit)
    force_scale_std, scale_how = scale_uncertainty(shared.record, record.get("fold_refits") or [])
    scale, inflation, prior_inflation, coverage, temperature = 1.0, 1.0, 1.0, float("nan"), 1.0
    tried, accuracy, form = [], [], "constant"

    def check_runs(factor, pfactor, form="constant"):
        """The estimator on every check frame: [(frame key, its prior mean's error norm N, force (3,) N, contact,
        ForceEstimate or None when refused or not converged)]."""
        pl = None if plate is None else replace(plate, position_std=plate.position_std * factor)
        out = []
        for i, (fold_forms, held, fold_robot, fold_prior, pc) in enumerate(folds):
            nz = fold_forms.get(form, fold_forms["constant"]).scaled(factor)
            pr = scaled_prior(fold_prior, pfactor)
            for j, (tau, F, pts, tip_obs, contact) in enumerate(held):
                miss = float(np.linalg.norm(np.asarray(fold_prior.mean) - F))
                try:
                    est = estimator(fold_robot, tau, pts, noise=nz, tension_prior=None, prior=pr, plate=pl,
                                    contact_probability=pc, tip_observed=tip_obs)
                except ValueError:
                    est = None
                out.append(((i, j), miss, F, contact, est if est is not None and est.converged else None))
        return out

    def check_errors(runs_, temperature=1.0):
        """Errors (N, 3) N and stds (N, 3) N of the checked frames (contact decisions' log-odds divided by
        ``temperature``), how many were left out, and {frame: error norm (N)} of every check frame (a frame
        without a trusted estimate counts the prior mean's error). With a plate the checked frames are the
        contact frames (a contact frame read as free counts, as a miss): the coverage promised is the contact
        frames', and free frames, mostly read as free with a small σ, would dilute it. Without one, every frame
        but those trivially covered (F = 0 read as F = 0 with σ ≈ 0)."""
        err, std, trivial, norms = [], [], 0, {}
        for key, miss, F, contact, est in runs_:
            norms[key] = miss
            if est is None:
                continue
            est = cosserat.estimation.tempered(est, temperature)
            norms[key] = float(np.linalg.norm(est.force - F))
            if (plate is not None and not contact) or trivially_covered(F, est.std):
                trivial += 1
                continue
            err.append(np.abs(est.force - F))
            cov = with_scale_uncertainty(est.force, est.covariance, force_scale_std)
            std.append(np.sqrt(np.clip(np.diag(cov), 0.0, None)))
        return np.reshape(err, (-1, 3)), np.reshape(std, (-1, 3)), trivial, norms

    def reached(cov, n) -> bool:
        """The checked coverage (over n force components) reaches the target."""
        return bool(np.isfinite(cov) and n and cov >= COVERAGE_TARGET)

    if folds:
        # 0. the noise whose std follows a profile along the rod, where it estimates the checked frames' known
        #    forces better than the constant std by twice the paired standard error (else the constant one);
        # 1. the noise scale that estimates the checked frames' known forces best (the measured one, or wider
        #    where the model's own error is not the Gaussian it is measured as);
        # 2. the reported covariance scaled by the smallest factor that covers new errors like the checked ones; if 8x does
        #    not cover them, what the data cannot see is mis-stated too: the force prior is tempered as well
        runs = {1.0: check_runs(1.0, 1.0)}
        if "profile" in forms:
            profiled = check_runs(1.0, 1.0, "profile")
            gain, se = paired_gain(check_errors(runs[1.0])[3], check_errors(profiled)[3])
            record["noise_profile_check"] = {"gain_N": gain, "standard_error_N": se}
            if gain > 2 * se:
                form, runs = "profile", {1.0: profiled}
        runs.update({f: check_runs(f, 1.0, form) for f in NOISE_STEPS if f != 1.0})
        inflation, accuracy = better_noise_scale({f: check_errors(runs[f])[3] for f in NOISE_STEPS})
        # 1b. the contact decision's temperature: the divisor of its log-odds whose decisions on the checked
        #     frames (known contact) have the smallest log loss, where it beats the evidence as it is by twice the
        #     paired standard error (a decision this sure of free reports F = 0 with σ ≈ 0: no factor on σ covers it)
        if plate is not None:
            decided = [(est.contact_log_odds, bool(contact)) for _, _, _, contact, est in runs[inflation]
                       if est is not None and np.isfinite(est.contact_log_odds)]
            log_odds, contacts = zip(*decided) if decided else ((), ())
            temperature, table = better_decision_temperature(log_odds, contacts)
            record["decision_check"] = {"frames": len(decided), "log_loss": table}
        for pfactor in (1.0,) + PRIOR_INFLATION_STEPS:
            err, std, trivial, _ = check_errors(runs[inflation] if pfactor == 1.0 else
                                                check_runs(inflation, pfactor, form), temperature)
            need = covering_scale(err, std)
            scale, prior_inflation = min(need, MAX_STD_SCALE), pfactor
            coverage = coverage_2sigma(err, scale * std)
            tried.append([scale, pfactor, coverage, len(err), trivial])
            if need <= MAX_STD_SCALE or not len(err):
                break
        noise = forms[form].scaled(inflation)
        if plate is not None:
            plate = replace(plate, position_std=plate.position_std * inflation)
    prior = scaled_prior(shared.prior, prior_inflation)
    n_checked = tried[-1][3] if tried else 0
    record.update(noise_form="none" if noise is None else "profile" if noise.profiled else "constant",
                  force_scale_std=force_scale_std, force_scale_std_from=scale_how,
                  inflation=inflation, noise_scale_mean_error_N=accuracy, std_scale=scale,
                  decision_temperature=temperature,
                  prior_inflation=prior_inflation, check_coverage_2sigma=coverage,
                  check_frames=len(check), check=how, checked_frames=n_checked,
                  frames_left_out=tried[-1][4] if tried else 0, tried=tried,
                  seconds=time.perf_counter() - t0,
                  coverage_tolerance=coverage_tolerance(3 * n_checked) if n_checked else None,
                  checked_components=3 * n_checked,
                  coverage_target_reached=reached(coverage, 3 * n_checked) and resolves_target(3 * n_checked))
    record["uncertainty_note"] = uncertainty_note(shared.record, record)
    return ModelCalibration(noise, tprior, inflation, record, plate, prior, scale, force_scale_std, temperature)


def error_model_summary(record: dict) -> str:
    """One console line of an error model's record: the force scale's std, the check and its factors."""
    cov = record.get("check_coverage_2sigma", float("nan"))
    checked = (f"coverage {cov:.2f} on {record.get('checked_frames', 0)} frames" if np.isfinite(cov)
               else "no coverage measured")
    return (f"force scale (modulus) ±{100 * record.get('force_scale_std', 0.0):.2g} % ({record.get('force_scale_std_from', '')}); "
            f"check {record.get('check', '')}: {checked}, σ ×{record.get('std_scale', 1.0):.3g}, noise "
            f"×{record.get('inflation', 1.0):g}, prior ×{record.get('prior_inflation', 1.0):g}, contact log-odds "
            f"÷{record.get('decision_temperature', 1.0):g}")


def uncertainty_note(rig_record: dict, model_record: dict) -> str:
    """Short text of what an error model cannot promise ("" when the coverage check ran and reached its
    target on a converged rig calibration): the rig record of softforce.calibration, the model record above."""
    notes = []
    ok, why = rig_converged(rig_record)
    if not ok:
        notes.append(f"rig calibration did not converge ({why})")
    cov = model_record.get("check_coverage_2sigma", float("nan"))
    n = model_record.get("checked_frames", 0)
    m = model_record.get("checked_components", 3 * n)
    if not n or not np.isfinite(cov):
        notes.append(f"coverage check not run: {n} check frames ({model_record.get('check', '')})")
    elif not resolves_target(m):
        notes.append(f"coverage check on {m} components only (checked coverage {cov:.2f} ± "
                     f"{coverage_tolerance(m):.2f}: cannot resolve the {COVERAGE_TARGET} target)")
    elif not model_record.get("coverage_target_reached"):
        short = np.floor(cov * 1000.0) / 1000.0           # truncated: 0.9497 must not read as 0.95 < 0.95
        notes.append(f"checked coverage {short:.3f} < {COVERAGE_TARGET} even with sigma x{model_record['std_scale']:g}"
                     f" and the prior x{model_record['prior_inflation']:g}")
    return "; ".join(notes)
