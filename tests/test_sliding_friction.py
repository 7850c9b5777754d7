"""Coulomb sliding in the estimator: a tip that moved on the plate from its last stick point slides, so its
friction sits on the cone's edge, opposite the motion (maximum dissipation). The sliding rows carry that into
the fit; they inform the force, not the contact decision; the stick point is carried along the sequence."""
import numpy as np
import pytest

import cosserat
import cosserat.estimation as estimation
from cosserat import Plate, estimate_tip_force, solve_plane_contact
from cosserat.fit import SLIP_Z, sliding_rows

from test_estimation import NOISE, PLATE, ROBOT, observe

N = np.asarray(PLATE.normal)
MU = PLATE.friction


def in_plane(v):
    v = np.asarray(v, float)
    v = v - (v @ N) * N
    return v / np.linalg.norm(v)


def test_the_rows_vanish_on_the_cone_edge_opposite_the_motion_only():
    a = np.asarray(PLATE.point)
    s_hat = in_plane([0.0, 1.0, 0.2])
    tip = a + 5e-3 * s_hat + 1e-4 * N                  # slid 5 mm (10 std), a little off the plane
    edge = 0.2 * (N - MU * s_hat)
    R = sliding_rows(PLATE, a, 5e-4, tip, edge, 0.1)
    assert R.shape == (2, 3)
    np.testing.assert_allclose(R @ edge, 0.0, atol=1e-12)
    assert np.linalg.norm(R @ (0.2 * N)) > 1.0          # no friction at all: several σ off
    assert np.linalg.norm(R @ (0.2 * (N + MU * s_hat))) > np.linalg.norm(R @ (0.2 * N))  # friction along the motion
    # σ of the rows: μ F_n sqrt((σ_d/|d|)² + FRICTION_REL_STD²), so a unit error of μ F_n reads about 1/0.14
    assert 5.0 < np.linalg.norm(R @ (0.2 * MU * s_hat)) < 10.0


@pytest.mark.parametrize("case", ["no anchor", "below the noise", "frictionless"])
def test_no_rows_without_a_measured_slide(case):
    a = np.asarray(PLATE.point)
    tip = a + (0.9 * SLIP_Z * 5e-4 if case == "below the noise" else 5e-3) * in_plane([0.0, 1.0, 0.0])
    plate = Plate(PLATE.point, PLATE.normal, friction=0.0) if case == "frictionless" else PLATE
    R = sliding_rows(plate, None if case == "no anchor" else a, 5e-4, tip, 0.2 * N, 0.1)
    assert R.shape == (0, 3)


def slid_pair():
    """Two contact frames from the contact model: touchdown, then tensions that slide the tip ~4.6 mm."""
    t1, t2 = [3.0, 0.0, 0.0, 0.3], [3.0, 1.2, 0.0, 0.3]
    st1 = solve_plane_contact(ROBOT, t1, PLATE.point, PLATE.normal, MU)
    st2 = solve_plane_contact(ROBOT, t2, PLATE.point, PLATE.normal, MU, anchor=st1.anchor, warm_start=st1.shape)
    assert st1.converged and st2.converged and st2.mode == "slip"
    assert np.linalg.norm(st2.shape.tip_position - st1.anchor) > 3e-3
    return (t1, st1), (t2, st2)


def test_a_sliding_tip_recovers_the_friction_the_shape_cannot_see(monkeypatch):
    (t1, st1), (t2, st2) = slid_pair()
    rng = np.random.default_rng(1)
    # a narrow prior centred on no force, as a calibrated one is: along the tip (where the shape sees little)
    # it pulls the estimate toward zero unless something else tells the force's direction
    prior = cosserat.ForcePrior.isotropic(0.05)
    kw = dict(noise=NOISE, plate=PLATE, prior=prior)
    e1 = estimate_tip_force(ROBOT, t1, observe(st1.shape, rng), **kw)
    pts = observe(st2.shape, rng)
    sliding = estimate_tip_force(ROBOT, t2, pts, warm_start=e1, **kw)
    monkeypatch.setattr(estimation, "contact_anchor", lambda previous: (None, 0.0))
    cone_only = estimate_tip_force(ROBOT, t2, pts, warm_start=e1, **kw)
    assert sliding.converged and cone_only.converged
    err_s, err_c = (np.linalg.norm(e.force - st2.force) for e in (sliding, cone_only))
    assert err_s < 0.75 * err_c, (err_s, err_c)
    assert np.all(np.abs(sliding.force - st2.force) <= 3 * sliding.std)
    assert np.max(sliding.std) < 0.5 * np.max(cone_only.std)             # the direction was information
    # the rows do not move the contact decision (the evidence is the cone-only one)
    assert sliding.contact_probability == pytest.approx(cone_only.contact_probability, abs=1e-3)


def test_the_stick_point_is_carried_until_a_measured_slide_moves_it():
    """The anchor is where the tip last settled: set at touchdown, kept through a frame without a measured
    slide (so slow slides add up), moved to the slide's end after one."""
    (t1, st1), (t2, st2) = slid_pair()
    rng = np.random.default_rng(2)
    kw = dict(noise=NOISE, plate=PLATE, prior=cosserat.ForcePrior.isotropic(0.5))
    contact = lambda e: next(h for h in e.hypotheses if h.name == "contact")      # noqa: E731
    e1 = estimate_tip_force(ROBOT, t1, observe(st1.shape, rng), **kw)
    np.testing.assert_array_equal(contact(e1).anchor, contact(e1).tip)            # touchdown
    e_still = estimate_tip_force(ROBOT, t1, observe(st1.shape, rng), warm_start=e1, **kw)   # the tip stays
    np.testing.assert_array_equal(contact(e_still).anchor, contact(e1).anchor)
    assert contact(e_still).anchor_std == pytest.approx(contact(e1).anchor_std)
    anchor, sd = estimation.contact_anchor(e_still)
    np.testing.assert_array_equal(anchor, contact(e1).tip)
    assert sd == pytest.approx(np.sqrt(2.0) * contact(e1).anchor_std)
    e2 = estimate_tip_force(ROBOT, t2, observe(st2.shape, rng), warm_start=e_still, **kw)   # it slides 4.6 mm
    np.testing.assert_array_equal(contact(e2).anchor, contact(e2).tip)
    assert np.linalg.norm(contact(e2).anchor - contact(e1).anchor) > 3e-3
