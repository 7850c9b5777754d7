"""Forward statics of the Cosserat rod against analytic limits and equilibrium."""
import numpy as np
import pytest

import cosserat
from cosserat import TendonRobot, solve_forward

ROBOT = TendonRobot()


def skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def composite_loads(robot, shape):
    """Independent NumPy evaluation of the composite section loads n, m (B frame) at every node."""
    n_out, m_out = [], []
    for R, w in zip(shape.rotations, shape.strains):
        v, u = w[:3], w[3:]
        nb = robot.Kse @ (v - np.array([0, 0, 1.0]))
        mb = robot.Kbt @ u
        for tau, r in zip(shape.tensions, robot.tendon_offsets):
            q = v + np.cross(u, r)
            t = q / np.linalg.norm(q)
            nb = nb + tau * t
            mb = mb + tau * np.cross(r, t)
        n_out.append(R @ nb)
        m_out.append(R @ mb)
    return np.array(n_out), np.array(m_out)


def test_single_tendon_is_an_exact_circular_arc():
    tau = 1.5
    shape = solve_forward(ROBOT, [tau, 0, 0, 0])
    assert shape.converged
    u = tau * ROBOT.tendon_offset / ROBOT.EI           # κ = τ d / EI
    stretch = 1.0 - tau / ROBOT.EA                      # the tendon also compresses the rod
    s = shape.s
    expected = np.stack([stretch * (1 - np.cos(u * s)) / u, 0 * s, stretch * np.sin(u * s) / u], axis=1)
    np.testing.assert_allclose(shape.positions, expected, atol=1e-9)
    np.testing.assert_allclose(shape.strains[:, 4], u, rtol=1e-9)


def test_large_deflection_cantilever_bisshopp_drucker():
    # slender rod (shear and extension negligible): α = P L² / EI = 2 gives tip deflection 0.4934 L
    robot = TendonRobot(length=1.0, radius=0.002, youngs_modulus=2e9, tendon_offset=0.0015)
    P = 2.0 * robot.EI / robot.length**2
    shape = solve_forward(robot, np.zeros(4), tip_force=(P, 0, 0), n_steps=40)
    assert shape.converged
    assert shape.tip_position[0] / robot.length == pytest.approx(0.4934, abs=5e-4)


def test_equilibrium_of_every_distal_part():
    F, M = np.array([0.12, -0.07, 0.05]), np.array([0.002, 0.001, -0.001])
    tau = np.array([2.0, 0.5, 0.0, 1.0])
    shape = solve_forward(ROBOT, tau, tip_force=F, tip_moment=M)
    assert shape.converged
    n, m = composite_loads(ROBOT, shape)
    np.testing.assert_allclose(n, np.tile(F, (len(n), 1)), atol=1e-8)
    lever = shape.positions[-1] - shape.positions
    np.testing.assert_allclose(m, M + np.cross(lever, F), atol=1e-8)


def test_equilibrium_with_gravity():
    robot = TendonRobot(gravity=(9.81, 0.0, 0.0))
    shape = solve_forward(robot, [0, 0, 1.0, 0], tip_force=(0.02, 0.0, 0.0))
    assert shape.converged
    n, _ = composite_loads(robot, shape)
    w = robot.weight_per_length
    expected = np.array([0.02, 0, 0]) + (robot.length - shape.s)[:, None] * w   # n(s) = F + ∫_s^L f
    np.testing.assert_allclose(n, expected, atol=1e-6)   # RK4 truncation, weight is 0.5 N


def test_gravity_sag_matches_small_deflection_beam():
    robot = TendonRobot(youngs_modulus=1e8, gravity=(9.81, 0.0, 0.0))
    shape = solve_forward(robot, np.zeros(4))
    w = robot.density * robot.area * 9.81
    bending = w * robot.length**4 / (8 * robot.EI)      # Euler–Bernoulli cantilever under uniform load
    shear = w * robot.length**2 / (2 * robot.GA)         # Timoshenko shear term (the model shears)
    assert shape.tip_position[0] == pytest.approx(bending + shear, rel=2e-3)
    assert abs(shape.tip_position[0] - bending) > abs(shape.tip_position[0] - bending - shear)


