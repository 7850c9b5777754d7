"""One hypothesis' MAP fit: the per-frame problem (stacked whitened residuals of the points, the priors and the
plate term along the model's equilibrium manifold), its damped Gauss–Newton QP iterations, and the Laplace
covariance and evidence at the optimum. :mod:`cosserat.estimation` fits every hypothesis with it and combines
them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.special import log_ndtr

from .matching import chord_arclength, closest_points, matched_jacobian, points_at
from .noise import PointNoise, whitening
from .priors import ForcePrior, TensionPrior
from .contact import Plate, _plane_basis
from .solution import Shape

__all__ = ["Hypothesis", "HypothesisFit", "FORCE", "CONTACT", "FREE", "FrameProblem", "Layout", "matched_residuals",
           "fit_hypothesis", "project_feasible", "refinish", "sliding_rows"]

STEP_SIGMA = 0.05              # converged: the undamped step from the iterate is below 5 % of every std,
STALL_SIGMA = 0.2              # or below 20 % of it when the step just taken (damped) was below 5 %
_IID_FLOOR = 1e-12             # m: floor of the residual-estimated iid noise scale
FEASIBILITY_TOL = 1e-8         # relative: a constraint G δ <= h holds within FEASIBILITY_TOL (1 + |h|) (the QP's)
SLIP_Z = 2.0                   # the tip moved on the plate by more than 2 std of the measured displacement: it slides
FRICTION_REL_STD = 0.1         # relative std of the plate's Coulomb coefficient in the sliding rows


# --- hypotheses --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Hypothesis:
    """One hypothesis about the tip: its name, whether F is unknown, and how the plate enters.

    plate: None (no plate term), "contact" (tip on the plate, F in the friction cone) or "clear" (F = 0, the
    tip in front of the plate).
    """

    name: str
    force_free: bool
    plate: str | None = None


FORCE = Hypothesis("force", True)               # no plate: an unknown tip force
CONTACT = Hypothesis("contact", True, "contact")
FREE = Hypothesis("free", False, "clear")


@dataclass
class HypothesisFit:
    """A fitted hypothesis: force (3,) N, covariance (3, 3) N², tensions (n,) N, internal state, its log
    evidence, convergence, the RMS point residual (m), the whitened chi² and its row count."""

    hypothesis: Hypothesis
    force: np.ndarray
    covariance: np.ndarray
    tensions: np.ndarray
    theta: np.ndarray
    x: np.ndarray
    log_evidence: float
    converged: bool
    message: str
    iterations: int
    residual: float
    chi2: float
    rows: int
    shape: Shape | None = None
    noise_std: float = float("nan")     # the iid scale estimated from the residual (no noise model)
    tip: np.ndarray | None = None        # (3,) m tip centre of the fit
    tip_grad: np.ndarray | None = None   # (3, 3 + n) its derivative with respect to (F, τ)
    dc_dx: np.ndarray | None = None      # (ni, ni) equilibrium Jacobian at x (the next frame's chord steps)
    dx_dload: np.ndarray | None = None   # (ni, 3 + n) dx/d(F, τ) along the equilibrium (its predictor)
    anchor: np.ndarray | None = None     # (3,) m contact: the stick point the next frame's slide is measured from
    anchor_std: float = 0.0              # m, std of each in-plane component of that point

    @property
    def name(self) -> str:
        return self.hypothesis.name


# --- the per-frame problem ---------------------------------------------------------------------------
@dataclass
class FrameProblem:
    model: object                    # the rod model's side (cosserat.estimation.ModelSide)
    points: np.ndarray
    tau_hat: np.ndarray
    noise: PointNoise | None
    prior: ForcePrior
    tension_prior: TensionPrior | None
    plate: Plate | None
    tip_observed: bool
    sigma_iid: float = 1e-3          # scale used while noise is None (re-estimated each iteration)
    noise_given: bool = True
    prior_U: np.ndarray = field(default=None)
    tau_std: np.ndarray | None = None
    counts: np.ndarray | None = None      # (M,) observed points each fitted point averages (None: one each)
    observed: np.ndarray | None = None    # (M0, 3) the observed points before averaging
    slip: np.ndarray | None = None        # (k, 3) sliding-friction rows R on F of the contact hypothesis (R F)

    def __post_init__(self):
        self.noise_given = self.noise is not None
        P = np.linalg.inv(np.asarray(self.prior.covariance))
        self.prior_U = np.linalg.cholesky(P).T           # precision = Uᵀ U
        if self.tension_prior is not None:
            self.tau_std = self.tension_prior.std(self.tau_hat)


class Layout:
    """θ of one hypothesis: [F (3) if force_free] + [δτ (n) if a tension prior]; the selections of F and τ."""

    def __init__(self, frame: FrameProblem, hyp: Hypothesis):
        n = len(frame.tau_hat)
        self.nf = 3 if hyp.force_free else 0
        self.nt = n if frame.tension_prior is not None else 0
        self.p = self.nf + self.nt
        self.dF = np.zeros((3, self.p))
        self.dF[:, :self.nf] = np.eye(3)[:, :self.nf] if self.nf else 0.0
        self.dT = np.zeros((n, self.p))
        if self.nt:
            self.dT[:, self.nf:] = np.eye(n)

    def loads(self, frame: FrameProblem, theta):
        F = theta[:3] if self.nf else np.zeros(3)
        tau = frame.tau_hat + (theta[self.nf:] if self.nt else 0.0)
        return np.asarray(F, float), np.maximum(np.asarray(tau, float), 0.0)


@dataclass
class _Eval:
    """Everything at one iterate: θ, x, loads, stacked whitened residual ρ and Jacobian A, diagnostics."""

    theta: np.ndarray
    x: np.ndarray
    F: np.ndarray
    tau: np.ndarray
    rho: np.ndarray
    A: np.ndarray | None
    n_data: int
    rms: float
    log_det_noise: float
    P: np.ndarray
    dP: np.ndarray | None
    sigma_iid: float
    S: np.ndarray | None = None        # dx/dθ = −S along the equilibrium manifold
    W: object = None                   # the whitening used
    tip_grad: np.ndarray | None = None  # (3, 3 + n) d tip / d(F, τ) along the equilibrium manifold
    dc_dx: np.ndarray | None = None    # (ni, ni) equilibrium Jacobian at x
    S_load: np.ndarray | None = None   # (ni, 3 + n): dx/d(F, τ) = −S_load
    match: object = None               # the point matches (cosserat.matching.Match)

    @property
    def phi(self) -> float:
        return 0.5 * float(self.rho @ self.rho)

    def rescaled(self, sigma: float) -> "_Eval":
        """This evaluation with the iid noise scale ``sigma`` (m) instead of its own (noise model None)."""
        f = self.sigma_iid / sigma
        rho = self.rho.copy()
        rho[: self.n_data] *= f
        A = None
        if self.A is not None:
            A = self.A.copy()
            A[: self.n_data] *= f
        out = _Eval(**{**self.__dict__, "rho": rho, "A": A, "sigma_iid": sigma})
        out.log_det_noise = self.log_det_noise + 2.0 * self.n_data * np.log(sigma / self.sigma_iid)
        return out


def _manifold(lin, ni: int):
    """(S, dP, dT): dx/d(F, τ) = −S and the node positions' and tangents' derivatives (K, 3, 3 + n) with respect
    to (F, τ) along the equilibrium manifold c = 0 (implicit function theorem), from a linearisation."""
    c, dc, P, dP, T, dT = lin
    S = np.linalg.solve(dc[:, :ni], dc[:, ni:])
    return S, dP[:, :, ni:] - dP[:, :, :ni] @ S, dT[:, :, ni:] - dT[:, :, :ni] @ S


def _reduced(lin, layout: Layout, ni: int):
    """(P, dP/dθ, T, dT/dθ (K, 3, p), S (ni, p), d tip/d(F, τ) (3, 3 + n), S (ni, 3 + n)) along the
    equilibrium manifold."""
    cols = np.vstack([layout.dF, layout.dT])
    S, dP, dT = _manifold(lin, ni)
    return lin[2], dP @ cols, lin[4], dT @ cols, S @ cols, dP[-1], S


def _plate_rows(frame: FrameProblem, hyp: Hypothesis, P, dP):
    """Plate term: (ρ (k,), A (k, p)) — contact: gap / σ; clear: the one-sided −log Φ(gap / σ) as a residual."""
    if frame.plate is None or hyp.plate is None:
        return np.zeros(0), (None if dP is None else np.zeros((0, dP.shape[2])))
    n = np.asarray(frame.plate.normal)
    sd = frame.plate.position_std
    z = frame.plate.gap(P[-1]) / sd
    dz = None if dP is None else (n @ dP[-1]) / sd
    if hyp.plate == "contact":
        return np.array([z]), (None if dz is None else dz[None, :])
    # clear: cost −log Φ(z) written as ½ ρ² with ρ = sqrt(−2 log Φ(z)); dρ/dz = −φ(z) / (Φ(z) ρ)
    lp = float(log_ndtr(z))
    rho = math.sqrt(max(-2.0 * lp, 0.0))
    if dz is None:
        return np.array([rho]), None
    if rho < 1e-8:
        drho = 0.0
    else:
        log_phi = -0.5 * z * z - 0.5 * math.log(2 * math.pi)
        drho = -math.exp(log_phi - lp) / rho
    return np.array([rho]), (drho * dz)[None, :]


def sliding_rows(plate: Plate, anchor, displacement_std: float, tip, force, force_std: float) -> np.ndarray:
    """Coulomb sliding as rows on the tip force: (plate, previous contact point (3,) m, std (m) of each in-plane
    component of the tip's measured displacement, tip (3,) m, force (3,) N, a force scale (N)) -> (k, 3) R,
    whose residual is R F (k = 2 when the tip slid, else 0).

    A tip that has moved on the plate from ``anchor`` by d, |d| > SLIP_Z ``displacement_std``, slides, and
    friction then sits on the cone's edge opposite the motion: F_t = −μ F_n ŝ, ŝ = d / |d| (maximum
    dissipation). The rows are the two in-plane components of F_t + μ F_n ŝ over
    σ = μ F_n √((σ_d / |d|)² + FRICTION_REL_STD²): the direction's error from the displacement's noise and
    the declared coefficient's uncertainty, with F_n from ``force`` (at least a tenth of ``force_std``).
    No rows without friction or without a motion above the noise.

    Example
    -------
    >>> plate = Plate((0.02, 0.0, 0.14), (-1.0, 0.0, 0.0), friction=0.5)
    >>> edge = 0.2 * (np.asarray(plate.normal) - 0.5 * np.array([0.0, 1.0, 0.0]))   # sliding along +y
    >>> R = sliding_rows(plate, (0.02, 0.0, 0.14), 5e-4, (0.02, 5e-3, 0.14), edge, 0.1)
    >>> R.shape, bool(np.allclose(R @ edge, 0.0))
    ((2, 3), True)
    """
    mu = plate.friction
    if anchor is None or mu <= 0 or not displacement_std > 0:
        return np.zeros((0, 3))
    n = np.asarray(plate.normal)
    proj = np.eye(3) - np.outer(n, n)
    d = proj @ (np.asarray(tip, float) - np.asarray(anchor, float))
    dist = float(np.linalg.norm(d))
    if dist <= SLIP_Z * displacement_std:
        return np.zeros((0, 3))
    fn = max(float(np.asarray(force, float) @ n), 0.1 * float(force_std))
    sd = mu * fn * math.hypot(displacement_std / dist, FRICTION_REL_STD)
    return np.vstack(_plane_basis(n)) @ (proj + mu * np.outer(d / dist, n)) / sd


def _match_last_to_tip(match, s_nodes, P, T) -> None:
    """Match the last observed point to the model's tip node (point to point), in place."""
    match.s[-1] = s_nodes[-1]
    match.points[-1] = P[-1]
    match.tangents[-1] = T[-1] / np.linalg.norm(T[-1])
    match.segment[-1] = len(s_nodes) - 2
    match.weights[-1] = (0.0, 0.0, 1.0, 0.0)
    match.interior[-1] = False


