"""The estimator's step QP: the active-set solution against DAQP's, both certified by the KKT conditions."""
import numpy as np
import pytest

from cosserat.contact import Plate
from cosserat.fit import _active_set_qp, _kkt_certified, _qp_solver


def _daqp(H, g, G, h):
    qp, names, base = _qp_solver(*G.T.shape)
    args = {**base, "h": H, "g": g, "a": G, "uba": h}
    d, _, lam, _ = (np.asarray(o).ravel() for o in qp(*(args[n] for n in names)))
    return d, lam


@pytest.mark.parametrize("seed", range(40))
def test_the_active_set_step_is_the_qps_certified_optimum(seed):
    # the contact hypothesis' step: F in a friction pyramid (17 rows) and, with a tension prior, tau >= 0
    rng = np.random.default_rng(seed)
    p = 3 + (4 if seed % 2 else 0)
    M = rng.standard_normal((p, p))
    H = M @ M.T + 0.1 * np.eye(p)
    g = 3.0 * rng.standard_normal(p)
    plate = Plate(point=(0.0, 0.0, 0.13), normal=tuple(rng.standard_normal(3)), friction=0.4)
    C = plate.cone_rows()
    F0 = rng.uniform(0.0, 1.0) * np.asarray(plate.normal) if seed % 3 else np.zeros(3)   # the apex too
    G = np.zeros((len(C) + p - 3, p))
    G[:len(C), :3] = C
    G[len(C):, 3:] = -np.eye(p - 3)
    h = np.concatenate([-C @ F0, rng.uniform(0.0, 2.0, p - 3)])
    found = _active_set_qp(H, g, G, h)
    ref = _daqp(H, g, G, h)
    assert _kkt_certified(H, g, G, h, *ref)
    if found is None:          # allowed (the solver then falls back to DAQP), but not on most problems
        assert seed % 3 == 0, "the active set gave up on a problem away from the cone's apex"
        return
    assert _kkt_certified(H, g, G, h, *found)
    np.testing.assert_allclose(found[0], ref[0], atol=1e-7 * (1 + np.abs(ref[0]).max()))


def test_an_infeasible_start_is_left_to_daqp():
    H, g = np.eye(2), np.ones(2)
    G, h = np.array([[1.0, 0.0]]), np.array([-1.0])          # delta = 0 violates the constraint
    assert _active_set_qp(H, g, G, h) is None
