"""The shared MAP estimator: contact versus free by evidence, the friction cone as a constraint, honest
covariances under correlated noise, the noise model's measurement, the same checks for PCC and PRB."""
import numpy as np
import pytest

import cosserat
from cosserat import Plate, PointNoise, TendonRobot, estimate_tip_force, solve_forward, solve_plane_contact
from cosserat.noise import ResidualSample, directions, fit_point_noise

ROBOT = TendonRobot()
CAMERA = np.array([0.03, 0.36, 0.01])          # a camera on the +y side, as the testbed's
PLATE = Plate((0.03, 0.0, 0.13), (-0.8, 0.0, -0.6), friction=0.5)
NOISE = PointNoise(lateral_white=2e-4, depth_std=1.5e-3, depth_corr=0.05, depth_white=3e-4, end_std=1e-3,
                   camera_B=tuple(CAMERA))


def observe(shape, rng, noise=NOISE, n=30):
    """Points on a shape with errors drawn from the noise model itself (depth correlated along the rod)."""
    s = np.linspace(0.0, shape.length, n)
    pts = shape.at(s)
    t = shape.at(np.clip(s + 1e-4, 0, shape.length)) - shape.at(np.clip(s - 1e-4, 0, shape.length))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    d, l = directions(pts, t, noise.camera_B)
    ed = rng.multivariate_normal(np.zeros(n), noise.covariance("depth", s))
    el = rng.multivariate_normal(np.zeros(n), noise.covariance("lateral", s))
    out = pts + ed[:, None] * d + el[:, None] * l
    out[0] = pts[0]
    return out


def contact_state(tau):
    st = solve_plane_contact(ROBOT, tau, PLATE.point, PLATE.normal, PLATE.friction)
    assert st.converged and st.in_contact
    return st


def test_a_touching_tip_is_read_as_contact_with_the_force_in_the_cone():
    rng = np.random.default_rng(0)
    st = contact_state([3.0, 0.0, 0.0, 0.3])
    est = estimate_tip_force(ROBOT, [3.0, 0.0, 0.0, 0.3], observe(st.shape, rng), noise=NOISE, plate=PLATE,
                             prior=cosserat.ForcePrior.isotropic(0.5))
    assert est.converged, est.message
    assert est.contact_probability > 0.95
    contact = next(h for h in est.hypotheses if h.name == "contact")
    n = np.asarray(PLATE.normal)
    fn = contact.force @ n
    assert fn > 0 and np.linalg.norm(contact.force - fn * n) <= PLATE.friction * fn * (1 + 1e-6)
    assert np.all(np.abs(est.force - st.force) <= 3 * est.std)


def test_a_tip_off_the_plate_is_read_as_free():
    rng = np.random.default_rng(1)
    free = solve_forward(ROBOT, [0.8, 0.0, 0.0, 0.3])
    assert PLATE.gap(free.tip_position) > 3e-3                       # a few millimetres in front of the plate
    est = estimate_tip_force(ROBOT, [0.8, 0.0, 0.0, 0.3], observe(free, rng), noise=NOISE, plate=PLATE,
                             prior=cosserat.ForcePrior.isotropic(0.5))
    assert est.converged, est.message
    assert est.contact_probability < 0.05
    assert np.linalg.norm(est.force) < 0.02


def test_a_frictionless_plate_can_only_push_along_its_normal():
    rng = np.random.default_rng(2)
    plate = Plate(PLATE.point, PLATE.normal, friction=0.0)
    st = solve_plane_contact(ROBOT, [3.0, 0.0, 0.0, 0.3], plate.point, plate.normal, 0.0)
    est = estimate_tip_force(ROBOT, [3.0, 0.0, 0.0, 0.3], observe(st.shape, rng), noise=NOISE, plate=plate,
                             prior=cosserat.ForcePrior.isotropic(0.5))
    contact = next(h for h in est.hypotheses if h.name == "contact")
    n = np.asarray(plate.normal)
    assert contact.force @ n > 0
    assert np.linalg.norm(contact.force - (contact.force @ n) * n) < 1e-6 * np.linalg.norm(contact.force)


def test_the_covariance_covers_the_errors_of_correlated_noise():
    """Errors drawn from the stated noise model: about 95 % of the force components within 2σ."""
    rng = np.random.default_rng(3)
    inside, total = 0, 0
    for _ in range(12):
        tau = rng.uniform(0, 2.5, 4)
        F = rng.normal(0, 0.15, 3)
        truth = solve_forward(ROBOT, tau, tip_force=F)
        est = estimate_tip_force(ROBOT, tau, observe(truth, rng), noise=NOISE,
                                 prior=cosserat.ForcePrior.isotropic(0.3), tip_observed=True)
        assert est.converged, est.message
        inside += int(np.sum(np.abs(est.force - F) <= 2 * est.std))
        total += 3
    assert 0.8 <= inside / total <= 1.0                 # 36 components: 0.95 ± 0.04 expected