def test_opposite_tendons_mirror_and_neighbours_rotate():
    a = solve_forward(ROBOT, [2.0, 0, 0, 0]).positions
    b = solve_forward(ROBOT, [0, 0, 2.0, 0]).positions
    c = solve_forward(ROBOT, [0, 2.0, 0, 0]).positions
    np.testing.assert_allclose(b, a * np.array([-1, 1, 1]), atol=1e-12)
    np.testing.assert_allclose(c, a[:, [1, 0, 2]], atol=1e-12)


def test_warm_start_reaches_the_same_equilibrium_faster():
    F = np.array([0.2, 0.1, -0.1])
    cold = solve_forward(ROBOT, [1, 0, 0, 2], tip_force=F)
    warm = solve_forward(ROBOT, [1, 0, 0, 2], tip_force=F * 1.02, warm_start=cold)
    ref = solve_forward(ROBOT, [1, 0, 0, 2], tip_force=F * 1.02)
    assert warm.converged and warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.positions, ref.positions, atol=1e-10)


def test_interpolation_hits_nodes_and_stays_on_the_arc():
    shape = solve_forward(ROBOT, [1.0, 0, 0, 0])
    np.testing.assert_allclose(shape.at(shape.s), shape.positions, atol=1e-15)
    u = ROBOT.tendon_offset / ROBOT.EI
    s = np.linspace(0, ROBOT.length, 97)
    pts = shape.at(s)
    centre = np.array([(1 - 1 / ROBOT.EA) / u, 0, 0])
    radius = np.linalg.norm(pts - centre, axis=1)
    np.testing.assert_allclose(radius, radius[0], rtol=1e-7)
    with pytest.raises(ValueError, match="s must lie"):
        shape.at([ROBOT.length * 1.1])


def test_iteration_limit_is_reported_not_hidden():
    shape = solve_forward(ROBOT, np.zeros(4), tip_force=(0.6, 0.3, 0.0), max_iterations=1)
    assert not shape.converged
    assert "iteration limit" in shape.message


@pytest.mark.parametrize("kwargs, match", [
    (dict(length=-1), "length"), (dict(radius=0), "radius"), (dict(youngs_modulus=np.nan), "youngs_modulus"),
    (dict(poisson_ratio=0.5), "poisson_ratio"), (dict(density=-1), "density"),
    (dict(tendon_offset=0), "tendon_offset"), (dict(n_tendons=0), "n_tendons"),
    (dict(gravity=(0, np.inf, 0)), "gravity"), (dict(gravity=(0, 1)), "gravity"),
])
def test_robot_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TendonRobot(**kwargs)


def test_tendons_run_inside_the_rod_and_stiffness_is_derived():
    with pytest.raises(ValueError, match=r"tendon_offset \(0.01 m\) must be smaller than radius \(0.002 m\)"):
        TendonRobot(radius=0.002, tendon_offset=0.01)
    robot = TendonRobot(radius=0.012, tendon_offset=0.01)
    assert robot.GJ == pytest.approx(robot.shear_modulus * 2 * robot.second_moment)
    np.testing.assert_allclose(np.diag(robot.Kse), [robot.GA, robot.GA, robot.EA])
    np.testing.assert_allclose(robot.tendon_offsets[1], [0, 0.01, 0], atol=1e-15)


@pytest.mark.parametrize("tensions, force, match", [
    ([1, 0, 0], (0, 0, 0), "tensions"), ([1, -1, 0, 0], (0, 0, 0), ">= 0"),
    ([np.nan, 0, 0, 0], (0, 0, 0), "finite"), ([0, 0, 0, 0], (0, 0), "tip_force"),
    ([0, 0, 0, 0], (np.inf, 0, 0), "tip_force"),
])
def test_bad_forward_input(tensions, force, match):
    with pytest.raises(ValueError, match=match):
        solve_forward(ROBOT, tensions, tip_force=force)


def test_robot_kwargs_round_trip():
    assert TendonRobot(**ROBOT.kwargs()) == ROBOT
    assert cosserat.TendonRobot is TendonRobot
