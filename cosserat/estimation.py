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
- **Solver**: reduced-space Gauss–Newton with Levenberg–Marquardt damping; every step a small QP (CasADi's
  ``conic`` with DAQP) when a constraint could be active; every iterate is an equilibrium of the model.
- **Uncertainty**: the Laplace covariance (inverse Gauss–Newton Hessian of the negative log posterior) at
  the optimum, and the mixture over hypotheses.

Fits start from the previous frame's solution of the same hypothesis (``warm_start``) and fall back to a
cold start (the rest shape under the tensions, with a first phase at fixed chord-length correspondences).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Protocol

import numpy as np
from scipy.special import log_ndtr

from .contact import Plate
from .matching import chord_arclength, closest_points, matched_jacobian, points_at
from .noise import MAX_POINTS, PointNoise, average_points, whitening
from .solution import ForceEstimate, Shape
from .validation import as_flag

__all__ = ["ForcePrior", "TensionPrior", "ModelSide", "Hypothesis", "estimate", "check_points_informative"]

MIN_DISTINCT_POINTS = 4        # fewer distinct observed points cannot determine a force
MIN_EXTENT_FRACTION = 0.15     # observed points spanning less than this fraction of L do not either
MAX_RESIDUAL_FRACTION = 0.02   # without a noise model: an RMS misfit above 2 % of L is points the model cannot explain
MAX_CHI2_PER_ROW = 9.0         # with one: a whitened misfit above 3 sigma RMS is
STEP_SIGMA = 0.05              # converged: the undamped step from the iterate is below 5 % of every std,
STALL_SIGMA = 0.2              # or below 20 % of it when the step just taken (damped) was below 5 %
RETRY_CHI2 = 4.0               # a warm fit whose chi² per row exceeds 4x the last frame's (+1) is redone cold
_IID_FLOOR = 1e-12             # m: floor of the residual-estimated iid noise scale


# --- priors ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ForcePrior:
    """Gaussian prior on the tip force: mean (3,) N and covariance (3, 3) N² in B.

    :meth:`for_robot` is the documented default: isotropic with std 3 EI / L², the lateral tip force that
    would deflect the straight rod by its own length in linear theory (about 1 N for the default robot).

    Example
    -------
    >>> from cosserat import TendonRobot
    >>> round(float(ForcePrior.for_robot(TendonRobot()).std[0]), 3)
    1.047
    """

    mean: tuple = (0.0, 0.0, 0.0)
    covariance: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    def __post_init__(self):
        m = np.asarray(self.mean, float)
        C = np.asarray(self.covariance, float)
        if m.shape != (3,) or not np.all(np.isfinite(m)):
            raise ValueError(f"prior mean must be 3 finite numbers (N), got {self.mean!r}")
        if C.shape != (3, 3) or not np.all(np.isfinite(C)) or not np.allclose(C, C.T, atol=1e-12 * np.abs(C).max()):
            raise ValueError("prior covariance must be a finite symmetric (3, 3) matrix (N²)")
        if np.min(np.linalg.eigvalsh(C)) <= 0:
            raise ValueError("prior covariance must be positive definite")
        object.__setattr__(self, "mean", tuple(m.tolist()))
        object.__setattr__(self, "covariance", tuple(map(tuple, C.tolist())))

    @classmethod
    def isotropic(cls, std: float, mean=(0.0, 0.0, 0.0)) -> "ForcePrior":
        """Independent components of standard deviation ``std`` (N) around ``mean`` (3,) N."""
        std = float(std)
        if not (np.isfinite(std) and std > 0):
            raise ValueError(f"prior std must be a positive number of newtons, got {std!r}")
        return cls(tuple(mean), tuple(map(tuple, (std**2 * np.eye(3)).tolist())))

    @classmethod
    def for_robot(cls, robot) -> "ForcePrior":
        """The default prior of a TendonRobot: isotropic, std 3 EI / L² (N)."""
        return cls.isotropic(3.0 * robot.EI / robot.length**2)

    @property
    def std(self) -> np.ndarray:
        """Per-axis standard deviation (3,) N."""
        return np.sqrt(np.diag(np.asarray(self.covariance)))