def _evaluate(frame: FrameProblem, hyp: Hypothesis, layout: Layout, theta, x, want_jac: bool, fixed_s=None,
              sigma_iid=None, W=None, match=None) -> _Eval:
    """Stack the whitened data, prior, plate and sliding-friction residuals at (θ, x) (x already an equilibrium).

    ``W`` reuses a whitening (a trial step is judged with the whitening of the point it starts from);
    ``match`` the point matches of an evaluation at the same (θ, x).
    """
    model = frame.model
    F, tau = layout.loads(frame, theta)
    S = tip_grad = dc_dx = S_load = None
    if want_jac:
        lin = model.linearise(x, F, tau)
        dc_dx = lin[1][:, :model.n_internal]
        P, dP, T, dT, S, tip_grad, S_load = _reduced(lin, layout, model.n_internal)
    else:
        _, P, T = model.evaluate(x, F, tau)
        dP = dT = None
    s_nodes = model.s_nodes
    pts = frame.points
    if match is None and fixed_s is not None:
        match = points_at(s_nodes, P, T, fixed_s)
    elif match is None:
        match = closest_points(s_nodes, P, T, pts)
        if frame.tip_observed:
            _match_last_to_tip(match, s_nodes, P, T)       # the last point is the tip centre itself
    e = pts - match.points
    Jc = matched_jacobian(match, s_nodes, dP, dT) if want_jac else None   # d curve point / dθ at fixed s
    # the first and last points always carry an along-rod row (so that every hypothesis describes the same
    # data): point to point where they are matched to an end of the curve, zero where matched inside it
    end = np.zeros(len(pts), bool)
    end[[0, -1]] = True
    inside_end = end & match.interior
    t = match.tangents
    e_rows = e.copy()
    e_rows[inside_end] -= np.sum(e[inside_end] * t[inside_end], axis=1, keepdims=True) * t[inside_end]
    J_rows = None
    if want_jac:
        J_rows = -Jc
        if np.any(inside_end):
            ti = t[inside_end]
            J_rows[inside_end] -= ti[:, :, None] * np.einsum("ij,ijp->ip", ti, J_rows[inside_end])[:, None, :]
    rms = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    if frame.noise is None:
        sig = sigma_iid if sigma_iid is not None else frame.sigma_iid
        noise = PointNoise.isotropic(sig)
    else:
        sig = float("nan")
        noise = frame.noise
    if W is None:
        W = whitening(noise, match.s, match.points, t, end, frame.counts)
    rho_d, A_d = W.rows(e_rows, J_rows)
    rows = [rho_d]
    jacs = [A_d]
    if layout.nf:
        rows.append(frame.prior_U @ (F - np.asarray(frame.prior.mean)))
        jacs.append(frame.prior_U @ layout.dF if want_jac else None)
    if layout.nt:
        rows.append((tau - frame.tau_hat) / frame.tau_std)
        jacs.append((layout.dT / frame.tau_std[:, None]) if want_jac else None)
    rp, Ap = _plate_rows(frame, hyp, P, dP)
    rows.append(rp)
    jacs.append(Ap)
    if hyp.plate == "contact" and layout.nf and frame.slip is not None:
        rows.append(frame.slip @ F)
        jacs.append(frame.slip @ layout.dF if want_jac else None)
    rho = np.concatenate(rows)
    A = np.vstack(jacs) if want_jac else None
    return _Eval(theta=np.array(theta, float), x=np.array(x, float), F=F, tau=tau, rho=rho, A=A,
                 n_data=len(rho_d), rms=rms, log_det_noise=W.log_det, P=P, dP=dP, sigma_iid=sig, S=S, W=W,
                 tip_grad=tip_grad, dc_dx=dc_dx, S_load=S_load, match=match)


