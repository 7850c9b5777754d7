"""One tip-force estimator for every rod model: a MAP estimate under a stated statistical model.

The rod model (Cosserat shooting, PCC, PRB) supplies only its *model side* (:class:`ModelSide`): its
equilibrium residual c(x; F, τ) = 0 in internal unknowns x, the node positions and tangents of its centreline,
their derivatives, and a rest state to start from. Everything else is here, shared:

- **Unknowns** θ: the tip force F (3,) N and, with a tension prior, corrections δτ (n,) N to the tensions
  the PWM map predicts (the map's error is a nuisance with a measured scale). x follows θ by equilibrium.
- **Likelihood**: the observed points are matched to the model curve (closest point, unknown arc length)
  and their residuals whitened by the :class:`cosserat.noise.PointNoise` model (correlated depth and lateral
  errors along the rod, end errors along it).
- **Priors**: a Gaussian :class:`ForcePrior` on F, so that what the shape cannot see (the force along the
  backbone) comes back near the prior with a large σ; a :class:`TensionPrior` on δτ.
- **Contact** with a :class:`cosserat.contact.Plate`: two hypotheses, *contact* (the tip centre lies on the
  plate, within the plate's calibrated position_std, and F lies in the friction cone: F·n >= 0,
  |F_t| <= μ F·n, inequality constraints of the step's QP) and *free* (F = 0 and the tip in front of the
  plate). Each is fitted; their Laplace evidences decide between them, and the estimate is the posterior
  mixture (mean and covariance), so an undecided frame reports a large covariance, not a confident guess.
- **Sliding**: a contact tip that moved on the plate from its last stick point (carried by the warm start) by
  more than the measurement's noise slides; the contact fit is refitted with its friction on the cone's edge,
  opposite the motion (:func:`cosserat.fit.sliding_rows`), keeping the cone-only fit's evidence.
- **Solver**: reduced-space Gauss–Newton with Levenberg–Marquardt damping; every step a small QP (CasADi's
  ``conic`` with DAQP) when a constraint could be active; every iterate is an equilibrium of the model.
- **Uncertainty**: the Laplace covariance (inverse Gauss–Newton Hessian of the negative log posterior) at
  the optimum, and the mixture over hypotheses.

Fits start from the previous frame's solution of the same hypothesis (``warm_start``) and fall back to a
cold start (the rest shape under the tensions, with a first phase at fixed chord-length correspondences).

This module states the problem and combines the hypotheses (their evidences, the plate terms' prior
normalisers, the mixture); :mod:`cosserat.priors` holds the priors, :mod:`cosserat.fit` one hypothesis' fit
(the per-frame residuals and the Gauss–Newton QP loop).
"""
from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache
from typing import Protocol

import numpy as np
from scipy.special import log_ndtr

from .contact import Plate
from .fit import (CONTACT, FORCE, FREE, FrameProblem, Hypothesis, HypothesisFit, Layout, fit_hypothesis,
                  project_feasible, refinish, sliding_rows)
from .fit import matched_residuals  # noqa: F401  (re-exported: the calibrations' residuals)
from .matching import closest_points
from .noise import MAX_POINTS, PointNoise, average_points
from .priors import ForcePrior, StatisticalModel, TensionPrior, as_decision_temperature
from .solution import ForceEstimate, Shape
from .validation import as_flag

__all__ = ["ForcePrior", "TensionPrior", "StatisticalModel", "ModelSide", "Hypothesis", "estimate", "tempered",
           "statistics_of", "check_points_informative"]

MIN_DISTINCT_POINTS = 4        # fewer distinct observed points cannot determine a force
MIN_EXTENT_FRACTION = 0.15     # observed points spanning less than this fraction of L do not either
MAX_RESIDUAL_FRACTION = 0.02   # without a noise model: an RMS misfit above 2 % of L is points the model cannot explain
MAX_CHI2_PER_ROW = 9.0         # with one: a whitened misfit above 3 sigma RMS is
RETRY_CHI2 = 4.0               # a warm fit whose chi² per row exceeds 4x the last frame's (+1) is redone cold


