"""The pseudo-rigid-body model: pinocchio chain, virtual-work statics, limits, Cosserat convergence, inverse."""
import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import brentq

import cosserat
from cosserat import TendonRobot, prbm
from cosserat.prbm_chain import PRBChain

ROBOT = TendonRobot()
# slender rod: extension and shear (which the PRB model lacks) are small next to bending
SLENDER = TendonRobot(radius=0.003, youngs_modulus=1e8, tendon_offset=0.0025)


def _fd(fun, x, eps=1e-6):
    """Central finite-difference Jacobian of fun at x, (out..., len(x))."""
    cols = []
    for k in range(len(x)):
        dx = np.zeros_like(x)
        dx[k] = eps
        cols.append((np.asarray(fun(x + dx)) - np.asarray(fun(x - dx))) / (2 * eps))
    return np.stack(cols, axis=-1)


def _random_angles(chain, seed=0, scale=0.15):
    return np.random.default_rng(seed).normal(0.0, scale, chain.nv)


# --- the pinocchio chain -------------------------------------------------------------------------------
def test_chain_is_a_pinocchio_model_of_the_rod():
    n = 6
    chain = PRBChain(ROBOT, n)
    assert isinstance(chain.model, pin.Model)
    assert chain.model.nq == chain.nv == 3 * n and chain.model.njoints == 3 * n + 1
    # link 0 (half a segment) is clamped to the base; the moving links carry the rest of the mass
    mass = sum(inertia.mass for inertia in chain.model.inertias)
    assert mass == pytest.approx(ROBOT.density * ROBOT.area * (ROBOT.length - 0.5 * chain.h))
    kin = chain.kinematics(np.zeros(chain.nv))
    np.testing.assert_allclose(kin.positions[:, 2], chain.s_nodes, atol=1e-15)
    np.testing.assert_allclose(kin.joints[:, 2], (np.arange(n) + 0.5) * chain.h, atol=1e-15)
    np.testing.assert_allclose(chain.tendon_lengths(kin), ROBOT.length, atol=1e-15)
    assert PRBChain(ROBOT, n, torsion=False).nv == 2 * n


def test_frame_and_node_jacobians_match_finite_differences():
    chain = PRBChain(ROBOT, 5)
    q = _random_angles(chain)
    kin = chain.kinematics(q)
    np.testing.assert_allclose(kin.tip_jac, _fd(lambda x: chain.kinematics(x).positions[-1], q), atol=1e-8)
    np.testing.assert_allclose(kin.node_jac, _fd(lambda x: chain.kinematics(x).positions, q), atol=1e-8)
    np.testing.assert_allclose(kin.tangent_jac, _fd(lambda x: chain.kinematics(x).tangents, q), atol=1e-8)
    np.testing.assert_allclose(kin.routing_jac, _fd(lambda x: chain.kinematics(x).routing, q), atol=1e-8)


def test_angles_are_recovered_from_the_link_frames():
    for torsion in (True, False):
        chain = PRBChain(ROBOT, 7, torsion)
        q = _random_angles(chain, seed=3, scale=0.4)
        np.testing.assert_allclose(chain.angles_from_rotations(chain.kinematics(q).rotations), q, atol=1e-12)


# --- statics: virtual work and Jacobian transpose ------------------------------------------------------
@pytest.mark.parametrize("torsion", [True, False])
def test_generalised_forces_are_the_gradient_of_the_potential(torsion):
    robot = TendonRobot(gravity=(4.0, -3.0, 8.0))
    chain = PRBChain(robot, 5, torsion)
    q = _random_angles(chain, seed=1)
    tau, F = np.array([1.0, 0.3, 0.0, 0.5]), np.array([0.1, -0.2, 0.3])
    # springs + Σ τ l − F·p_tip + pinocchio's potential energy of the weight
    grad = _fd(lambda x: chain.potential(x, tau, F), q)
    np.testing.assert_allclose(chain.statics(q, tau, F).c * robot.length, grad, atol=1e-8)
    # each part on its own: tendon virtual work, J_tipᵀ F, and computeGeneralizedGravity
    kin = chain.kinematics(q)
    np.testing.assert_allclose(chain.tendon_length_gradient(kin),
                               _fd(lambda x: chain.tendon_lengths(chain.kinematics(x)), q), atol=1e-9)
    np.testing.assert_allclose(kin.tip_jac.T @ F, _fd(lambda x: F @ chain.kinematics(x).positions[-1], q),
                               atol=1e-9)
    g = pin.computeGeneralizedGravity(chain.model, chain.data, q)
    np.testing.assert_allclose(g, _fd(lambda x: pin.computePotentialEnergy(chain.model, chain.data, x), q),
                               atol=1e-8)