def matched_residuals(model, x, force, tensions, points):
    """Residuals of points (M, 3) m against the model curve at equilibrium x under (force, tensions).

    Returns (e (M, 3) m: the normal part inside the curve, the full difference at its ends; de/d(F, τ)
    (M, 3, 3 + n) along the equilibrium manifold; the closest-point Match). For calibrations.
    """
    n = len(tensions)
    lin = model.linearise(x, force, tensions)
    P, T = lin[2], lin[4]
    _, dP_th, dT_th = _manifold(lin, model.n_internal)
    match = closest_points(model.s_nodes, P, T, points)
    e = points - match.points
    J = -matched_jacobian(match, model.s_nodes, dP_th, dT_th)
    t = match.tangents
    inside = match.interior
    e[inside] -= np.sum(e[inside] * t[inside], axis=1, keepdims=True) * t[inside]
    J[inside] -= t[inside][:, :, None] * np.einsum("ij,ijp->ip", t[inside], J[inside])[:, None, :]
    if J.shape[2] != 3 + n:
        raise ValueError(f"the {model.name} model's Jacobian has {J.shape[2]} load columns, not 3 + {n} (tip force "
                         f"and tensions): its linearise() breaks the ModelSide contract")
    return e, J, match


# --- the step: a damped Gauss–Newton QP -----------------------------------------------------------------
@lru_cache(maxsize=16)
def _qp_solver(p: int, m: int):
    """CasADi's DAQP for a dense QP of p unknowns and m constraints, called through the NumPy buffer
    interface (a dict call converts every argument to a DM, 4x the cost of the solve)."""
    import casadi as ca
    from .compiled import NumpyFunction
    fn = ca.conic("softforce_step", "daqp", {"h": ca.Sparsity.dense(p, p), "a": ca.Sparsity.dense(m, p)},
                  {"error_on_fail": False})
    names = fn.name_in()
    fixed = {"lba": np.full(m, -np.inf), "lbx": np.full(p, -np.inf), "ubx": np.full(p, np.inf)}
    zeros = {n: np.zeros(fn.numel_in(i)) for i, n in enumerate(names)}
    return NumpyFunction(fn), names, {**zeros, **fixed}