def test_the_iid_model_underestimates_correlated_errors():
    """The classical assumption (independent errors, scale from the residual) is overconfident here."""
    rng = np.random.default_rng(4)
    z_iid, z_model = [], []
    for _ in range(8):
        tau = rng.uniform(0, 2.5, 4)
        F = rng.normal(0, 0.15, 3)
        truth = solve_forward(ROBOT, tau, tip_force=F)
        pts = observe(truth, rng)
        iid = estimate_tip_force(ROBOT, tau, pts)
        model = estimate_tip_force(ROBOT, tau, pts, noise=NOISE, prior=cosserat.ForcePrior.isotropic(0.3))
        z_iid.append(np.abs(iid.force - F) / iid.std)
        z_model.append(np.abs(model.force - F) / model.std)
    assert np.median(z_iid) > 2 * np.median(z_model)


def test_fit_point_noise_recovers_a_correlated_depth_error():
    rng = np.random.default_rng(5)
    s = np.linspace(0.0, 0.15, 30)
    truth = PointNoise(lateral_white=2e-4, depth_std=2e-3, depth_corr=0.06, depth_white=2e-4, end_std=1e-3)
    samples = [ResidualSample(s, rng.multivariate_normal(np.zeros(30), truth.covariance("depth", s)),
                              rng.normal(0, 2e-4, 30), rng.normal(0, 1e-3, 2)) for _ in range(60)]
    noise = fit_point_noise(samples)
    assert noise.depth_std == pytest.approx(2e-3, rel=0.25)
    assert noise.depth_corr == pytest.approx(0.06, rel=0.5)
    assert np.hypot(noise.lateral_std, noise.lateral_white) == pytest.approx(2e-4, rel=0.15)
    assert noise.end_std == pytest.approx(1e-3, rel=0.25)


def test_unseen_ends_borrow_the_point_error_not_a_white_noise_floor():
    """Frames whose tips were not observed carry no end residuals: the end error is not measured, so it may
    not come out at the white-noise floor (a later observed tip would then be pinned to microns)."""
    rng = np.random.default_rng(7)
    s = np.linspace(0.0, 0.15, 30)
    smooth = [ResidualSample(s, np.full(30, rng.normal(0, 2e-3)), np.full(30, rng.normal(0, 5e-4)), np.zeros(0))
              for _ in range(20)]                      # errors constant along the rod: white ~ 0
    noise = fit_point_noise(smooth)
    assert min(noise.depth_white, noise.lateral_white) < 1e-4
    assert noise.end_std >= max(np.hypot(noise.depth_std, noise.depth_white),
                                np.hypot(noise.lateral_std, noise.lateral_white))


@pytest.mark.parametrize("module", [cosserat.pcc, cosserat.prbm])
def test_reduced_models_share_the_estimator_and_its_contact_decision(module):
    rng = np.random.default_rng(6)
    st = contact_state([3.0, 0.0, 0.0, 0.3])
    pts = observe(st.shape, rng)
    est = module.estimate_tip_force(ROBOT, [3.0, 0.0, 0.0, 0.3], pts, noise=NOISE, plate=PLATE,
                                    prior=cosserat.ForcePrior.isotropic(0.5))
    assert est.converged, est.message
    assert est.contact_probability > 0.9 and est.shape.model == module.__name__.split(".")[-1]
    free = module.estimate_tip_force(ROBOT, [0.8, 0, 0, 0.3], observe(solve_forward(ROBOT, [0.8, 0, 0, 0.3]), rng),
                                     noise=NOISE, plate=PLATE, prior=cosserat.ForcePrior.isotropic(0.5))
    assert free.converged and free.contact_probability < 0.1


def test_prb_converges_on_exact_cosserat_shapes_or_says_why():
    rng = np.random.default_rng(7)
    for _ in range(12):
        tau = rng.uniform(0, 3, 4)
        F = rng.uniform(-0.3, 0.3, 3)
        truth = solve_forward(ROBOT, tau, tip_force=F)
        est = cosserat.prbm.estimate_tip_force(ROBOT, tau, truth.at(np.linspace(0, ROBOT.length, 30)))
        assert est.converged or est.message, est.message
        assert est.converged, est.message
        # the force perpendicular to the tip is what a chain sees; along the tip it is blind
        t = truth.tangents[-1] / np.linalg.norm(truth.tangents[-1])
        e = est.force - F
        assert np.linalg.norm(e - (e @ t) * t) < 0.05


