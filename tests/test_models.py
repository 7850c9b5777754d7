"""The model registry and the one call shape: build_model, immutable models, solve_forward / estimate_tip_force
on any model, TendonRobot.from_dict, and the shared damped least-squares step."""
import numpy as np
import pytest

import cosserat
from cosserat import TendonRobot, build_model, estimate_tip_force, pcc, prbm, solve_forward
from cosserat.estimation import estimate
from cosserat.newton import damped_step

ROBOT = TendonRobot()
TAU = np.array([1.0, 0.0, 0.4, 0.0])
F = np.array([0.03, -0.02, 0.01])


@pytest.mark.parametrize("name, options, cls", [("cosserat", {"n_steps": 12}, cosserat.CosseratModel),
                                                ("pcc", {"n_segments": 3}, cosserat.PCCModel),
                                                ("prbm", {"n_joints": 6, "torsion": False}, cosserat.PRBModel)])
def test_build_model_by_name_gives_an_immutable_model_with_its_discretisation(name, options, cls):
    model = build_model(name, ROBOT, **options)
    assert isinstance(model, cls) and model.name == name and model.robot is ROBOT
    assert {k: model.discretisation[k] for k in options} == options
    assert model == build_model(name, ROBOT, **options) and hash(model) == hash(build_model(name, ROBOT, **options))
    assert model != build_model(name, TendonRobot(youngs_modulus=2e6), **options)
    for attr in ("robot", *options, "brand_new"):
        with pytest.raises(AttributeError, match="immutable"):
            setattr(model, attr, None)
    with pytest.raises(ValueError):
        model.s_nodes[0] = 1.0                               # its node arc lengths are read-only too


def test_unknown_names_and_options_are_refused_naming_the_choices():
    with pytest.raises(ValueError, match=r"cosserat.*pcc.*prbm"):
        build_model("fem", ROBOT)
    with pytest.raises(ValueError, match=r"no option n_joints; its options are n_segments"):
        build_model("pcc", ROBOT, n_joints=4)
    with pytest.raises(ValueError, match="robot"):
        build_model("pcc", {"length": 0.1})
    with pytest.raises(ValueError, match="n_segments"):
        build_model("pcc", ROBOT, n_segments=2.5)


@pytest.mark.parametrize("name, module, options", [("cosserat", cosserat, {"n_steps": 12}),
                                                   ("pcc", pcc, {"n_segments": 3}),
                                                   ("prbm", prbm, {"n_joints": 6})])
def test_every_entry_point_gives_the_same_numbers_for_a_model_or_a_robot_with_options(name, module, options):
    model = build_model(name, ROBOT, **options)
    a = solve_forward(model, TAU, F)                       # the generic entry: any model
    b = module.solve_forward(ROBOT, TAU, F, **options)     # the model's module with a robot
    c = module.solve_forward(model, TAU, F)                # ... or with its model
    d = model.solve(TAU, F)
    assert a.model == name and a.converged
    for other in (b, c, d):
        np.testing.assert_array_equal(other.positions, a.positions)
    pts = a.at(np.linspace(0.0, ROBOT.length, 25))
    e1 = estimate_tip_force(model, TAU, pts)
    e2 = module.estimate_tip_force(ROBOT, TAU, pts, **options)
    e3 = estimate(model, TAU, pts)                          # the model is the estimator's side as it is
    assert e1.converged and e1.shape.model == name
    np.testing.assert_array_equal(e1.force, e2.force)
    np.testing.assert_array_equal(e1.force, e3.force)
    tol = 1e-5 if name == "pcc" else 1e-6                   # PCC: the axial force is nearly invisible to it
    np.testing.assert_allclose(e1.force[:2], F[:2], atol=tol)
    warm = estimate_tip_force(model, TAU, pts, warm_start=e1)
    assert warm.converged and np.allclose(warm.force, e1.force, atol=1e-6)


def test_options_are_keyword_only_and_data_positional():
    with pytest.raises(TypeError):
        solve_forward(ROBOT, TAU, F, None, None)             # warm_start is not positional
    with pytest.raises(TypeError):
        pcc.solve_forward(ROBOT, TAU, F, None, 4)            # n_segments is not positional
    with pytest.raises(TypeError):
        estimate_tip_force(ROBOT, TAU, np.zeros((5, 3)), None)
    M = np.array([0.0, 0.0, 2e-3])
    twisted = solve_forward(ROBOT, TAU, F, M)                 # the tip moment is data: 4th positional
    assert twisted.converged and np.allclose(twisted.tip_moment, M)
    chain = prbm.solve_forward(ROBOT, TAU, F, M, n_joints=6)
    assert chain.converged and np.allclose(chain.tip_moment, M)


