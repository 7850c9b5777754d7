"""The point-noise std profile along the rod: its covariance, its validation and its maximum-likelihood fit."""
import numpy as np
import pytest

from cosserat.noise import PROFILE_KNOTS, PointNoise, ResidualSample, fit_point_noise, whitening

LENGTH = 0.15
S = np.linspace(0.0, LENGTH, 30)
#: an error small in the middle of the rod, three times larger at the clamp and four times at the tip
PROFILE = (3.0, 1.0, 0.5, 0.5, 1.5, 4.0)


def _truth(**kw) -> PointNoise:
    base = dict(lateral_std=2e-4, lateral_corr=0.03, lateral_white=3e-5, depth_std=4e-4, depth_corr=0.05,
                depth_white=3e-5, end_std=5e-4, lateral_profile=PROFILE, depth_profile=PROFILE, length=LENGTH)
    return PointNoise(**(base | kw))


def _samples(noise: PointNoise, n: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    return [ResidualSample(S, rng.multivariate_normal(np.zeros(len(S)), noise.covariance("depth", S)),
                           rng.multivariate_normal(np.zeros(len(S)), noise.covariance("lateral", S)),
                           rng.normal(0.0, noise.end_std, 2)) for _ in range(n)]


def test_profiled_covariance_is_the_stationary_one_scaled_point_by_point():
    prof = _truth()
    flat = _truth(lateral_profile=None, depth_profile=None, length=None, depth_white=0.0, lateral_white=0.0)
    g = prof.point_std("depth", S) / prof.depth_std
    white = max(prof.depth_white, 0.02 * prof.depth_std, 1e-6)
    expected = g[:, None] * g[None, :] * (flat.covariance("depth", S) - np.eye(len(S)) * max(
        0.02 * flat.depth_std, 1e-6) ** 2) + np.eye(len(S)) * white**2
    assert np.allclose(prof.covariance("depth", S), expected, rtol=1e-12, atol=0.0)
    # the profile's values at its knots, linear in log between them
    knots = np.array(PROFILE_KNOTS) * LENGTH
    assert np.allclose(prof.point_std("lateral", knots), prof.lateral_std * np.array(PROFILE))
    mid = 0.5 * (PROFILE_KNOTS[0] + PROFILE_KNOTS[1]) * LENGTH
    assert prof.point_std("lateral", [mid])[0] == pytest.approx(prof.lateral_std * np.sqrt(PROFILE[0] * PROFILE[1]))


def test_whitening_under_a_profile_gives_unit_variance_rows():
    noise = _truth()
    rng = np.random.default_rng(3)
    tangents = np.tile([0.0, 0.0, 1.0], (len(S), 1))
    points = np.stack([np.zeros_like(S), np.zeros_like(S), S], axis=1)
    end = np.zeros(len(S), bool)
    W = whitening(noise, S, points, tangents, end)
    rows = []
    for _ in range(400):
        e = (rng.multivariate_normal(np.zeros(len(S)), noise.covariance("depth", S))[:, None] * W.depth
             + rng.multivariate_normal(np.zeros(len(S)), noise.covariance("lateral", S))[:, None] * W.lateral)
        rows.append(W.rows(e)[0])
    rows = np.array(rows)
    assert np.std(rows) == pytest.approx(1.0, abs=0.03)
    # the whitened rows of the ends and of the middle alike: no point is over- or under-weighted
    per_point = np.std(rows[:, : len(S)], axis=0)
    assert np.all(np.abs(per_point - 1.0) < 0.2)


def test_fit_point_noise_recovers_a_profile_and_keeps_none_for_a_constant_std():
    truth = _truth()
    noise = fit_point_noise(_samples(truth, 40, seed=1), length=LENGTH)
    assert noise.profiled and noise.length == LENGTH
    for which in ("depth", "lateral"):
        est, true = noise.point_std(which, S), truth.point_std(which, S)
        assert np.median(np.abs(np.log(est / true))) < np.log(1.3)       # within 30 % along the rod
        assert est[-1] > 3 * est[len(S) // 2] and est[0] > 2 * est[len(S) // 2]
    flat = _truth(lateral_profile=None, depth_profile=None, length=None)
    constant = fit_point_noise(_samples(flat, 40, seed=2), length=LENGTH)
    assert not constant.profiled and constant.lateral_profile is None and constant.depth_profile is None
    assert fit_point_noise(_samples(truth, 40, seed=1), length=LENGTH, profile=False).profiled is False
    assert not fit_point_noise(_samples(truth, 5, seed=4), length=LENGTH).profiled   # too few frames to try


def test_the_profiled_model_explains_its_own_residuals_better_than_a_constant_std():
    """Fed residuals drawn from a profile, the estimator's whitening under the fitted profile gives rows of
    unit variance at the clamp, the middle and the tip, where the best constant std overstates the middle's
    error and understates the tip's."""
    truth = _truth()
    samples = _samples(truth, 40, seed=6)
    test = _samples(truth, 200, seed=7)
    fitted = {p: fit_point_noise(samples, length=LENGTH, profile=p) for p in (True, False)}
    tangents = np.tile([0.0, 0.0, 1.0], (len(S), 1))
    points = np.stack([np.zeros_like(S), np.zeros_like(S), S], axis=1)
    spread = {}
    for p, noise in fitted.items():
        W = whitening(noise, S, points, tangents, np.zeros(len(S), bool))
        rows = np.array([W.Ld @ smp.depth for smp in test])
        spread[p] = np.std(rows, axis=0)
    assert np.max(np.abs(spread[True] - 1.0)) < 0.25
    assert np.max(np.abs(spread[False] - 1.0)) > 0.5


@pytest.mark.parametrize("kw, match", [
    ({"lateral_profile": (1.0, 2.0)}, "6 positive numbers"),
    ({"depth_profile": (1.0, 1.0, 0.0, 1.0, 1.0, 1.0)}, "positive"),
    ({"depth_profile": (1.0,) * 6, "length": None}, "needs length"),
    ({"depth_profile": (1.0,) * 6, "length": -0.1}, "needs length"),
])
def test_a_malformed_profile_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        PointNoise(**kw)


def test_a_profile_survives_as_dict_and_back():
    noise = _truth()
    again = PointNoise(**{k: tuple(v) if k == "camera_B" and v is not None else v for k, v in noise.as_dict().items()})
    assert again == noise
    assert np.array_equal(again.covariance("lateral", S), noise.covariance("lateral", S))