@pytest.mark.parametrize("torsion", [True, False])
def test_statics_jacobian_matches_finite_differences(torsion):
    robot = TendonRobot(gravity=(0.0, 9.81, 0.0))
    chain = PRBChain(robot, 6, torsion)
    q = _random_angles(chain, seed=2)
    tau, F, M = np.array([2.0, 0.0, 0.7, 0.1]), np.array([0.05, 0.1, -0.2]), np.array([0.01, -0.02, 0.005])
    for moment in (None, M):
        st = chain.statics(q, tau, F, moment)
        fd_q = _fd(lambda x: chain.statics(x, tau, F, moment, derivatives=False).c, q)
        fd_F = _fd(lambda f: chain.statics(q, tau, f, moment, derivatives=False).c, F)
        scale = np.max(np.abs(fd_q))
        np.testing.assert_allclose(st.dc_dq, fd_q, atol=1e-7 * scale)
        np.testing.assert_allclose(st.dc_dF, fd_F, atol=1e-9)


# --- forward statics against analytic limits -----------------------------------------------------------
@pytest.mark.parametrize("gap, rel", [(prbm.DEFAULT_ROUTING_GAP, 2e-3), (1.0, 1e-2)])
def test_single_tendon_bends_at_constant_curvature(gap, rel):
    tau, n = 1.5, 12
    shape = prbm.solve_forward(ROBOT, [tau, 0, 0, 0], n_joints=n, routing_gap=gap)
    assert shape.converged and shape.model == "prbm"
    chain = prbm.prb_chain(ROBOT, n, True, gap)
    q = shape.state.reshape(n, 3)
    # every joint bends by the same θ about +y: k θ = τ (d cos θ/2 + δ sin θ/2), the chord-routed tendon moment
    k, d, delta = ROBOT.EI / chain.h, ROBOT.tendon_offset, chain.routing_gap
    theta = brentq(lambda t: k * t - tau * (d * np.cos(t / 2) + delta * np.sin(t / 2)), 0.0, 1.0)
    np.testing.assert_allclose(q[:, 1], theta, rtol=1e-9)
    np.testing.assert_allclose(q[:, [0, 2]], 0.0, atol=1e-12)
    # the disk nodes lie on one circle in the xz plane (the chain is its tangent polygon) ...
    rho = 0.5 * chain.h / np.tan(theta / 2)
    p = shape.positions
    np.testing.assert_allclose(p[:, 1], 0.0, atol=1e-14)
    np.testing.assert_allclose(np.hypot(p[:, 0] - rho, p[:, 2]), rho, rtol=1e-10)
    # ... whose curvature tends to the continuum value τ d / EI (the chord adds δ sin θ/2 to the lever arm)
    assert 1.0 / rho == pytest.approx(tau * d / ROBOT.EI, rel=rel)
    assert 1.0 / rho > tau * d / ROBOT.EI
    np.testing.assert_allclose(shape.tangents, shape.rotations[:, :, 2])


def test_large_deflection_cantilever_bisshopp_drucker():
    # α = P L² / EI = 2 gives the tip deflection 0.4934 L (Bisshopp & Drucker 1945), no tendon load
    robot = TendonRobot(length=1.0, radius=0.002, youngs_modulus=2e9, tendon_offset=0.0015)
    P = 2.0 * robot.EI / robot.length**2
    errors = []
    for n in (4, 8, 16):
        shape = prbm.solve_forward(robot, np.zeros(4), tip_force=(P, 0, 0), n_joints=n)
        assert shape.converged
        errors.append(abs(shape.tip_position[0] / robot.length - 0.4934))
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-3