# --- the model side ----------------------------------------------------------------------------------
class ModelSide(Protocol):
    """What a rod model supplies to the estimator (NumPy in, NumPy out, SI units).

    Linearisations return (c, dc (ni, ni + 3 + n), P (K, 3), dP (K, 3, ni + 3 + n), T (K, 3), dT (...)) with
    the derivative columns ordered (x, F, τ).
    """

    name: str
    robot: object
    s_nodes: np.ndarray
    n_internal: int

    def rest(self, force: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """A start x for the equilibrium under (force, tensions)."""

    def evaluate(self, x, force, tensions):
        """(c, P, T) at internal unknowns x."""

    def linearise(self, x, force, tensions):
        """(c, dc, P, dP, T, dT) at x."""

    def equilibrium(self, x0, force, tensions, jacobian=None):
        """(x, converged) with c(x) = 0, from x0; ``jacobian`` (ni, ni), dc/dx near x0, allows chord steps."""

    def shape(self, x, force, tensions, converged: bool, message: str, iterations: int) -> Shape:
        """The Shape at x."""



# --- prior normalisers of the plate terms -------------------------------------------------------------
@lru_cache(maxsize=64)
def _log_cone_mass(prior: ForcePrior, plate: Plate, samples: int = 20000) -> float:
    """log P(F in the friction cone) under the force prior (Monte Carlo, seeded: a constant of the pair)."""
    rng = np.random.default_rng(12345)
    L = np.linalg.cholesky(np.asarray(prior.covariance))
    F = np.asarray(prior.mean) + rng.standard_normal((samples, 3)) @ L.T
    inside = np.all(F @ plate.cone_rows().T <= 0, axis=1).mean()
    return float(np.log(max(inside, 1.0 / samples)))


def _plate_normalisers(frame: FrameProblem, free: HypothesisFit) -> dict:
    """log of each hypothesis' prior mass where its plate term holds (so that evidences compare fairly).

    From the free fit (F = 0): its tip gap g and gap gradient. Under the free hypothesis the gap's prior spread
    comes from the tensions' prior, under contact also from the force prior (first order about F = 0, mean
    force μ_F); the contact hypothesis' force prior is truncated to the friction cone.
    """
    out = {"contact": _log_cone_mass(frame.prior, frame.plate), "free": 0.0}
    if free is None or free.tip is None or free.tip_grad is None:
        return out
    sd = frame.plate.position_std
    grad = np.asarray(frame.plate.normal) @ free.tip_grad                  # (3 + n,)
    g0 = frame.plate.gap(free.tip)
    var_t = float(np.sum((grad[3:] * frame.tau_std) ** 2)) if frame.tau_std is not None else 0.0
    mean_c = g0 + float(grad[:3] @ (np.asarray(frame.prior.mean) - free.force))
    var_c = sd**2 + float(grad[:3] @ np.asarray(frame.prior.covariance) @ grad[:3]) + var_t
    out["contact"] += -0.5 * mean_c**2 / var_c - 0.5 * math.log(2 * math.pi * var_c)
    out["free"] = float(log_ndtr(g0 / math.sqrt(sd**2 + var_t)))
    return out



# --- the estimator ---------------------------------------------------------------------------------------
def check_points_informative(points: np.ndarray, length: float, radius: float) -> str:
    """'' if observed points (M, 3) m can determine a tip force, else the reason (too few, identical, too short)."""
    pts = np.asarray(points, float)
    keep = [tuple(pts[0])]
    for p in map(tuple, pts[1:]):
        if math.dist(p, keep[-1]) > 0.1 * radius:
            keep.append(p)
    if len(keep) < MIN_DISTINCT_POINTS:
        return (f"the points do not determine a force: {len(keep)} distinct points (need at least "
                f"{MIN_DISTINCT_POINTS}, at least {0.1 * radius * 1e3:.2f} mm apart)")
    extent = float(np.linalg.norm(np.asarray(keep[-1]) - np.asarray(keep[0])))
    reach = float(np.max(np.linalg.norm(pts, axis=1)))
    if max(extent, reach) < MIN_EXTENT_FRACTION * length:
        return (f"the points do not determine a force: they span {max(extent, reach) * 1e3:.1f} mm, less than "
                f"{MIN_EXTENT_FRACTION:.0%} of the rod's length")
    return ""


def _warm_fits(warm_start) -> dict:
    """{hypothesis name: HypothesisFit} of a previous estimate (or {} for None / foreign objects)."""
    if warm_start is None:
        return {}
    hyps = getattr(warm_start, "hypotheses", None)
    if hyps:
        return {h.name: h for h in hyps if isinstance(h, HypothesisFit) and h.converged}
    return {}


def contact_anchor(previous) -> tuple:
    """(the stick point (3,) m the previous frame's contact left, the std (m) of each in-plane component of the
    tip's displacement from it), or (None, 0.0) when that frame was not in contact (posterior probability
    <= 0.5) or has no converged contact fit with one. The stick point is where the tip last settled: the end of
    the last measured slide, or the touchdown; a frame without a measured slide leaves it where it was, so slow
    slides add up over frames. The std is √2 times the point's in-plane Laplace std (the current tip is taken
    as well measured)."""
    fit = _warm_fits(previous).get(CONTACT.name)
    if fit is None or fit.anchor is None or not getattr(previous, "contact_probability", float("nan")) > 0.5:
        return None, 0.0
    return np.asarray(fit.anchor, float).copy(), math.sqrt(2.0) * fit.anchor_std


def _tip_std(fit: HypothesisFit, plate: Plate) -> float | None:
    """The std (m) of each in-plane component of a fit's tip (its Laplace covariance), None if unknown."""
    if fit.tip is None or fit.tip_grad is None:
        return None
    n = np.asarray(plate.normal)
    G = (np.eye(3) - np.outer(n, n)) @ fit.tip_grad[:, :3]
    var = float(np.trace(G @ np.asarray(fit.covariance, float) @ G.T)) / 2.0
    return math.sqrt(var) if np.isfinite(var) and var > 0 else None


def _sliding(frame: FrameProblem, fit: HypothesisFit, previous, max_iterations: int) -> HypothesisFit:
    """The contact fit refitted with the sliding-friction rows when its tip slid on the plate from the last
    stick point (cosserat.fit.sliding_rows: the friction on the cone's edge, opposite the motion), carrying the
    stick point on: the slide's end after a measured slide, the touchdown for a new contact, else the same
    point. The fit itself when the refit does not converge. The rows inform the force and its covariance,
    not the choice of hypothesis: the refit keeps the cone-only fit's evidence. (Without a noise model the
    final refinish under the shared noise scale recomputes the covariance without the rows.)"""
    anchor, sd = contact_anchor(previous)
    here = _tip_std(fit, frame.plate)
    if anchor is None:
        return fit if here is None else replace(fit, anchor=fit.tip.copy(), anchor_std=here)
    kept = sd / math.sqrt(2.0)                     # the stick point's own std
    scale = float(np.sqrt(np.trace(np.asarray(frame.prior.covariance)) / 3.0))
    rows = sliding_rows(frame.plate, anchor, sd, fit.tip, fit.force, scale)
    if not len(rows):
        return replace(fit, anchor=anchor, anchor_std=kept)
    frame.slip = rows
    try:
        again = fit_hypothesis(frame, CONTACT, fit.theta, fit.x, max_iterations, False, fit.dc_dx)
    finally:
        frame.slip = None
    if not again.converged:                        # it slid: the stick point moves to the cone-only fit's tip
        return replace(fit, anchor=fit.tip.copy(), anchor_std=kept if here is None else here)
    here = _tip_std(again, frame.plate)
    return replace(again, log_evidence=fit.log_evidence, iterations=fit.iterations + again.iterations,
                   anchor=again.tip.copy(), anchor_std=kept if here is None else here)


def _start(frame: FrameProblem, hyp: Hypothesis, warm: HypothesisFit | None, warm_shape):
    """(θ0, x0, cold, dc/dx near x0 or None) for a hypothesis: the previous frame's solution of the same kind
    (x moved to first order by the change of the loads), else the rest state."""
    layout = Layout(frame, hyp)
    theta0 = np.zeros(layout.p)
    model = frame.model
    if warm is not None and warm.x.shape == (model.n_internal,):
        F, tau = warm.force, warm.tensions
        if layout.nf:
            theta0[:3] = F
        if layout.nt and len(tau) == len(frame.tau_hat):
            theta0[layout.nf:] = tau - frame.tau_hat
        x0 = warm.x.copy()
        F0, tau0 = layout.loads(frame, project_feasible(frame, hyp, layout, theta0))
        if warm.dx_dload is not None and len(tau0) == len(tau):
            x0 = x0 + warm.dx_dload @ np.concatenate([F0 - F, tau0 - tau])
        return theta0, x0, False, warm.dc_dx
    if warm_shape is not None and layout.nf and warm_shape.tip_force is not None:
        x = model.internal_from_shape(warm_shape) if hasattr(model, "internal_from_shape") else None
        if x is not None:
            theta0[:3] = warm_shape.tip_force
            return theta0, x, False, None
    F, tau = layout.loads(frame, theta0)
    return theta0, model.rest(F, tau), True, None


def statistics_of(statistics: StatisticalModel | None = None, **parts) -> StatisticalModel:
    """The StatisticalModel of an estimate: ``statistics`` itself, or one made of ``parts`` (noise, prior,
    tension_prior, plate, contact_probability, decision_temperature; None: the default); ValueError when both
    are given."""
    given = {k: v for k, v in parts.items() if v is not None}
    if statistics is None:
        return StatisticalModel(**given)
    if not isinstance(statistics, StatisticalModel):
        raise ValueError(f"statistics must be a cosserat.StatisticalModel, got {type(statistics).__name__}")
    if given:
        raise ValueError(f"give the statistical model either as statistics= or by its parts, not both "
                         f"({', '.join(sorted(given))} given beside statistics)")
    return statistics


def estimate(model: ModelSide, tensions, points, *, statistics: StatisticalModel | None = None, warm_start=None,
             tip_observed: bool = False, max_iterations: int = 40, noise: PointNoise | None = None,
             prior: ForcePrior | None = None, tension_prior: TensionPrior | None = None, plate: Plate | None = None,
             contact_probability: float | None = None, decision_temperature: float | None = None) -> ForceEstimate:
    """MAP tip force (3,) N of ``model`` under tensions (n,) N matching ordered points (M, 3) m in B.

    ``statistics`` is the statistical model (a StatisticalModel: noise, force prior, tension prior, plate,
    contact probability, decision temperature); its parts may be given one by one instead (``noise=``,
    ``prior=``, ...), not both.
    ``tip_observed`` True: the last point is the tip centre itself. See the module docstring for the model.
    Returns a ForceEstimate: the posterior mean and covariance (a mixture over the contact hypotheses when a
    plate is given), ``converged`` and ``message``, ``contact_probability`` and the fitted ``hypotheses``
    (each reusable as the next frame's warm start).
    """
    tau_hat = np.asarray(tensions, float)
    pts = np.asarray(points, float)
    robot = model.robot
    stats = statistics_of(statistics, noise=noise, prior=prior, tension_prior=tension_prior, plate=plate,
                          contact_probability=contact_probability,
                          decision_temperature=decision_temperature).with_prior_for(robot)
    noise, prior, tension_prior, plate = stats.noise, stats.prior, stats.tension_prior, stats.plate
    pc = stats.contact_probability
    if isinstance(max_iterations, bool) or int(max_iterations) != max_iterations or not 1 <= max_iterations <= 10000:
        raise ValueError(f"max_iterations must be an integer in [1, 10000], got {max_iterations!r}")
    if len(pts) > MAX_POINTS:
        raise ValueError(f"points: {len(pts)} observed points exceed the limit of {MAX_POINTS} (more than the "
                         f"noise model can resolve along one rod; pass fewer, e.g. every k-th)")
    fit_pts, counts = average_points(pts)
    frame = FrameProblem(model, fit_pts, tau_hat, noise, prior, tension_prior, plate,
                         as_flag("tip_observed", tip_observed), counts=counts, observed=pts)
    reason = check_points_informative(fit_pts, robot.length, robot.radius)
    if reason:
        return _uninformed(frame, reason)
    hyps = [FORCE] if plate is None else [CONTACT, FREE]
    warm = _warm_fits(warm_start)
    warm_shape = getattr(warm_start, "shape", warm_start) if warm_start is not None else None
    if warm_shape is not None and not isinstance(warm_shape, Shape):
        raise ValueError("warm_start must be a previous ForceEstimate or Shape of the same model")
    if isinstance(warm_shape, Shape) and warm_shape.model != model.name:
        raise ValueError(f"warm_start comes from the {warm_shape.model!r} model, not {model.name!r}")
    fits = []
    for hyp in hyps:
        theta0, x0, cold, dc_dx = _start(frame, hyp, warm.get(hyp.name), warm_shape)
        fit = fit_hypothesis(frame, hyp, theta0, x0, int(max_iterations), cold, dc_dx)
        prev = warm.get(hyp.name)
        if not cold and (not fit.converged or (prev is not None and prev.rows and fit.rows and
                                               fit.chi2 / fit.rows > RETRY_CHI2 * prev.chi2 / prev.rows + 1.0)):
            theta0, x0, _, _ = _start(frame, hyp, None, None)
            again = fit_hypothesis(frame, hyp, theta0, x0, int(max_iterations), True)
            if again.converged and (not fit.converged or -again.log_evidence < -fit.log_evidence):
                fit = again
        if hyp is CONTACT and fit.converged:
            fit = _sliding(frame, fit, warm_start, int(max_iterations))
        fits.append(fit)
    if frame.noise is None and len(fits) > 1:
        # one noise scale for all hypotheses (their evidences must describe the same data the same way)
        sig = min(f.noise_std for f in fits if np.isfinite(f.noise_std)) if any(
            np.isfinite(f.noise_std) for f in fits) else 1e-3
        frame.noise = PointNoise.isotropic(sig)
        fits = [refinish(frame, f) for f in fits]
    return _combine(frame, fits, pc, stats.decision_temperature)


def _uninformed(frame: FrameProblem, reason: str) -> ForceEstimate:
    """Points that cannot determine a force: the prior, not converged, with the reason."""
    model = frame.model
    F0 = np.asarray(frame.prior.mean)
    x, ok = model.equilibrium(model.rest(F0, frame.tau_hat), F0, frame.tau_hat)
    shape = model.shape(x, F0, frame.tau_hat, ok, reason, 0)
    return ForceEstimate(force=F0.copy(), converged=False, residual=float("nan"), shape=shape,
                         covariance=np.asarray(frame.prior.covariance, float), message=reason,
                         n_points=len(frame.observed), tensions=frame.tau_hat.copy())



def _unexplained(frame: FrameProblem, fit: HypothesisFit) -> str:
    """'' if the fit explains the points under the noise model, else why not (points the model cannot explain).

    With a measured noise model the whitened misfit per row must stay below 3 sigma RMS; without one (the
    scale is estimated from the residual itself) the RMS point distance must stay below 2 % of the length.
    """
    if frame.noise_given:
        per_row = fit.chi2 / max(fit.rows, 1)
        if per_row > MAX_CHI2_PER_ROW:
            return (f"fit misfit {math.sqrt(per_row):.1f} sigma RMS under the noise model (limit "
                    f"{math.sqrt(MAX_CHI2_PER_ROW):.0f}): points the model cannot explain ({fit.name} hypothesis)")
        return ""
    limit = MAX_RESIDUAL_FRACTION * frame.model.robot.length
    if fit.residual > limit:
        return (f"fit residual {fit.residual * 1e3:.2f} mm exceeds {MAX_RESIDUAL_FRACTION:.0%} of the length: "
                f"points the model cannot explain ({fit.name} hypothesis)")
    return ""


def _observed_rms(frame: FrameProblem, x, force, tensions, chunk: int = 2000) -> float:
    """RMS distance (m) of all observed points (before averaging) to the model curve at x, in bounded memory."""
    _, P, T = frame.model.evaluate(x, force, tensions)
    total = 0.0
    for i in range(0, len(frame.observed), chunk):
        pts = frame.observed[i:i + chunk]
        total += float(np.sum((pts - closest_points(frame.model.s_nodes, P, T, pts).points) ** 2))
    return math.sqrt(total / len(frame.observed))


def _combine(frame: FrameProblem, fits: list, pc: float, temperature: float = 1.0) -> ForceEstimate:
    """The posterior mixture of the fitted hypotheses (log-odds divided by ``temperature``) -> ForceEstimate."""
    model = frame.model
    log_w = np.array([f.log_evidence for f in fits], float)
    if frame.plate is not None:
        norm = _plate_normalisers(frame, next((f for f in fits if f.name == "free" and f.converged), None))
        for k, f in enumerate(fits):
            log_w[k] += (math.log(pc) if f.name == "contact" else math.log(1 - pc)) - norm[f.name]
    ok = [f.converged for f in fits]
    log_odds = _contact_log_odds(fits, log_w) if all(ok) else float("nan")
    w = _weights(fits, log_w, temperature)
    mean, cov = _mixture(fits, w)
    best = fits[int(np.argmax(w))]
    layout = Layout(frame, best.hypothesis)
    unexplained = _unexplained(frame, best)
    converged = all(ok) and not unexplained
    if not all(ok):
        bad = [f for f in fits if not f.converged]
        message = "; ".join(f"{f.name} hypothesis: {f.message}" for f in bad)
    else:
        message = unexplained or "converged"
    F, tau = layout.loads(frame, best.theta)
    shape = model.shape(best.x, F, tau, best.converged, best.message, best.iterations)
    residual = best.residual if frame.counts is None else _observed_rms(frame, best.x, F, tau)
    for f in fits:
        f.shape = None
    p_contact = float("nan")
    if frame.plate is not None:
        p_contact = _contact_weight(fits, w)
    return ForceEstimate(force=np.asarray(mean, float), converged=bool(converged), residual=residual,
                         shape=shape, covariance=np.asarray(cov, float), message=message,
                         iterations=int(sum(f.iterations for f in fits)), n_points=len(frame.observed),
                         contact_probability=p_contact, hypotheses=tuple(fits), tensions=best.tensions.copy(),
                         contact_log_odds=log_odds)


def _contact_log_odds(fits: list, log_w: np.ndarray) -> float:
    """log P(contact) - log P(free) of the weights' log values (NaN unless both hypotheses are there)."""
    names = [f.name for f in fits]
    if "contact" not in names or "free" not in names:
        return float("nan")
    return float(log_w[names.index("contact")] - log_w[names.index("free")])


def _contact_weight(fits: list, w: np.ndarray) -> float:
    """The posterior probability of contact: the weight of the contact hypothesis (0 without one)."""
    return float(sum(wk for wk, f in zip(w, fits) if f.name == "contact"))


def _weights(fits: list, log_w: np.ndarray, temperature: float) -> np.ndarray:
    """The hypotheses' posterior weights from their log values divided by ``temperature`` (those of the converged
    ones, equal, when any did not converge)."""
    if all(f.converged for f in fits):
        z = log_w if temperature == 1.0 else log_w / temperature
        w = np.exp(z - np.max(z))
        return w / w.sum()
    w = np.array([1.0 if f.converged else 0.0 for f in fits])
    return w / w.sum() if w.sum() > 0 else np.full(len(fits), 1.0 / len(fits))


def _mixture(fits: list, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (3,) N and covariance (3, 3) N² of the hypotheses' mixture with weights w."""
    mean = sum(wk * f.force for wk, f in zip(w, fits))
    cov = sum(wk * (f.covariance + np.outer(f.force - mean, f.force - mean)) for wk, f in zip(w, fits))
    return mean, cov


def tempered(estimate: ForceEstimate, temperature: float) -> ForceEstimate:
    """A contact/free estimate (ForceEstimate with both hypotheses converged) -> the same estimate with its
    posterior log-odds of contact divided by ``temperature`` (≥ 1) instead: the mixture's mean, covariance
    and contact probability recomputed from its hypotheses, everything else kept. An estimate without a
    converged contact/free pair (whose ``contact_log_odds`` is NaN) is returned as it is.

    The same, up to rounding, as estimating with ``decision_temperature=temperature`` (the estimate given having
    been made at 1), without fitting again; at 1 the estimate itself.
    """
    t = as_decision_temperature(temperature)
    fits = list(estimate.hypotheses)
    lam = estimate.contact_log_odds
    if t == 1.0 or not np.isfinite(lam):          # finite only for a converged contact/free pair (_combine)
        return estimate
    w = _weights(fits, np.array([lam if f.name == "contact" else 0.0 for f in fits]), t)
    mean, cov = _mixture(fits, w)
    return replace(estimate, force=np.asarray(mean, float), covariance=np.asarray(cov, float),
                   contact_probability=_contact_weight(fits, w))
