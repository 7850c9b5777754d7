"""The statistical model of reconstructed centreline points, and its measurement from calibration residuals.

A monocular reconstruction errs differently in different directions: the image fixes where the rod is
*across* the line of sight to a fraction of a pixel, while its depth comes from a relative depth map aligned
on a few anchors, off by millimetres over whole stretches of the rod. At a point matched to the model curve
with unit tangent t we therefore split the error normal to the rod into

    d = the viewing ray from the camera centre, projected normal to t      ("depth" direction)
    l = t × d                                                             ("lateral", in the image)

and model each component along the arc length s as a Gaussian process with an exponential (Markov)
covariance plus white noise,

    k(s, s') = std² exp(−|s − s'| / corr) + white² δ(s, s'),

the two independent of each other. The errors need not be as large everywhere along the rod: an error of the
tensions or of the model grows from the clamped base to the tip, and the silhouette's ends (the clamp, the tip
cap) are located worse than its middle. So each component's correlated std may follow a measured *profile*
along the rod, ``std · m(s / length)`` with m piecewise linear in log at the fractions PROFILE_KNOTS of the rod's
length (the covariance is then ``m_i m_j std² exp(−|s_i − s_j| / corr) + white² δ_ij``, still a valid one);
a constant profile is the stationary model above.

Where the visible rod ends (points matched to an end of the model curve) the error along t counts as well,
with its own ``end_std``: it carries the uncertainty of where the silhouette ends, which is what makes the
axial force barely observable.

**Many points.** Under this model more points along the rod stop adding information once they are closer
together than the noise resolves: within a stretch much shorter than the correlation length the correlated
error is common to all its points, and only the white part averages down (as 1/√k for k points). So
:func:`average_points` replaces an observation of more than ``MAX_FIT_POINTS`` points by the first and last
points themselves (where the visible rod ends, which carry the along-rod rows) and the means of the interior
points in ``MAX_FIT_POINTS − 2`` equal stretches of chord length; a mean of k points keeps the correlated
error whole and its white variance divided by k (exact for white noise, conservative for the correlated
part). The estimator's cost then stays bounded (linear in the point count for the averaging itself), and
more than ``MAX_POINTS`` points are refused.

:func:`fit_point_noise` measures these parameters (maximum likelihood) from the residuals of frames whose
loads are known, so that the scale of the noise is measured, never assumed; the profile is kept only where it
explains those residuals better than a constant std by more than its extra parameters can (BIC).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import lapack

__all__ = ["PointNoise", "ResidualSample", "fit_point_noise", "fit_point_noise_forms", "whitening", "directions",
           "average_points", "MAX_FIT_POINTS", "MAX_POINTS", "PROFILE_KNOTS"]

_MIN_STD = 1e-6      # m: floor of every standard deviation (keeps the covariances invertible)
_WHITE_FLOOR = 0.02  # white std at least this fraction of the correlated std (conditioning)
MIN_END_SAMPLES = 3  # observed end residuals needed to measure end_std (else the point error stands in)
MAX_FIT_POINTS = 200      # more observed points than this are averaged in stretches (average_points)
MAX_POINTS = 100_000      # more than this are refused (no reconstruction of one rod holds as many)
#: fractions of the rod's length at which a std profile is given (its log is linear in between)
PROFILE_KNOTS = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0)


def _nonneg(name: str, v) -> float:
    v = float(v)
    if not np.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    return v


@dataclass(frozen=True)
class PointNoise:
    """Gaussian error model of observed centreline points (m): depth/lateral processes along s and end errors.

    ``lateral_*`` and ``depth_*`` are (correlated std (m), correlation length (m), white std (m)) of the error
    components across and along the line of sight; ``end_std`` (m) the error along the rod of the two end
    points; ``camera_B`` (3,) the camera centre in the base frame (None: no preferred direction, both normal
    components take the lateral parameters). ``lateral_profile`` / ``depth_profile`` (len(PROFILE_KNOTS),) are
    the correlated std's multipliers at those fractions of ``length`` (m) along the rod (None: constant).

    Example
    -------
    >>> noise = PointNoise.isotropic(0.5e-3)
    >>> noise.lateral_white, noise.end_std
    (0.0005, 0.0005)
    """

    lateral_std: float = 0.0
    lateral_corr: float = 0.0
    lateral_white: float = 1e-3
    depth_std: float = 0.0
    depth_corr: float = 0.0
    depth_white: float = 1e-3
    end_std: float = 1e-3
    camera_B: tuple | None = None
    lateral_profile: tuple | None = None
    depth_profile: tuple | None = None
    length: float | None = None

    def __post_init__(self):
        for name in ("lateral_std", "lateral_corr", "lateral_white", "depth_std", "depth_corr", "depth_white",
                     "end_std"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))
        for d in ("lateral", "depth"):
            if getattr(self, f"{d}_std") + getattr(self, f"{d}_white") <= 0:
                raise ValueError(f"{d}_std and {d}_white cannot both be 0 (a noise-free direction)")
        if self.end_std <= 0:
            raise ValueError("end_std must be > 0")
        if self.camera_B is not None:
            c = np.asarray(self.camera_B, dtype=float)
            if c.shape != (3,) or not np.all(np.isfinite(c)):
                raise ValueError(f"camera_B must be 3 finite numbers (m, base frame), got {self.camera_B!r}")
            object.__setattr__(self, "camera_B", tuple(float(v) for v in c))
        for name in ("lateral_profile", "depth_profile"):
            prof = getattr(self, name)
            if prof is None:
                continue
            m = np.asarray(prof, dtype=float)
            if m.shape != (len(PROFILE_KNOTS),) or not np.all(np.isfinite(m)) or np.any(m <= 0):
                raise ValueError(f"{name} must be {len(PROFILE_KNOTS)} positive numbers (std multipliers at "
                                 f"{PROFILE_KNOTS} of the length), got {prof!r}")
            object.__setattr__(self, name, tuple(float(v) for v in m))
        if self.profiled and not (self.length is not None and np.isfinite(self.length) and self.length > 0):
            raise ValueError(f"a std profile needs length > 0 (m: the rod length its fractions refer to), "
                             f"got {self.length!r}")
        if self.length is not None:
            object.__setattr__(self, "length", float(self.length))

    @classmethod
    def isotropic(cls, std: float) -> "PointNoise":
        """Independent errors of ``std`` (m) in every direction at every point (the classical assumption)."""
        std = _nonneg("std", std)
        return cls(lateral_white=std, depth_white=std, end_std=std)

    def scaled(self, factor: float) -> "PointNoise":
        """The same model with every standard deviation multiplied by ``factor`` (> 0)."""
        f = float(factor)
        if not (np.isfinite(f) and f > 0):
            raise ValueError(f"factor must be a positive number, got {factor!r}")
        return replace(self, **{k: getattr(self, k) * f for k in (
            "lateral_std", "lateral_white", "depth_std", "depth_white", "end_std")})

    def as_dict(self) -> dict:
        """JSON-friendly parameters (m)."""
        out = {k: getattr(self, k) for k in ("lateral_std", "lateral_corr", "lateral_white", "depth_std",
                                            "depth_corr", "depth_white", "end_std", "length")}
        out["camera_B"] = None if self.camera_B is None else list(self.camera_B)
        for k in ("lateral_profile", "depth_profile"):
            out[k] = None if getattr(self, k) is None else list(getattr(self, k))
        return out

    @property
    def profiled(self) -> bool:
        """True when either component's std follows a profile along the rod."""
        return self.lateral_profile is not None or self.depth_profile is not None

    def point_std(self, which: str, s) -> np.ndarray:
        """The correlated std (M,) m of the ``which`` component at arc lengths s (M,) m (its profile applied)."""
        s = np.asarray(s, float)
        return getattr(self, which + "_std") * _profile_at(getattr(self, which + "_profile"), s, self.length)

    def covariance(self, which: str, s: np.ndarray, counts: np.ndarray | None = None) -> np.ndarray:
        """Covariance (M, M) m² of the ``which`` ("lateral" or "depth") error component at arc lengths s (M,);
        ``counts`` (M,) the number of points each one averages (None: single points)."""
        s = np.asarray(s, float)
        std, corr, white = (getattr(self, f"{which}_{k}") for k in ("std", "corr", "white"))
        g = None if getattr(self, which + "_profile") is None else self.point_std(which, s)   # constant: std itself
        return _kernel_at(np.abs(s[:, None] - s[None, :]), std, corr, white, counts, g)