def _solve_qp(H, g, G, h):
    """argmin ½ δᵀHδ + gᵀδ subject to G δ <= h by DAQP, or None unless its KKT conditions certify the answer
    (the buffer interface leaves the solver's own status unread)."""
    qp, names, base = _qp_solver(*G.T.shape)
    args = {**base, "h": H, "g": g, "a": G, "uba": h}
    d, _, lam, _ = (np.asarray(o).ravel() for o in qp(*(args[n] for n in names)))
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(lam))):
        return None
    scale = 1.0 + float(np.max(np.abs(g))) + float(np.max(np.abs(H @ d)))
    slack = h - G @ d
    tol = FEASIBILITY_TOL * (1.0 + np.abs(h))
    ok = (np.max(np.abs(H @ d + g + G.T @ lam)) <= 1e-8 * scale and np.all(lam >= -1e-10 * scale)
          and np.all(slack >= -tol) and np.all(np.abs(lam * slack) <= 1e-8 * scale * (1.0 + np.abs(h))))
    return d if ok else None


def _constraints(frame: FrameProblem, hyp: Hypothesis, layout: Layout, theta):
    """Linear constraints G δ <= h on the step δ: friction cone on F (contact) and τ >= 0 (tension prior)."""
    G, h = [], []
    if hyp.plate == "contact" and layout.nf:
        C = frame.plate.cone_rows()
        G.append(C @ layout.dF)
        h.append(-C @ theta[:3])
    if layout.nt:
        G.append(-layout.dT)
        h.append(frame.tau_hat + theta[layout.nf:])
    if not G:
        return None, None
    return np.vstack(G), np.concatenate(h)


