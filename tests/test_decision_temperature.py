"""The contact decision's temperature: the posterior log-odds of contact divided by T ≥ 1, the mixture remixed from
the same hypotheses, and the check's choice of T by the log loss of decisions on frames of known contact."""
import numpy as np
import pytest
from scipy.special import expit

import cosserat
from cosserat import estimate_tip_force, solve_forward
from cosserat.estimation import tempered
from softforce.error_model import DECISION_TEMPERATURES, better_decision_temperature, decision_log_loss
from test_estimation import NOISE, PLATE, ROBOT, contact_state, observe

PRIOR = cosserat.ForcePrior.isotropic(0.5)


@pytest.fixture(scope="module")
def near_plate():
    """An estimate whose decision is not certain: a free tip hovering just in front of the plate."""
    rng = np.random.default_rng(5)
    for tau0 in np.linspace(1.4, 2.6, 13):
        tau = [tau0, 0.0, 0.0, 0.3]
        free = solve_forward(ROBOT, tau)
        if 0.0 < PLATE.gap(free.tip_position) < 2e-3:
            break
    else:
        pytest.fail("no free tip within 2 mm of the plate on the grid")
    pts = observe(free, rng)
    est = estimate_tip_force(ROBOT, tau, pts, noise=NOISE, plate=PLATE, prior=PRIOR)
    assert est.converged, est.message
    return tau, pts, est


def test_the_estimate_reports_its_log_odds_of_contact(near_plate):
    _, _, est = near_plate
    assert np.isfinite(est.contact_log_odds)
    assert est.contact_probability == pytest.approx(expit(est.contact_log_odds), rel=1e-12, abs=1e-300)


def test_a_temperature_divides_the_log_odds_and_remixes_the_same_hypotheses(near_plate):
    tau, pts, est = near_plate
    hot = estimate_tip_force(ROBOT, tau, pts, noise=NOISE, plate=PLATE, prior=PRIOR, decision_temperature=4.0)
    # the fits do not depend on the temperature: only their weights do
    for a, b in zip(est.hypotheses, hot.hypotheses):
        assert a.name == b.name
        np.testing.assert_array_equal(a.force, b.force)
        np.testing.assert_array_equal(a.covariance, b.covariance)
    assert hot.contact_log_odds == est.contact_log_odds                 # reported before the temperature
    p = expit(est.contact_log_odds / 4.0)
    assert hot.contact_probability == pytest.approx(p, rel=1e-9)
    h = {f.name: f for f in hot.hypotheses}
    mean = p * h["contact"].force + (1 - p) * h["free"].force            # the law of total expectation
    cov = sum(w * (h[k].covariance + np.outer(h[k].force - mean, h[k].force - mean))
              for w, k in ((p, "contact"), (1 - p, "free")))               # and of total variance
    np.testing.assert_allclose(hot.force, mean, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(hot.covariance, cov, rtol=1e-9, atol=1e-18)
    # remixing the estimate made at 1 gives the same, without fitting again; at 1 it is the estimate itself
    again = tempered(est, 4.0)
    np.testing.assert_allclose(again.force, hot.force, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(again.covariance, hot.covariance, rtol=1e-9, atol=1e-18)
    assert again.contact_probability == pytest.approx(hot.contact_probability, rel=1e-9)
    assert tempered(est, 1.0) is est
    # a hotter decision is less sure either way: its probability lies nearer 1/2
    assert abs(hot.contact_probability - 0.5) < abs(est.contact_probability - 0.5)


def test_a_sure_contact_stays_sure_and_a_temperature_below_one_is_refused():
    rng = np.random.default_rng(0)
    st = contact_state([3.0, 0.0, 0.0, 0.3])
    pts = observe(st.shape, rng)
    hot = estimate_tip_force(ROBOT, [3.0, 0.0, 0.0, 0.3], pts, noise=NOISE, plate=PLATE, prior=PRIOR,
                             decision_temperature=8.0)
    assert hot.converged and hot.contact_probability > 0.95            # evidence this strong survives T = 8
    for bad in (0.5, 0.0, -1.0, float("nan"), float("inf"), "two"):
        with pytest.raises(ValueError, match="decision_temperature"):
            cosserat.StatisticalModel(decision_temperature=bad)
    with pytest.raises(ValueError, match="decision_temperature"):
        tempered(hot, 0.9)


def test_the_check_keeps_one_for_calibrated_decisions_and_finds_overconfident_ones():
    rng = np.random.default_rng(11)
    true = rng.normal(0.0, 3.0, 600)                                   # true log-odds of contact
    contact = rng.random(600) < expit(true)
    t, table = better_decision_temperature(true, contact)
    assert t == 1.0                                                    # calibrated: the evidence as it is
    assert [row[0] for row in table] == list(DECISION_TEMPERATURES)
    t, _ = better_decision_temperature(8.0 * true, contact)            # eight times too sure
    assert t in (4.0, 8.0)
    # decisions all right and sure: never sharpened, never widened
    assert better_decision_temperature([-30.0, -25.0, 28.0, 40.0], [False, False, True, True])[0] == 1.0
    # sure decisions, a tenth of them wrong (light touches read as free): the check widens them
    lam = np.r_[np.full(40, -25.0), np.full(40, 25.0), np.full(8, -25.0)]
    y = np.r_[np.zeros(40, bool), np.ones(40, bool), np.ones(8, bool)]
    assert better_decision_temperature(lam, y)[0] == 8.0
    # three of 83 wrong is within twice the paired standard error: the check cannot tell, and keeps 1 (the
    # coverage check then finds what no factor on σ covers, and says so)
    assert better_decision_temperature(lam[:83], np.r_[y[:80], [True] * 3])[0] == 1.0
    assert decision_log_loss([0.0], [True], 1.0)[0] == pytest.approx(np.log(2.0))