def _profile_at(profile, s: np.ndarray, length) -> np.ndarray:
    """Std multipliers (...,) of a profile (or ones) at arc lengths s (...,) m of a rod of ``length`` m."""
    if profile is None:
        return np.ones(np.shape(s))
    u = np.clip(np.asarray(s, float) / length, 0.0, 1.0)
    return np.exp(np.interp(u, PROFILE_KNOTS, np.log(profile)))


def _kernel_at(ds, std, corr, white, counts=None, g=None):
    """The covariance (..., M, M) of point errors at arc-length distances ds (..., M, M) (a batch of frames
    with the same point count, or one); ``g`` (..., M) the correlated std at each point (None: ``std``)."""
    white = max(white, _WHITE_FLOOR * std, _MIN_STD)
    M = ds.shape[-1]
    K = np.eye(M) * white**2 if counts is None else np.diag(white**2 / np.asarray(counts, float))
    if std > 0:
        shape = np.exp(-ds / corr) if corr > 0 else np.eye(M)
        K = K + (std**2 * shape if g is None else g[..., :, None] * g[..., None, :] * shape)
    return K


def average_points(points: np.ndarray, limit: int = MAX_FIT_POINTS) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (m, 3) m, counts (m,) or None): ordered points (M, 3) m reduced to at most ``limit`` for the fit.

    Up to ``limit`` points come back unchanged (counts None). Beyond, the first and last points stay as they
    are and the interior ones are averaged in ``limit − 2`` equal stretches of their chord length (measured
    along every ⌈M / limit⌉-th point, so that point noise does not inflate it; empty stretches dropped);
    ``counts`` says how many points each returned one averages. Cost O(M). See the module docstring for why
    this loses nothing the noise model can use.
    """
    pts = np.asarray(points, float)
    M = len(pts)
    if M <= limit:
        return pts, None
    step = -(-M // limit)
    idx = np.unique(np.append(np.arange(0, M, step), M - 1))
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts[idx], axis=0), axis=1))])
    s = np.interp(np.arange(1, M - 1), idx, chord)
    n_bins = limit - 2
    span = max(float(chord[-1]), 1e-300)
    b = np.minimum((s / span * n_bins).astype(np.int64), n_bins - 1)
    counts = np.bincount(b, minlength=n_bins)
    sums = np.stack([np.bincount(b, weights=pts[1:-1, k], minlength=n_bins) for k in range(3)], axis=1)
    keep = counts > 0
    means = sums[keep] / counts[keep, None]
    return (np.vstack([pts[:1], means, pts[-1:]]),
            np.concatenate([[1], counts[keep], [1]]).astype(float))


def directions(points: np.ndarray, tangents: np.ndarray, camera_B) -> tuple[np.ndarray, np.ndarray]:
    """Unit depth and lateral directions (M, 3) normal to unit tangents (M, 3) at points (M, 3) m in B.

    Without a camera (``camera_B`` None) the depth direction is any unit normal (the model is isotropic then).
    """
    t = tangents
    if camera_B is None:
        ref = np.where(np.abs(t[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    else:
        ref = points - np.asarray(camera_B, float)
    d = ref - np.sum(ref * t, axis=1, keepdims=True) * t
    n = np.linalg.norm(d, axis=1, keepdims=True)
    bad = n[:, 0] < 1e-12                          # a ray along the tangent: any normal will do
    if np.any(bad):
        alt = np.cross(t[bad], np.where(np.abs(t[bad, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        d[bad], n[bad] = alt, np.linalg.norm(alt, axis=1, keepdims=True)
    d = d / n
    return d, _cross(t, d)


def _cross(a, b):
    """Row-wise cross product of (M, 3) arrays (np.cross's generality costs more than the product here)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


@dataclass
class Whitening:
    """Linear maps turning residual components into independent unit-variance ones (see :func:`whitening`).

    ``rows(e, J)`` maps point residuals e (M, 3) m and their Jacobians J (M, 3, p) to (ρ (r,), A (r, p))
    with ρ ~ N(0, I) under the model; ``log_det`` is log det of the covariance (m², for evidences).
    """

    depth: np.ndarray          # (M, 3) unit depth directions
    lateral: np.ndarray        # (M, 3) unit lateral directions
    tangent: np.ndarray        # (M, 3) unit tangents
    Ld: np.ndarray             # (M, M) inverse Cholesky factor of the depth covariance
    Ll: np.ndarray             # (M, M) same, lateral
    end: np.ndarray            # (E,) indices of the points matched to a curve end
    end_std: float
    log_det: float

    def rows(self, e: np.ndarray, J: np.ndarray | None = None):
        """Whitened residual (r,) of point residuals e (M, 3) m and, with J (M, 3, p), its Jacobian (r, p)."""
        rd = np.einsum("ij,ij->i", e, self.depth)
        rl = np.einsum("ij,ij->i", e, self.lateral)
        rt = np.einsum("ij,ij->i", e[self.end], self.tangent[self.end]) / self.end_std
        rho = np.concatenate([self.Ld @ rd, self.Ll @ rl, rt])
        if J is None:
            return rho, None
        Jd = np.einsum("ijp,ij->ip", J, self.depth)
        Jl = np.einsum("ijp,ij->ip", J, self.lateral)
        Jt = np.einsum("ijp,ij->ip", J[self.end], self.tangent[self.end]) / self.end_std
        return rho, np.vstack([self.Ld @ Jd, self.Ll @ Jl, Jt])


def whitening(noise: PointNoise, s: np.ndarray, points: np.ndarray, tangents: np.ndarray,
              end: np.ndarray, counts: np.ndarray | None = None) -> Whitening:
    """The whitening of residuals at matched arc lengths s (M,) m, points (M, 3) m, unit tangents (M, 3) of
    the model curve; ``end`` (M,) bool marks points matched to an end of the curve (their along-rod error counts);
    ``counts`` (M,) how many observed points each one averages (:func:`average_points`; None: single points)."""
    d, l = directions(points, tangents, noise.camera_B)
    log_det = 0.0
    inv = {}
    M = len(s)
    for which in ("depth", "lateral"):
        std, white = getattr(noise, f"{which}_std"), getattr(noise, f"{which}_white")
        if std == 0.0:                     # independent errors: a diagonal covariance
            w = max(white, _MIN_STD)
            if counts is None:
                inv[which] = np.eye(M) / w
                log_det += 2.0 * M * np.log(w)
            else:
                inv[which] = np.diag(np.sqrt(counts) / w)
                log_det += float(np.sum(2.0 * np.log(w) - np.log(counts)))
            continue
        C = np.linalg.cholesky(noise.covariance(which, s, counts))
        Ci, info = lapack.dtrtri(C, lower=1)     # the triangular inverse, LAPACK directly (µs for 30 x 30)
        inv[which] = Ci if info == 0 else np.linalg.inv(C)
        log_det += 2.0 * float(np.sum(np.log(np.diag(C))))
    idx = np.flatnonzero(end)
    log_det += 2.0 * len(idx) * np.log(noise.end_std)
    return Whitening(d, l, tangents, inv["depth"], inv["lateral"], idx, noise.end_std, log_det)


@dataclass
class ResidualSample:
    """One frame's residuals for :func:`fit_point_noise`: arc lengths s (M,) m, depth and lateral components
    (M,) m, and the along-rod components (E,) m of its end-matched points."""

    s: np.ndarray
    depth: np.ndarray
    lateral: np.ndarray
    along_end: np.ndarray


class _Likelihood:
    """The negative log-likelihood of one direction's residuals of many frames, the frames batched by their point
    count (their distance matrices computed once). Called with log (std, corr, white), the stationary model; or
    with log (m_1 … m_K, corr, white), the correlated std m_k at the PROFILE_KNOTS fractions of ``length``."""

    def __init__(self, samples: list, which: str, length: float | None = None):
        groups = {}
        for smp in samples:
            groups.setdefault(len(smp.s), []).append(smp)
        self.length = length
        self.groups = []
        for smps in groups.values():
            S = np.stack([np.asarray(x.s, float) for x in smps])
            R = np.stack([np.asarray(getattr(x, which), float) for x in smps])
            self.groups.append((np.abs(S[:, :, None] - S[:, None, :]), R[:, :, None], S))

    def __call__(self, params) -> float:
        params = np.asarray(params, float)
        corr, white = np.exp(params[-2:])
        if len(params) == 3:
            std, profile = float(np.exp(params[0])), None
        else:
            m = np.exp(params[:-2])
            std = float(np.exp(np.mean(params[:-2])))      # the geometric mean: the profile's typical std
            profile = m / std
        total = 0.0
        for ds, R, S in self.groups:
            g = None if profile is None else std * _profile_at(profile, S, self.length)
            try:
                C = np.linalg.cholesky(_kernel_at(ds, std, corr, white, g=g))
            except np.linalg.LinAlgError:
                return np.inf
            z = np.linalg.solve(C, R)
            total += 0.5 * float(np.sum(z * z)) + float(np.sum(np.log(np.diagonal(C, axis1=1, axis2=2))))
        return total


#: frames of known load needed before a std profile along the rod is fitted at all
MIN_PROFILE_SAMPLES = 8


def fit_point_noise(samples: list, camera_B=None, min_std: float = 2e-5, length: float | None = None,
                    profile: bool = True) -> PointNoise:
    """Maximum-likelihood PointNoise from residual samples of frames with known loads (list of ResidualSample).

    Each direction's (std, corr, white) maximises the Gaussian-process likelihood of all frames together;
    ``end_std`` is the RMS of the end points' along-rod residuals (with fewer than MIN_END_SAMPLES of them, at
    least the larger direction's total point std). Standard deviations are floored at ``min_std`` (m). With
    ``profile`` and at least MIN_PROFILE_SAMPLES frames, each direction's correlated std may also vary along
    the rod (``length`` m, the rod's length the profile's fractions refer to; None: the longest arc length
    among the samples): the profile is kept where it lowers the negative log-likelihood by more than BIC's
    price of its extra parameters. Raises ValueError with fewer than 2 samples.

    Example
    -------
    >>> rng = np.random.default_rng(0)
    >>> s = np.linspace(0, 0.15, 30)
    >>> smp = [ResidualSample(s, rng.normal(0, 2e-3, 30), rng.normal(0, 3e-4, 30), rng.normal(0, 1e-3, 2))
    ...        for _ in range(40)]
    >>> noise = fit_point_noise(smp)
    >>> bool(1.5e-3 < np.hypot(noise.depth_std, noise.depth_white) < 2.5e-3), noise.depth_profile
    (True, None)
    """
    constant, profiled = fit_point_noise_forms(samples, camera_B, min_std, length, profile)
    return constant if profiled is None else profiled


def fit_point_noise_forms(samples: list, camera_B=None, min_std: float = 2e-5, length: float | None = None,
                          profile: bool = True) -> tuple[PointNoise, PointNoise | None]:
    """(The maximum-likelihood PointNoise with a constant std along the rod, the one with a std profile or None
    where BIC keeps none) from residual samples of frames with known loads; see :func:`fit_point_noise`."""
    from scipy.optimize import minimize

    samples = [smp for smp in samples if len(smp.s) >= 2]
    if len(samples) < 2:
        raise ValueError("fit_point_noise needs residuals of at least 2 frames")
    if profile:
        length = float(max(float(np.max(smp.s)) for smp in samples) if length is None else length)
        if not (np.isfinite(length) and length > 0):
            raise ValueError(f"length must be a positive number of metres, got {length!r}")
    flat, shaped = {}, {}
    span = max(float(np.median([np.ptp(smp.s) for smp in samples])), 1e-3)
    for which in ("depth", "lateral"):
        r = np.concatenate([getattr(smp, which) for smp in samples])
        rms = max(float(np.sqrt(np.mean(r**2))), min_std)
        best, likelihood = None, _Likelihood(samples, which, length)
        for c0 in (0.05, 0.3, 1.0):            # several correlation lengths (fractions of the visible span)
            x0 = np.log([0.9 * rms, c0 * span, 0.3 * rms])
            res = minimize(likelihood, x0, method="Nelder-Mead",
                           options={"xatol": 1e-3, "fatol": 1e-3, "maxiter": 400})
            if best is None or res.fun < best.fun:
                best = res
        std, corr, white = np.exp(best.x)
        flat[which] = (std, corr, white, None)
        fit = _fit_profile(likelihood, best, len(samples), r.size) if profile and std > min_std else None
        shaped[which] = flat[which] if fit is None else fit
    along = np.concatenate([smp.along_end for smp in samples])

    def noise_of(parts: dict) -> PointNoise:
        (ls, lc, lw, lp), (ds, dc, dw, dp) = (
            (max(std, min_std), float(np.clip(corr, 1e-4, 10 * span)), max(white, min_std), prof)
            for std, corr, white, prof in (parts["lateral"], parts["depth"]))
        # too few observed ends to measure their error: the larger point error stands in (never a white-noise
        # floor, which would pin a later frame's observed tip to microns)
        stand_in = max(float(np.hypot(ls, lw)), float(np.hypot(ds, dw)))
        rms = float(np.sqrt(np.mean(along**2))) if along.size else 0.0
        end_std = max(rms if along.size >= MIN_END_SAMPLES else max(rms, stand_in), min_std)
        return PointNoise(lateral_std=ls, lateral_corr=lc, lateral_white=lw, depth_std=ds, depth_corr=dc,
                          depth_white=dw, end_std=end_std, camera_B=camera_B, lateral_profile=lp,
                          depth_profile=dp, length=length if lp is not None or dp is not None else None)

    constant = noise_of(flat)
    return constant, (noise_of(shaped) if any(v[3] is not None for v in shaped.values()) else None)


def _fit_profile(likelihood: _Likelihood, flat, n_frames: int, n_values: int):
    """(std, corr, white, profile) maximising ``likelihood`` with the correlated std free at each of
    PROFILE_KNOTS, or None: fewer than MIN_PROFILE_SAMPLES frames, or a profile that does not lower the negative
    log-likelihood below the constant std's (``flat``, its scipy result) by BIC's price of its k − 1 extra
    parameters over ``n_values`` residuals."""
    from scipy.optimize import minimize

    if n_frames < MIN_PROFILE_SAMPLES:
        return None
    k = len(PROFILE_KNOTS)
    x0 = np.concatenate([np.full(k, flat.x[0]), flat.x[1:]])
    bounds = [(flat.x[0] - 5.0, flat.x[0] + 5.0)] * k + [(None, None)] * 2     # multipliers within e^±5 of the std
    res = minimize(likelihood, x0, method="L-BFGS-B", bounds=bounds)
    if not (np.isfinite(res.fun) and res.fun < flat.fun - 0.5 * (k - 1) * np.log(n_values)):
        return None
    std = float(np.exp(np.mean(res.x[:k])))
    corr, white = np.exp(res.x[k:])
    return std, float(corr), float(white), tuple(np.exp(res.x[:k]) / std)