def test_converges_to_the_cosserat_rod_with_many_joints():
    s = np.linspace(0.0, SLENDER.length, 41)
    k = 0.007 / SLENDER.tendon_offset                 # the tendon moments of 1 N at 7 mm
    loads = [([1.0 * k, 0.4 * k, 0.0, 0.2 * k], (0.03, -0.04, -0.1)), ([0.0, 0.0, 0.0, 0.0], (0.03, -0.04, 0.0))]
    for tau, F in loads:
        ref = cosserat.solve_forward(SLENDER, tau, tip_force=F, n_steps=40)
        assert ref.converged
        errors = []
        for n in (2, 4, 8, 16):
            shape = prbm.solve_forward(SLENDER, tau, tip_force=F, n_joints=n)
            assert shape.converged
            errors.append(np.max(np.linalg.norm(shape.at(s) - ref.at(s), axis=1)))
        deflection = np.linalg.norm(ref.tip_position - (0, 0, SLENDER.length))
        # the Cosserat rod also shortens under the tendons (Σ τ L / EA), which rigid links cannot
        floor = sum(tau) * SLENDER.length / SLENDER.EA
        assert errors[0] > errors[1] > errors[2] > errors[3] - 1e-6
        assert errors[0] / errors[2] > 8.0                      # about second order until the floor
        assert errors[3] < 1e-2 * deflection + floor and errors[3] < 1.3 * floor + 2e-5


def test_weight_sags_the_chain_like_the_cosserat_rod():
    robot = TendonRobot(gravity=(9.81, 0.0, 0.0))           # horizontal clamp, weight along +x
    ref = cosserat.solve_forward(robot, np.zeros(4))
    shape = prbm.solve_forward(robot, np.zeros(4), n_joints=16)
    assert shape.converged and ref.converged and shape.tip_position[0] > 0.01
    assert np.linalg.norm(shape.tip_position - ref.tip_position) < 0.02 * shape.tip_position[0]


def test_warm_start_and_torsion_free_chain():
    tau, F = [6.0, 0.0, 0.0, 0.3], (0.0, 0.1, 0.02)
    cold = prbm.solve_forward(ROBOT, tau, tip_force=F)
    same = prbm.solve_forward(ROBOT, tau, tip_force=F, warm_start=cold)
    near = prbm.solve_forward(ROBOT, tau, tip_force=(0.0, 0.102, 0.02), warm_start=cold)
    assert cold.converged and same.converged and near.converged
    assert same.iterations == 0 and near.iterations < cold.iterations
    np.testing.assert_allclose(prbm.solve_forward(ROBOT, tau, tip_force=F, warm_start=cold.state).positions,
                               cold.positions, atol=1e-12)
    flat = prbm.solve_forward(ROBOT, tau, tip_force=F, torsion=False)
    assert flat.converged and flat.state.size == 2 * prbm.DEFAULT_JOINTS
    assert np.linalg.norm(flat.tip_position - cold.tip_position) < 2e-3


def test_compressive_load_past_buckling_follows_the_bent_branch():
    # F_z = -1 N exceeds π² EI / 4L² ≈ 0.86 N: the straight start stalls, the load ramp finds the bent branch
    tau, F = np.array([5.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])
    assert -F[2] > np.pi**2 * ROBOT.EI / (4 * ROBOT.length**2)
    shape = prbm.solve_forward(ROBOT, tau, tip_force=F)
    assert shape.converged and "continuation" in shape.message
    assert np.max(np.abs(prbm.prb_chain(ROBOT).statics(shape.state, tau, F, derivatives=False).c)) <= 1e-9
    assert shape.tip_position[0] > 0.05                     # bent toward tendon 0, far past the linear range


# --- inverse -------------------------------------------------------------------------------------------
def test_forward_inverse_round_trip():
    tau, F = np.array([2.0, 0.0, 0.5, 0.0]), np.array([0.1, -0.05, 0.03])
    truth = prbm.solve_forward(ROBOT, tau, tip_force=F)
    est = prbm.estimate_tip_force(ROBOT, tau, truth.at(np.linspace(0, ROBOT.length, 30)))
    assert est.converged and est.shape.model == "prbm" and est.n_points == 30
    np.testing.assert_allclose(est.force, F, atol=1e-6)
    assert est.residual < 1e-7 and est.covariance.shape == (3, 3)
    # a partial view (base to 80 % of the length) still pins the force; the warm start saves iterations
    partial = truth.at(np.linspace(0, 0.8 * ROBOT.length, 25))
    est2 = prbm.estimate_tip_force(ROBOT, tau, partial, warm_start=est)
    assert est2.converged and est2.iterations <= est.iterations
    np.testing.assert_allclose(est2.force, F, atol=1e-5)


def test_noisy_points_give_a_bounded_estimate_with_covariance():
    tau, F = np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.08, 0.0])
    truth = prbm.solve_forward(ROBOT, tau, tip_force=F)
    rng = np.random.default_rng(5)
    pts = truth.at(np.linspace(0, ROBOT.length, 40)) + rng.normal(0, 2e-4, (40, 3))
    pts[0] = 0.0
    est = prbm.estimate_tip_force(ROBOT, tau, pts)
    assert est.converged
    assert 1e-4 < est.residual < 4e-4
    assert np.all(np.isfinite(est.std)) and np.all(est.std > 0)
    assert abs(est.force[1] - F[1]) < 4 * est.std[1] + 1e-3