def test_the_pcc_model_refuses_a_tip_moment_it_cannot_carry():
    assert pcc.solve_forward(ROBOT, TAU, F, np.zeros(3)).converged           # a zero moment is no moment
    with pytest.raises(ValueError, match="tip_moment"):
        pcc.solve_forward(ROBOT, TAU, F, (0.0, 0.0, 1e-3))


def test_a_model_with_a_discretisation_keyword_or_of_another_kind_is_refused():
    model = build_model("prbm", ROBOT, n_joints=6)
    with pytest.raises(ValueError, match="n_joints"):
        prbm.estimate_tip_force(model, TAU, np.zeros((5, 3)), n_joints=8)
    with pytest.raises(ValueError, match="prbm model"):
        pcc.solve_forward(model, TAU)
    with pytest.raises(ValueError, match="n_steps"):
        solve_forward(model, TAU, n_steps=10)
    with pytest.raises(ValueError, match="robot"):
        solve_forward("rod", TAU)


def test_estimator_of_a_name_is_the_estimator_of_that_model():
    truth = pcc.solve_forward(ROBOT, TAU, F)
    pts = truth.at(np.linspace(0.0, ROBOT.length, 25))
    est = cosserat.estimator_of("pcc")(ROBOT, TAU, pts)
    np.testing.assert_array_equal(est.force, estimate_tip_force(build_model("pcc", ROBOT), TAU, pts).force)
    with pytest.raises(ValueError, match="model must be one of"):
        cosserat.estimator_of("fem")


# --- TendonRobot.from_dict -----------------------------------------------------------------------------------
def test_from_dict_inverts_kwargs_and_takes_json_lists():
    robot = TendonRobot(length=0.2, gravity=(0.0, 0.0, 9.81))
    assert TendonRobot.from_dict(robot.kwargs()) == robot                  # kwargs() holds gravity as a list
    assert TendonRobot.from_dict({"length": 0.2, "radius": 0.01, "youngs_modulus": 1e6}).n_tendons == 4


@pytest.mark.parametrize("robot, match", [
    ({"length": 0.2, "radius": 0.01, "youngs_modulus": 1e6, "modulus": 1.0}, r"unknown key\(s\) modulus"),
    ({"length": 0.2, "radius": 0.01}, r"missing key\(s\) youngs_modulus"),
    ({"length": 0.2, "radius": 0.01, "E": 1.0}, r"unknown key\(s\) E; missing key\(s\) youngs_modulus"),
    ([0.2, 0.01], "must be a dict"),
    ({"length": -0.2, "radius": 0.01, "youngs_modulus": 1e6}, "length"),
])
def test_from_dict_names_what_is_wrong(robot, match):
    with pytest.raises(ValueError, match=match):
        TendonRobot.from_dict(robot)


# --- the damped least-squares step ---------------------------------------------------------------------------
def test_damped_step_is_the_levenberg_and_the_marquardt_step_batched():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(4, 7, 3))
    r = rng.normal(size=(4, 7))
    H, g = J.transpose(0, 2, 1) @ J, np.einsum("sij,si->sj", J, r)
    lam = np.array([1e-3, 0.1, 1.0, 10.0])
    scale = np.array([1.0, 2.0, 0.5])
    for s in range(4):
        lev = np.linalg.solve(H[s] + lam[s] * np.diag(scale), g[s])
        mar = np.linalg.solve(H[s] + lam[s] * np.diag(np.diag(H[s])) + 1e-9 * np.eye(3), g[s])
        np.testing.assert_allclose(damped_step(H[s], g[s], lam[s], scale), lev, rtol=1e-12)
        np.testing.assert_allclose(damped_step(H, g[..., None], lam, jitter=1e-9)[s, :, 0], mar, rtol=1e-10)
    # no damping: the Gauss-Newton step, the least-squares solution of J d = r
    d = damped_step(H[0], g[0], 0.0, scale)
    np.testing.assert_allclose(d, np.linalg.lstsq(J[0], r[0], rcond=None)[0], rtol=1e-10)
    # heavy damping shrinks the step toward the scaled gradient direction
    big = damped_step(H[0], g[0], 1e8, scale)
    np.testing.assert_allclose(big * 1e8, g[0] / scale, rtol=1e-4)
    before = H.copy()
    damped_step(H, g[..., None], lam, jitter=1e-9)
    np.testing.assert_array_equal(H, before)                                         # H itself is left as it was