def _step(H, g, G, h):
    """argmin ½ δᵀHδ + gᵀδ subject to G δ <= h (unconstrained solve first; the QP only when it is infeasible)."""
    try:
        d = -np.linalg.solve(H, g)
    except np.linalg.LinAlgError:
        return None
    if G is None or np.all(G @ d <= h + 1e-12 * (1 + np.abs(h))):
        return d
    return _solve_qp(H, g, G, h)


def project_feasible(frame, hyp, layout, theta):
    """θ moved into the feasible set (cone: F projected onto the cone's axis side; τ clipped at 0).

    A force outside the cone by no more than the step's own feasibility tolerance (FEASIBILITY_TOL, the
    rounding of a step that ends on the cone's surface) is feasible and kept as it is."""
    theta = np.array(theta, float)
    if hyp.plate == "contact" and layout.nf:
        C = frame.plate.cone_rows()
        if np.any(C @ theta[:3] > FEASIBILITY_TOL * (1.0 + np.abs(C) @ np.abs(theta[:3]))):
            n = np.asarray(frame.plate.normal)
            theta[:3] = max(float(theta[:3] @ n), 0.0) * n
    if layout.nt:
        theta[layout.nf:] = np.maximum(theta[layout.nf:], -frame.tau_hat)
    return theta