def test_lateral_force_from_cosserat_points():
    tau, F = np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.06, -0.04, 0.0])
    truth = cosserat.solve_forward(SLENDER, tau * 0.5, tip_force=F * 0.5)
    est = prbm.estimate_tip_force(SLENDER, tau * 0.5, truth.at(np.linspace(0, SLENDER.length, 40)), n_joints=12)
    assert est.converged
    np.testing.assert_allclose(est.force[:2], 0.5 * F[:2], atol=2e-3)


# --- bad input -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"model": "rod"}, "robot"),
    ({"tensions": [1.0, 0.0, 0.0]}, "tensions"),
    ({"tensions": [1.0, -0.1, 0.0, 0.0]}, "tensions"),
    ({"tensions": [np.nan, 0.0, 0.0, 0.0]}, "tensions"),
    ({"tip_force": (0.0, 0.1)}, "tip_force"),
    ({"tip_force": (0.0, np.inf, 0.0)}, "tip_force"),
    ({"tip_moment": (0.0, 0.1)}, "tip_moment"),
    ({"n_joints": 0}, "n_joints"),
    ({"n_joints": 2.5}, "n_joints"),
    ({"n_joints": True}, "n_joints"),
    ({"torsion": "yes"}, "torsion"),
    ({"routing_gap": 0.0}, "routing_gap"),
    ({"routing_gap": "wide"}, "routing_gap"),
    ({"warm_start": np.zeros(5)}, "warm_start"),
])
def test_forward_rejects_bad_input(kwargs, match):
    args = {"model": ROBOT, "tensions": [1.0, 0.0, 0.0, 0.0]} | kwargs
    with pytest.raises(ValueError, match=match):
        prbm.solve_forward(**args)


@pytest.mark.parametrize("points, match", [
    (np.zeros((10, 2)), "points"),
    (np.zeros((2, 3)), "at least 3"),
    (np.full((10, 3), np.nan), "finite"),
    (np.linspace((0.0, 0.0, 0.1), (0.0, 0.0, 0.15), 10), "base"),
    ("points", "points"),
])
def test_inverse_rejects_bad_points(points, match):
    with pytest.raises(ValueError, match=match):
        prbm.estimate_tip_force(ROBOT, [1.0, 0.0, 0.0, 0.0], points)


def test_inverse_rejects_foreign_warm_starts_and_bad_chains():
    pts = np.linspace((0.0, 0.0, 0.0), (0.0, 0.0, 0.15), 10)
    cosserat_shape = cosserat.solve_forward(ROBOT, [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="warm_start"):
        prbm.estimate_tip_force(ROBOT, [1.0, 0.0, 0.0, 0.0], pts, warm_start=cosserat_shape)
    other = prbm.solve_forward(ROBOT, [1.0, 0.0, 0.0, 0.0], n_joints=4)
    with pytest.raises(ValueError, match="warm_start"):
        prbm.estimate_tip_force(ROBOT, [1.0, 0.0, 0.0, 0.0], pts, warm_start=other)
    with pytest.raises(ValueError, match="routing_gap"):
        PRBChain(ROBOT, 4, routing_gap=1.5)
    with pytest.raises(ValueError, match="robot"):
        prbm.estimate_tip_force(None, [1.0, 0.0, 0.0, 0.0], pts)


# --- compare registry ----------------------------------------------------------------------------------
def test_registered_as_the_prbm_compare_method():
    from compare import registry
    from compare.methods.physics import PhysicsMethod
    assert "prbm" in registry.available_methods()
    method = registry.create_method("prbm")
    assert isinstance(method, PhysicsMethod) and method.family == "physics"
    tau, F = np.array([1.0, 0.0, 0.2, 0.0]), np.array([0.02, 0.03, 0.0])
    truth = prbm.solve_forward(ROBOT, tau, tip_force=F)
    est = cosserat.estimate_tip_force(cosserat.build_model(method.model, ROBOT), tau,
                                      truth.at(np.linspace(0, ROBOT.length, 20)))
    assert est.converged and est.shape.model == "prbm"
    np.testing.assert_allclose(est.force, F, atol=1e-6)
