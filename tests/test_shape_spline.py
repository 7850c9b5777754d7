"""The P-spline helpers against SciPy's B-splines and on a smoothing task."""

import numpy as np
import pytest
from scipy.interpolate import BSpline

from shape import spline


def test_design_matrix_and_derivative_match_scipy():
    knots = spline.knot_vector(-2.0, 13.0, 7)
    t = np.linspace(-2.0, 13.0, 77)
    assert np.allclose(spline.design(t, knots), BSpline.design_matrix(t, knots, 3).toarray(), atol=1e-12)
    coef = np.random.default_rng(0).normal(size=(len(knots) - 4, 2))
    assert np.allclose(spline.derivative(t, knots, coef), BSpline(knots, coef, 3).derivative()(t), atol=1e-10)


def test_evaluation_is_the_design_matrix_times_the_coefficients_and_its_derivative_their_slope():
    """evaluate and derivative (de Boor) against the Cox-de Boor design matrix and central differences,
    including parameters beyond the knots (clipped to the ends, as design clips them)."""
    knots = spline.knot_vector(0.5, 40.0, 9)
    coef = np.random.default_rng(3).normal(size=(len(knots) - 4, 3))
    t = np.concatenate([[-5.0, 0.5], np.random.default_rng(4).uniform(0.5, 40.0, 50), [40.0, 47.0]])
    np.testing.assert_allclose(spline.evaluate(t, knots, coef), spline.design(t, knots) @ coef, rtol=0, atol=1e-13)
    inner = t[(t > 0.6) & (t < 39.9)]
    h = 1e-5
    fd = (spline.evaluate(inner + h, knots, coef) - spline.evaluate(inner - h, knots, coef)) / (2 * h)
    np.testing.assert_allclose(spline.derivative(inner, knots, coef), fd, rtol=0, atol=1e-7)
    assert spline.evaluate(t, knots, coef[:, 0]).shape == (len(t),)
    with pytest.raises(ValueError, match="one row per basis function"):
        spline.evaluate(t, knots, coef[:-1])


def test_fit_extrapolates_linearly_where_there_is_no_data():
    t = np.linspace(0.0, 10.0, 200)
    knots = spline.knot_vector(-3.0, 10.0, 8)           # no data on [-3, 0]
    coef = spline.fit(t, 0.3 * t + 1.0, knots, lam=1e-2)
    assert abs(spline.evaluate([-3.0], knots, coef)[0, 0] - 0.1) < 1e-6    # the penalty leaves lines alone
    bent = spline.fit(t, 0.3 * t + 1.0 + 0.05 * (t - 5.0) ** 2 / 25.0, knots, lam=1e-2)
    d0 = spline.derivative([0.0], knots, bent)[0, 0]
    v0 = spline.evaluate([0.0], knots, bent)[0, 0]
    assert abs(spline.evaluate([-3.0], knots, bent)[0, 0] - (v0 - 3.0 * d0)) < 0.01   # linear continuation


def test_huber_fit_ignores_outliers():
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 10.0, 200)
    y = np.sin(0.5 * t) + rng.normal(0, 0.01, t.size)
    y[::17] += 5.0                                      # gross outliers
    knots = spline.knot_vector(0.0, 10.0, 8)
    robust = spline.fit(t, y, knots, lam=1e-3, huber=1.5, iterations=6)
    plain = spline.fit(t, y, knots, lam=1e-3)
    err_robust = np.abs(spline.evaluate(t, knots, robust)[:, 0] - np.sin(0.5 * t)).max()
    err_plain = np.abs(spline.evaluate(t, knots, plain)[:, 0] - np.sin(0.5 * t)).max()
    assert err_robust < 0.1 < err_plain


def test_the_penalty_depends_on_the_knots_only_relative_to_their_span():
    """The fits cache the second-difference penalty on knots mapped onto [0, 1]: it must be dimensionless."""
    from shape.spline import _second_difference, _second_difference_uncached
    for n in (1, 4, 11):
        for a, b in ((0.0, 1.0), (-3.5, 12.25), (100.0, 100.5)):
            knots = spline.knot_vector(a, b, n)
            nb = len(knots) - 4
            np.testing.assert_allclose(_second_difference(knots, nb), _second_difference_uncached(knots, nb),
                                       rtol=1e-12, atol=1e-12)
