"""shape._stats: the per-frame order statistics equal NumPy's, bit for bit."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shape._stats import median, percentiles

_values = arrays(np.float64, st.integers(1, 400),
                 elements=st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64))


@settings(max_examples=200, deadline=None)
@given(_values, st.lists(st.floats(0.0, 100.0), min_size=1, max_size=5))
def test_percentiles_equal_numpys_linear_percentile(a, q):
    assert np.array_equal(percentiles(a, q), np.percentile(a, q))


@settings(max_examples=200, deadline=None)
@given(_values)
def test_median_equals_numpys(a):
    assert median(a) == np.median(a)


def test_the_alignment_quantiles_on_repeated_values():
    a = np.repeat([0.5, 1.0, 2.0], [3, 1, 5])
    assert np.array_equal(percentiles(a, [1, 5, 95, 99]), np.percentile(a, [1, 5, 95, 99]))
    assert np.array_equal(percentiles(-a, [1, 99]), np.percentile(-a, [1, 99]))