def fit_hypothesis(frame: FrameProblem, hyp: Hypothesis, theta0, x0, max_iterations: int, cold: bool,
         dc_dx=None) -> HypothesisFit:
    """MAP fit of one hypothesis from (θ0, x0) (``dc_dx``: the equilibrium Jacobian near x0, if known);
    returns a HypothesisFit with its Laplace evidence."""
    model, layout = frame.model, Layout(frame, hyp)
    theta = project_feasible(frame, hyp, layout, theta0)
    F, tau = layout.loads(frame, theta)
    x, ok = model.equilibrium(x0, F, tau, dc_dx)
    if not ok:
        x, ok = model.equilibrium(model.rest(F, tau), F, tau)
    if not ok:
        return _failed(frame, hyp, layout, theta, x, "the start is not an equilibrium the model reaches")
    iterations = 0
    sigma = None
    if cold and layout.nf:
        # far from the solution, fixed chord-length correspondences converge faster than closest points
        s_fixed = chord_arclength(frame.points, model.robot.length)
        ev, it, _ = _iterate(frame, hyp, layout, theta, x, 12, s_fixed, None, loose=True)
        theta, x = ev.theta, ev.x
        iterations += it
    if frame.noise is None:
        sigma = _sigma_iid(_evaluate(frame, hyp, layout, theta, x, False))
    ev, it, status = _iterate(frame, hyp, layout, theta, x, max_iterations, None, sigma)
    iterations += it
    if frame.noise is None:
        sigma = _sigma_iid(ev)
        ev = _evaluate(frame, hyp, layout, ev.theta, ev.x, True, sigma_iid=sigma)
    converged, message = status
    return _finish(frame, hyp, layout, ev, converged, message, iterations)


def _sigma_iid(ev: _Eval) -> float:
    """The iid point-noise scale (m) the residual implies: RMS of its normal components per row."""
    r = ev.rho[: ev.n_data] * ev.sigma_iid if np.isfinite(ev.sigma_iid) else ev.rho[: ev.n_data]
    return max(float(np.sqrt(np.mean(r**2))) if len(r) else _IID_FLOOR, _IID_FLOOR)


def _iterate(frame, hyp, layout, theta, x, max_iterations, fixed_s, sigma, loose=False):
    """Damped Gauss–Newton QP iterations; returns (the last linearised _Eval, iterations, (converged, message))."""
    model = frame.model
    ev = _evaluate(frame, hyp, layout, theta, x, True, fixed_s, sigma)
    if layout.p == 0:
        return ev, 0, (True, "converged")
    lam = 1e-6
    stalled = False
    for it in range(1, max_iterations + 1):
        H, g, D, G, h, d_gn = _local_model(frame, hyp, layout, ev)
        if not loose and _at_optimum(H, d_gn, ev, stalled):
            return ev, it - 1, (True, "converged")
        accepted = False
        for attempt in range(25):
            d = d_gn if attempt == 0 and lam <= 1e-6 else _step(H + lam * D, g, G, h)
            if d is None or not np.all(np.isfinite(d)):
                lam *= 10.0
                continue
            th_new = project_feasible(frame, hyp, layout, ev.theta + d)
            F_new, tau_new = layout.loads(frame, th_new)
            x_new, ok = model.equilibrium(ev.x - ev.S @ (th_new - ev.theta), F_new, tau_new, ev.dc_dx)
            if not ok:
                x_new, ok = model.equilibrium(ev.x, F_new, tau_new)
            if not ok:
                lam *= 10.0
                continue
            trial = _evaluate(frame, hyp, layout, th_new, x_new, False, fixed_s, sigma, W=ev.W)
            if np.isfinite(trial.phi) and trial.phi <= ev.phi * (1 + 1e-12) + 1e-14:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            # no damped step lowers the objective: a minimum if the undamped step is already negligible
            small = d_gn is not None and _step_small(H, d_gn, ev)
            return ev, it, ((True, "converged") if small or loose else
                            (False, f"no descent step found (damping {lam:.1e})"))
        lam = max(lam / 3.0, 1e-12)
        ev = _evaluate(frame, hyp, layout, th_new, x_new, True, fixed_s, sigma, match=trial.match)
        if sigma is not None:                  # no noise model: the scale follows the residual (IRLS)
            sigma = _sigma_iid(ev)
            ev = ev.rescaled(sigma)
        stalled = _step_small(ev.A.T @ ev.A, d, ev)
        if loose and it >= 3 and trial.phi > 0.98 * ev.phi:
            return ev, it, (True, "converged")
    if loose:
        return ev, max_iterations, (True, "converged")
    H, *_, d_gn = _local_model(frame, hyp, layout, ev)
    if _at_optimum(H, d_gn, ev, stalled):
        return ev, max_iterations, (True, "converged")
    return ev, max_iterations, (False, f"iteration limit {max_iterations} reached")