@dataclass(frozen=True)
class TensionPrior:
    """Error of the tensions handed to the estimator: std_i = absolute + relative τ_i (N), independent per tendon.

    Example
    -------
    >>> TensionPrior(0.05, 0.1).std(np.array([0.0, 2.0])).round(3).tolist()
    [0.05, 0.25]
    """

    absolute: float = 0.05
    relative: float = 0.05

    def __post_init__(self):
        for name in ("absolute", "relative"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"tension prior {name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, v)
        if self.absolute <= 0 and self.relative <= 0:
            raise ValueError("tension prior needs absolute > 0 or relative > 0")

    def std(self, tensions: np.ndarray) -> np.ndarray:
        """Standard deviations (n,) N of tensions (n,) N (floored at 1e-6 N)."""
        return np.maximum(self.absolute + self.relative * np.abs(np.asarray(tensions, float)), 1e-6)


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

    @property
    def name(self) -> str:
        return self.hypothesis.name


# --- the per-frame problem ---------------------------------------------------------------------------
@dataclass
class _Frame:
    model: ModelSide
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

    def __post_init__(self):
        self.noise_given = self.noise is not None
        P = np.linalg.inv(np.asarray(self.prior.covariance))
        self.prior_U = np.linalg.cholesky(P).T           # precision = Uᵀ U
        if self.tension_prior is not None:
            self.tau_std = self.tension_prior.std(self.tau_hat)


class _Layout:
    """θ of one hypothesis: [F (3) if force_free] + [δτ (n) if a tension prior]; the selections of F and τ."""

    def __init__(self, frame: _Frame, hyp: Hypothesis):
        n = len(frame.tau_hat)
        self.nf = 3 if hyp.force_free else 0
        self.nt = n if frame.tension_prior is not None else 0
        self.p = self.nf + self.nt
        self.dF = np.zeros((3, self.p))
        self.dF[:, :self.nf] = np.eye(3)[:, :self.nf] if self.nf else 0.0
        self.dT = np.zeros((n, self.p))
        if self.nt:
            self.dT[:, self.nf:] = np.eye(n)

    def loads(self, frame: _Frame, theta):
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


def _reduced(lin, layout: _Layout, ni: int):
    """(P, dP/dθ, T, dT/dθ (K, 3, p), S (ni, p), d tip/d(F, τ) (3, 3 + n), S (ni, 3 + n)) along the
    equilibrium manifold."""
    cols = np.vstack([layout.dF, layout.dT])
    S, dP, dT = _manifold(lin, ni)
    return lin[2], dP @ cols, lin[4], dT @ cols, S @ cols, dP[-1], S


def _plate_rows(frame: _Frame, hyp: Hypothesis, P, dP):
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


def _match_last_to_tip(match, s_nodes, P, T) -> None:
    """Match the last observed point to the model's tip node (point to point), in place."""
    match.s[-1] = s_nodes[-1]
    match.points[-1] = P[-1]
    match.tangents[-1] = T[-1] / np.linalg.norm(T[-1])
    match.segment[-1] = len(s_nodes) - 2
    match.weights[-1] = (0.0, 0.0, 1.0, 0.0)
    match.interior[-1] = False


def _evaluate(frame: _Frame, hyp: Hypothesis, layout: _Layout, theta, x, want_jac: bool, fixed_s=None,
              sigma_iid=None, W=None, match=None) -> _Eval:
    """Stack the whitened data, prior and plate residuals at (θ, x) (x already an equilibrium).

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
    rho = np.concatenate(rows)
    A = np.vstack(jacs) if want_jac else None
    return _Eval(theta=np.array(theta, float), x=np.array(x, float), F=F, tau=tau, rho=rho, A=A,
                 n_data=len(rho_d), rms=rms, log_det_noise=W.log_det, P=P, dP=dP, sigma_iid=sig, S=S, W=W,
                 tip_grad=tip_grad, dc_dx=dc_dx, S_load=S_load, match=match)


def matched_residuals(model: ModelSide, x, force, tensions, points):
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
    tol = 1e-8 * (1.0 + np.abs(h))
    ok = (np.max(np.abs(H @ d + g + G.T @ lam)) <= 1e-8 * scale and np.all(lam >= -1e-10 * scale)
          and np.all(slack >= -tol) and np.all(np.abs(lam * slack) <= 1e-8 * scale * (1.0 + np.abs(h))))
    return d if ok else None


def _constraints(frame: _Frame, hyp: Hypothesis, layout: _Layout, theta):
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


def _project_feasible(frame, hyp, layout, theta):
    """θ moved into the feasible set (cone: F projected onto the cone's axis side; τ clipped at 0)."""
    theta = np.array(theta, float)
    if hyp.plate == "contact" and layout.nf:
        C = frame.plate.cone_rows()
        if np.any(C @ theta[:3] > 0):
            n = np.asarray(frame.plate.normal)
            theta[:3] = max(float(theta[:3] @ n), 0.0) * n
    if layout.nt:
        theta[layout.nf:] = np.maximum(theta[layout.nf:], -frame.tau_hat)
    return theta


def _fit(frame: _Frame, hyp: Hypothesis, theta0, x0, max_iterations: int, cold: bool,
         dc_dx=None) -> HypothesisFit:
    """MAP fit of one hypothesis from (θ0, x0) (``dc_dx``: the equilibrium Jacobian near x0, if known);
    returns a HypothesisFit with its Laplace evidence."""
    model, layout = frame.model, _Layout(frame, hyp)
    theta = _project_feasible(frame, hyp, layout, theta0)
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
            th_new = _project_feasible(frame, hyp, layout, ev.theta + d)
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


# --- prior normalisers of the plate terms -------------------------------------------------------------
@lru_cache(maxsize=64)
def _log_cone_mass(prior: ForcePrior, plate: Plate, samples: int = 20000) -> float:
    """log P(F in the friction cone) under the force prior (Monte Carlo, seeded: a constant of the pair)."""
    rng = np.random.default_rng(12345)
    L = np.linalg.cholesky(np.asarray(prior.covariance))
    F = np.asarray(prior.mean) + rng.standard_normal((samples, 3)) @ L.T
    inside = np.all(F @ plate.cone_rows().T <= 0, axis=1).mean()
    return float(np.log(max(inside, 1.0 / samples)))


def _plate_normalisers(frame: _Frame, free: HypothesisFit) -> dict:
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


def _start(frame: _Frame, hyp: Hypothesis, warm: HypothesisFit | None, warm_shape):
    """(θ0, x0, cold, dc/dx near x0 or None) for a hypothesis: the previous frame's solution of the same kind
    (x moved to first order by the change of the loads), else the rest state."""
    layout = _Layout(frame, hyp)
    theta0 = np.zeros(layout.p)
    model = frame.model
    if warm is not None and warm.x.shape == (model.n_internal,):
        F, tau = warm.force, warm.tensions
        if layout.nf:
            theta0[:3] = F
        if layout.nt and len(tau) == len(frame.tau_hat):
            theta0[layout.nf:] = tau - frame.tau_hat
        x0 = warm.x.copy()
        F0, tau0 = layout.loads(frame, _project_feasible(frame, hyp, layout, theta0))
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


def estimate(model: ModelSide, tensions, points, *, warm_start=None, noise: PointNoise | None = None,
             prior: ForcePrior | None = None, tension_prior: TensionPrior | None = None,
             plate: Plate | None = None, contact_probability: float = 0.5, tip_observed: bool = False,
             max_iterations: int = 40) -> ForceEstimate:
    """MAP tip force (3,) N of ``model`` under tensions (n,) N matching ordered points (M, 3) m in B.

    See the module docstring for the statistical model. Returns a ForceEstimate: the posterior mean and
    covariance (a mixture over the contact hypotheses when a plate is given), ``converged`` and ``message``,
    ``contact_probability`` and the fitted ``hypotheses`` (each reusable as the next frame's warm start).
    """
    tau_hat = np.asarray(tensions, float)
    pts = np.asarray(points, float)
    robot = model.robot
    prior = ForcePrior.for_robot(robot) if prior is None else prior
    if not isinstance(prior, ForcePrior):
        raise ValueError(f"prior must be a ForcePrior, got {type(prior).__name__}")
    if tension_prior is not None and not isinstance(tension_prior, TensionPrior):
        raise ValueError(f"tension_prior must be a TensionPrior, got {type(tension_prior).__name__}")
    if noise is not None and not isinstance(noise, PointNoise):
        raise ValueError(f"noise must be a PointNoise, got {type(noise).__name__}")
    if plate is not None and not isinstance(plate, Plate):
        raise ValueError(f"plate must be a cosserat.Plate, got {type(plate).__name__}")
    pc = float(contact_probability)
    if not (0.0 < pc < 1.0):
        raise ValueError(f"contact_probability must lie strictly between 0 and 1, got {contact_probability!r}")
    if isinstance(max_iterations, bool) or int(max_iterations) != max_iterations or not 1 <= max_iterations <= 10000:
        raise ValueError(f"max_iterations must be an integer in [1, 10000], got {max_iterations!r}")
    if len(pts) > MAX_POINTS:
        raise ValueError(f"points: {len(pts)} observed points exceed the limit of {MAX_POINTS} (more than the "
                         f"noise model can resolve along one rod; pass fewer, e.g. every k-th)")
    fit_pts, counts = average_points(pts)
    frame = _Frame(model, fit_pts, tau_hat, noise, prior, tension_prior, plate, as_flag("tip_observed", tip_observed),
                   counts=counts, observed=pts)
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
        fit = _fit(frame, hyp, theta0, x0, int(max_iterations), cold, dc_dx)
        prev = warm.get(hyp.name)
        if not cold and (not fit.converged or (prev is not None and prev.rows and fit.rows and
                                               fit.chi2 / fit.rows > RETRY_CHI2 * prev.chi2 / prev.rows + 1.0)):
            theta0, x0, _, _ = _start(frame, hyp, None, None)
            again = _fit(frame, hyp, theta0, x0, int(max_iterations), True)
            if again.converged and (not fit.converged or -again.log_evidence < -fit.log_evidence):
                fit = again
        fits.append(fit)
    if frame.noise is None and len(fits) > 1:
        # one noise scale for all hypotheses (their evidences must describe the same data the same way)
        sig = min(f.noise_std for f in fits if np.isfinite(f.noise_std)) if any(
            np.isfinite(f.noise_std) for f in fits) else 1e-3
        frame.noise = PointNoise.isotropic(sig)
        fits = [_refinish(frame, f) for f in fits]
    return _combine(frame, fits, pc)


def _uninformed(frame: _Frame, reason: str) -> ForceEstimate:
    """Points that cannot determine a force: the prior, not converged, with the reason."""
    model = frame.model
    F0 = np.asarray(frame.prior.mean)
    x, ok = model.equilibrium(model.rest(F0, frame.tau_hat), F0, frame.tau_hat)
    shape = model.shape(x, F0, frame.tau_hat, ok, reason, 0)
    return ForceEstimate(force=F0.copy(), converged=False, residual=float("nan"), shape=shape,
                         covariance=np.asarray(frame.prior.covariance, float), message=reason,
                         n_points=len(frame.observed), tensions=frame.tau_hat.copy())


def _refinish(frame: _Frame, fit: HypothesisFit) -> HypothesisFit:
    """Recompute a fit's covariance and evidence under frame.noise (same θ, x)."""
    if not np.isfinite(fit.log_evidence):
        return fit
    layout = _Layout(frame, fit.hypothesis)
    ev = _evaluate(frame, fit.hypothesis, layout, fit.theta, fit.x, True)
    return _finish(frame, fit.hypothesis, layout, ev, fit.converged, fit.message, fit.iterations)


def _unexplained(frame: _Frame, fit: HypothesisFit) -> str:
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


def _observed_rms(frame: _Frame, x, force, tensions, chunk: int = 2000) -> float:
    """RMS distance (m) of all observed points (before averaging) to the model curve at x, in bounded memory."""
    _, P, T = frame.model.evaluate(x, force, tensions)
    total = 0.0
    for i in range(0, len(frame.observed), chunk):
        pts = frame.observed[i:i + chunk]
        total += float(np.sum((pts - closest_points(frame.model.s_nodes, P, T, pts).points) ** 2))
    return math.sqrt(total / len(frame.observed))


def _combine(frame: _Frame, fits: list, pc: float) -> ForceEstimate:
    """The posterior mixture of the fitted hypotheses -> ForceEstimate."""
    model = frame.model
    log_w = np.array([f.log_evidence for f in fits], float)
    if frame.plate is not None:
        norm = _plate_normalisers(frame, next((f for f in fits if f.name == "free" and f.converged), None))
        for k, f in enumerate(fits):
            log_w[k] += (math.log(pc) if f.name == "contact" else math.log(1 - pc)) - norm[f.name]
    ok = [f.converged for f in fits]
    if all(ok):
        w = np.exp(log_w - np.max(log_w))
        w /= w.sum()
    else:
        w = np.array([1.0 if f.converged else 0.0 for f in fits])
        w = w / w.sum() if w.sum() > 0 else np.full(len(fits), 1.0 / len(fits))
    mean = sum(wk * f.force for wk, f in zip(w, fits))
    cov = sum(wk * (f.covariance + np.outer(f.force - mean, f.force - mean)) for wk, f in zip(w, fits))
    best = fits[int(np.argmax(w))]
    layout = _Layout(frame, best.hypothesis)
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
        p_contact = float(sum(wk for wk, f in zip(w, fits) if f.name == "contact"))
    return ForceEstimate(force=np.asarray(mean, float), converged=bool(converged), residual=residual,
                         shape=shape, covariance=np.asarray(cov, float), message=message,
                         iterations=int(sum(f.iterations for f in fits)), n_points=len(frame.observed),
                         contact_probability=p_contact, hypotheses=tuple(fits), tensions=best.tensions.copy())