def test_warm_start_from_a_previous_contact_estimate():
    rng = np.random.default_rng(8)
    first = contact_state([3.0, 0.0, 0.0, 0.3])
    kw = dict(noise=NOISE, plate=PLATE, prior=cosserat.ForcePrior.isotropic(0.5))
    e1 = estimate_tip_force(ROBOT, [3.0, 0.0, 0.0, 0.3], observe(first.shape, rng), **kw)
    nxt = solve_plane_contact(ROBOT, [3.1, 0.0, 0.0, 0.3], PLATE.point, PLATE.normal, PLATE.friction,
                              anchor=first.anchor, warm_start=first)
    cold = estimate_tip_force(ROBOT, [3.1, 0.0, 0.0, 0.3], observe(nxt.shape, rng), **kw)
    warm = estimate_tip_force(ROBOT, [3.1, 0.0, 0.0, 0.3], observe(nxt.shape, rng), warm_start=e1, **kw)
    assert warm.converged and warm.iterations <= cold.iterations
    assert warm.contact_probability > 0.95


def test_warm_and_cold_fits_of_the_same_points_agree_within_a_tenth_of_their_std():
    """Convergence is judged by the undamped step from the optimum, so the path (warm or cold) cannot matter."""
    rng = np.random.default_rng(21)
    kw = dict(noise=NOISE, plate=PLATE, prior=cosserat.ForcePrior.isotropic(0.5))
    tau = [3.0, 0.0, 0.0, 0.3]
    prev = estimate_tip_force(ROBOT, tau, observe(contact_state(tau).shape, rng), **kw)
    for step in (0.1, 0.2, 0.3):
        tau = [3.0 + step, 0.0, 0.0, 0.3 - 0.5 * step]
        pts = observe(contact_state(tau).shape, rng)
        cold = estimate_tip_force(ROBOT, tau, pts, **kw)
        warm = estimate_tip_force(ROBOT, tau, pts, warm_start=prev, **kw)
        assert cold.converged and warm.converged
        std = np.sqrt(np.diag(cold.covariance))
        assert np.all(np.abs(warm.force - cold.force) <= 0.1 * std + 1e-6), (warm.force, cold.force, std)
        prev = warm


def test_chord_steps_reach_the_same_equilibrium_and_a_wrong_jacobian_only_costs_iterations():
    from cosserat.newton import levenberg_marquardt

    calls = []

    def residual(x):
        return np.array([x[0] ** 3 + x[1] - 1.0, x[1] ** 3 - x[0] + 1.0])

    def jacobian(x):
        calls.append(1)
        return residual(x), np.array([[3 * x[0] ** 2, 1.0], [-1.0, 3 * x[1] ** 2]])

    def solve(**kw):
        calls.clear()
        rep = levenberg_marquardt(residual, jacobian, x0, tol=1e-10, **kw)
        return rep, len(calls)

    x0 = np.array([1.01, 0.01])                              # a predicted equilibrium near the root (1, 0)
    J_near = jacobian(x0 + 0.005)[1]
    (plain, n_plain), (near, n_near), (wrong, n_wrong) = solve(), solve(chord_jacobian=J_near), \
        solve(chord_jacobian=-J_near)
    for rep in (plain, near, wrong):
        assert rep.converged and np.allclose(rep.x, (1.0, 0.0), atol=1e-9)
    assert n_near == 0 < n_plain                            # chord steps alone balanced it: no Jacobian evaluated
    assert n_wrong >= n_plain                               # a useless matrix falls back to the damped solver


def test_a_step_that_ends_on_the_friction_cone_is_kept_and_a_force_outside_it_is_moved_in():
    """A contact force at the friction limit sits on the pyramid's surface; the step's QP places it there only
    within its feasibility tolerance. Such a force is feasible as it is (moving it to the cone's axis would
    throw the fit 0.3 N away and stall it); a force clearly outside is projected."""
    from types import SimpleNamespace
    from cosserat.fit import CONTACT, project_feasible
    n = np.asarray(PLATE.normal, float)
    C = PLATE.cone_rows()
    mu = PLATE.friction * np.cos(np.pi / 16)                # the inscribed pyramid's friction (16 facets)
    e = C[1] + mu * n                                       # the first facet's direction in the plate's plane
    F_edge = 0.4 * n + 0.4 * mu * e                         # on that facet: at the friction limit
    assert np.isclose(np.max(C @ F_edge), 0.0, atol=1e-12)
    frame = SimpleNamespace(plate=PLATE, tau_hat=np.zeros(4))
    layout = SimpleNamespace(nf=3, nt=0)
    for nudge in (0.0, 1e-13, 1e-10):                      # rounding outward of a step that ends on the surface
        theta = F_edge + nudge * e
        assert np.max(C @ theta) > 0 or nudge == 0.0
        np.testing.assert_array_equal(project_feasible(frame, CONTACT, layout, theta), theta)
    outside = F_edge + 0.05 * e                            # 50 mN beyond the friction limit
    moved = project_feasible(frame, CONTACT, layout, outside)
    assert np.max(C @ moved) <= 1e-12
    np.testing.assert_allclose(moved, (outside @ n) * n, atol=1e-15)