def _local_model(frame, hyp, layout, ev):
    """The Gauss–Newton model at ev: (H, g, the damping scale D, constraints G δ <= h, the undamped step or
    None)."""
    H = ev.A.T @ ev.A
    g = ev.A.T @ ev.rho
    D = np.diag(np.maximum(np.diag(H), 1e-12 * max(1.0, float(np.max(np.diag(H))))))
    G, h = _constraints(frame, hyp, layout, ev.theta)
    return H, g, D, G, h, _step(H + 1e-12 * D, g, G, h)


def _at_optimum(H, d_gn, ev, stalled: bool) -> bool:
    """Converged: the undamped (constrained) step d_gn from ev is below STEP_SIGMA of every parameter's std,
    so the local model's optimum is that close. A small damped step says little about that, but where the
    objective stops yielding to its local model (matches sliding, a kink at the rod's ends) a small step
    just taken (``stalled``) and an undamped step within STALL_SIGMA end the fit too."""
    return d_gn is not None and (_step_small(H, d_gn, ev) or (stalled and _step_small(H, d_gn, ev, STALL_SIGMA)))


def _step_small(H, d, ev, fraction: float = STEP_SIGMA) -> bool:
    """Whether every component of the step d is below ``fraction`` of its std under the Gauss–Newton H."""
    try:
        cov = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return False
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    floor = np.maximum(fraction * sd, 1e-12 * (1.0 + np.abs(ev.theta)))
    return bool(np.all(np.abs(d) <= floor))


def _failed(frame, hyp, layout, theta, x, message) -> HypothesisFit:
    F, tau = layout.loads(frame, theta)
    return HypothesisFit(hyp, F, np.full((3, 3), np.inf), tau, np.array(theta, float), np.array(x, float),
                         -np.inf, False, message, 0, np.inf, np.inf, 0)


def _finish(frame, hyp, layout, ev: _Eval, converged, message, iterations) -> HypothesisFit:
    """Laplace covariance and log evidence of a fitted hypothesis."""
    p = layout.p
    H = ev.A.T @ ev.A if p else np.zeros((0, 0))
    cov_theta = np.linalg.inv(H) if p else np.zeros((0, 0))
    cov_F = layout.dF @ cov_theta @ layout.dF.T if p else np.zeros((3, 3))
    log_prior = 0.0
    if layout.nf:
        log_prior += float(np.sum(np.log(np.diag(frame.prior_U))))
    if layout.nt:
        log_prior -= float(np.sum(np.log(frame.tau_std)))
    _, logdet_H = np.linalg.slogdet(H) if p else (1.0, 0.0)
    log_ev = -ev.phi - 0.5 * logdet_H + log_prior - 0.5 * ev.log_det_noise
    if hyp.plate == "contact":      # the normalising constant of the Gaussian plate factor
        log_ev -= 0.5 * math.log(2 * math.pi * frame.plate.position_std**2)
    chi2 = float(ev.rho[: ev.n_data] @ ev.rho[: ev.n_data])
    return HypothesisFit(hyp, ev.F.copy(), cov_F, ev.tau.copy(), ev.theta.copy(), ev.x.copy(), float(log_ev),
                         bool(converged), message, int(iterations), ev.rms, chi2, ev.n_data,
                         noise_std=ev.sigma_iid, tip=ev.P[-1].copy(), tip_grad=ev.tip_grad, dc_dx=ev.dc_dx,
                         dx_dload=None if ev.S_load is None else -ev.S_load)




def refinish(frame: FrameProblem, fit: HypothesisFit) -> HypothesisFit:
    """Recompute a fit's covariance and evidence under frame.noise (same θ, x; the stick point kept)."""
    if not np.isfinite(fit.log_evidence):
        return fit
    layout = Layout(frame, fit.hypothesis)
    ev = _evaluate(frame, fit.hypothesis, layout, fit.theta, fit.x, True)
    out = _finish(frame, fit.hypothesis, layout, ev, fit.converged, fit.message, fit.iterations)
    out.anchor, out.anchor_std = fit.anchor, fit.anchor_std
    return out



