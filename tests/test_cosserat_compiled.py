"""The compiled backend of the shooting problem: same model and same outputs as the VM backend.

Nothing here compiles. The library's pieces (cosserat.codegen) are checked uncompiled (on CasADi's VM)
against cosserat.rod and against finite differences, their chaining (cosserat.compiled) against the VM
ShootingProblem at a few RK4 steps, a change of the rod law against both backends and the cache key, and
the compiled library itself only when it is already cached (``python -m cosserat.compiled`` builds it).
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import cosserat
from cosserat import codegen, compiled, rod
from cosserat.shooting import ShootingProblem

ROBOT = cosserat.TendonRobot(gravity=(0.0, 0.0, 9.81))
BLOCK_SETS = [("x",), ("x", "force"), ("x", "tensions"), ("tensions", "x", "moment"), ("force",),
              ("moment", "tensions")]


def _loads(seed=0, n=4):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.05])
    return x, rng.uniform(0.0, 3.0, n), rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.002


def _pieces(n=4):
    return compiled.library_pieces(n, None)


def _state(rng):
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    v = np.array([0.0, 0.0, 1.0]) + 0.01 * rng.normal(size=3)
    return np.concatenate([rng.normal(size=3) * 0.05, R.ravel(), v, 10.0 * rng.normal(size=3)])


# --- pieces ---------------------------------------------------------------------------------------------
def test_parameter_vector_holds_the_robot_constants():
    c = codegen.parameter_vector(ROBOT, 20)
    assert c.shape == (11 + 2 * ROBOT.n_tendons,)
    np.testing.assert_allclose(c[0:3], np.diag(ROBOT.Kse))
    np.testing.assert_allclose(c[3:6], np.diag(ROBOT.Kbt))
    np.testing.assert_allclose(c[6:9], ROBOT.weight_per_length)
    assert c[9] == ROBOT.length and c[10] == pytest.approx(ROBOT.length / 20)
    np.testing.assert_allclose(c[11:].reshape(-1, 2), ROBOT.tendon_offsets[:, :2])


@pytest.mark.parametrize("robot", [ROBOT, cosserat.TendonRobot(n_tendons=3, tendon_offset=0.004, radius=0.006,
                                                                gravity=(1.0, -2.0, 0.5))])
def test_pieces_reproduce_cosserat_rod(robot):
    problem = compiled.CompiledShootingProblem(robot, 5, None)
    assert compiled.check_against_rod(problem, seed=3) < 1e-12


def test_sensitivity_pieces_match_finite_differences():
    e, rng, eps = _pieces(), np.random.default_rng(1), 1e-6
    c = codegen.parameter_vector(ROBOT, 20)
    y, tau = _state(rng), rng.uniform(0.5, 3.0, 4)
    S = rng.normal(size=(18, 6))
    f, Sd = (np.asarray(a) for a in e["dx"](y, S, tau, c))
    fd = [(np.asarray(e["d0"](y + eps * S[:, j], tau, c)) - np.asarray(e["d0"](y - eps * S[:, j], tau, c)))
          / (2 * eps) for j in range(6)]
    np.testing.assert_allclose(f.ravel(), np.asarray(e["d0"](y, tau, c)).ravel(), rtol=1e-14)
    np.testing.assert_allclose(Sd, np.hstack(fd), rtol=1e-5, atol=1e-5 * np.max(np.abs(Sd)))
    St = rng.normal(size=(18, 4))
    _, Std = (np.asarray(a) for a in e["dt"](y, St, tau, c))
    for j in range(4):
        dtau = np.eye(4)[j]
        fd = (np.asarray(e["d0"](y + eps * St[:, j], tau + eps * dtau, c))
              - np.asarray(e["d0"](y - eps * St[:, j], tau - eps * dtau, c))) / (2 * eps)
        np.testing.assert_allclose(Std[:, j], fd.ravel(), rtol=1e-5, atol=1e-5 * np.max(np.abs(Std)))


def test_rk4_step_is_the_classical_scheme_and_its_derivative():
    e, rng = _pieces(), np.random.default_rng(2)
    c = codegen.parameter_vector(ROBOT, 10)
    y, tau, h = _state(rng), rng.uniform(0.5, 3.0, 4), c[10]
    f = lambda y_: np.asarray(e["d0"](y_, tau, c)).ravel()  # noqa: E731
    k1 = f(y)
    k2 = f(y + 0.5 * h * k1)
    k3 = f(y + 0.5 * h * k2)
    k4 = f(y + h * k3)
    want = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(np.asarray(e["rk4_0"](y, tau, c)).ravel(), want, rtol=1e-13, atol=1e-15)
    S = rng.normal(size=(18, 6))
    y1, S1 = (np.asarray(a) for a in e["rk4_x"](y, S, tau, c))
    eps = 1e-6
    fd = [(np.asarray(e["rk4_0"](y + eps * S[:, j], tau, c)) - np.asarray(e["rk4_0"](y - eps * S[:, j], tau, c)))
          / (2 * eps) for j in range(6)]
    np.testing.assert_allclose(S1, np.hstack(fd), rtol=1e-5, atol=1e-6 * np.max(np.abs(S1)))
    np.testing.assert_allclose(y1.ravel(), want, rtol=1e-13, atol=1e-15)


# --- chaining: uncompiled pieces against the VM ShootingProblem ----------------------------------------
@pytest.fixture(scope="module")
def pair():
    robot = ROBOT
    return compiled.CompiledShootingProblem(robot, 3, None), ShootingProblem(robot, 3)


def _assert_same(got, want, tol=1e-12):
    assert len(got) == len(want)
    for a, b in zip(got, want):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol * max(1.0, float(np.max(np.abs(b)))))


def test_chain_evaluate_and_residual_jacobian_match_vm(pair):
    fast, vm = pair
    np.testing.assert_array_equal(fast.s, vm.s)
    for seed in range(3):
        args = _loads(seed)
        _assert_same(fast.evaluate(*args), vm.evaluate(*args))
        _assert_same(fast.residual_jacobian(*args), vm.residual_jacobian(*args))


@pytest.mark.parametrize("wrt", BLOCK_SETS)
def test_chain_jacobians_match_vm_for_every_block_order(pair, wrt):
    fast, vm = pair
    args = _loads(7)
    _assert_same(fast.jacobian(wrt)(*args), vm.jacobian(wrt)(*args))


def test_unknown_jacobian_block_is_rejected(pair):
    with pytest.raises(ValueError, match="unknown Jacobian block"):
        pair[0].jacobian(("x", "stiffness"))


def test_bad_problem_arguments_are_rejected():
    with pytest.raises(ValueError, match="n_steps"):
        compiled.CompiledShootingProblem(ROBOT, 1, None)
    with pytest.raises(ValueError, match="robot"):
        compiled.CompiledShootingProblem("robot", 5, None)


# --- the NumPy calling convention -------------------------------------------------------------------------
def test_numpy_function_returns_fresh_arrays_shaped_like_dm():
    a, b = ca.SX.sym("a", 3), ca.SX.sym("b", 2, 2)
    f = ca.Function("f", [a, b], [ca.densify(a * 2), b @ b])
    g = compiled.NumpyFunction(f)
    B = np.array([[1.0, 2.0], [3.0, 4.0]])
    o1, o2 = g(np.arange(3.0), B)
    assert o1.shape == (3, 1) and o2.shape == (2, 2)
    np.testing.assert_array_equal(o1.ravel(), [0.0, 2.0, 4.0])
    np.testing.assert_array_equal(o2, B @ B)
    p1, _ = g(np.ones(3), B)
    np.testing.assert_array_equal(o1.ravel(), [0.0, 2.0, 4.0])  # the first result is not overwritten
    np.testing.assert_array_equal(p1.ravel(), [2.0, 2.0, 2.0])
    for same in ([0.0, 1.0, 2.0], np.arange(3.0)[:, None], ca.DM([0.0, 1.0, 2.0])):   # lists, columns, DM
        np.testing.assert_array_equal(g(same, B)[0], o1)
    q1, _ = g(np.ones(3), B)                  # same arguments again: the same values, in fresh arrays
    np.testing.assert_array_equal(q1, p1)
    assert q1 is not p1 and not np.shares_memory(q1, p1)
    q1[:] = -1.0
    np.testing.assert_array_equal(g(np.ones(3), B)[0].ravel(), [2.0, 2.0, 2.0])
    np.testing.assert_array_equal(g(np.ones(3), 2 * B)[1], 4 * B @ B)   # one argument changed
    sym = g(ca.MX.sym("a", 3), B)  # symbolic arguments go to the casadi.Function
    assert isinstance(sym[0], ca.MX)
    with pytest.raises(RuntimeError):
        g(np.ones(4), B)


def test_numpy_function_rejects_sparse_outputs():
    a = ca.SX.sym("a", 3)
    with pytest.raises(ValueError, match="dense"):
        compiled.NumpyFunction(ca.Function("f", [a], [ca.SX(3, 3)]))


# --- backend selection (never compiles) ------------------------------------------------------------------
def test_backend_name_is_validated(monkeypatch):
    monkeypatch.setenv("SOFTFORCE_BACKEND", "gpu")
    with pytest.raises(ValueError, match="SOFTFORCE_BACKEND"):
        compiled.backend_name()
    monkeypatch.setenv("SOFTFORCE_BACKEND", " VM ")
    assert compiled.backend_name() == "vm"


def test_vm_backend_and_auto_without_cache_use_the_vm(monkeypatch, tmp_path):
    def no_build(*_a, **_k):
        raise AssertionError("must not compile")

    monkeypatch.setattr(compiled, "build_library", no_build)
    monkeypatch.setenv("SOFTFORCE_CACHE", str(tmp_path))
    monkeypatch.setenv("SOFTFORCE_BACKEND", "vm")
    assert compiled.compiled_problem(ROBOT, 20) is None
    monkeypatch.setenv("SOFTFORCE_BACKEND", "auto")
    assert compiled.compiled_problem(ROBOT, 20) is None   # under pytest, auto never compiles
    assert not any(tmp_path.rglob("*.so"))


def test_build_without_a_compiler_fails_clearly(monkeypatch, tmp_path):
    monkeypatch.setenv("SOFTFORCE_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    codegen._source.cache_clear()
    try:
        assert codegen.library_path(4).parent == tmp_path / "casadi"
        with pytest.raises(RuntimeError, match="not found"):
            codegen.build_library(4)
        monkeypatch.setenv("SOFTFORCE_BACKEND", "compiled")
        with pytest.raises(RuntimeError, match="not found"):
            compiled.compiled_problem(ROBOT, 20)
    finally:
        codegen._source.cache_clear()


def test_piece_names_are_the_library_functions():
    names = [fn.name() for fn in codegen.library_functions(3)]
    assert names == [f"sfc3_{p}" for p in codegen.PIECES]


def test_library_is_found_by_its_expression_hash_without_generating_c(monkeypatch, tmp_path):
    monkeypatch.setenv("SOFTFORCE_CACHE", str(tmp_path))
    path = codegen.library_path(4)
    assert path.parent == tmp_path / "casadi" and not path.exists()
    assert codegen.expression_digest(4)[:8] != codegen.expression_digest(3)[:8]
    path.parent.mkdir(parents=True)
    path.write_bytes(b"")                       # stands in for a built library

    def no_source(_n):
        raise AssertionError("finding the library must not generate its C source")

    monkeypatch.setattr(codegen, "_source", no_source)
    assert codegen.library_path(4) == path
    assert codegen.build_library(4) == path    # cached: nothing to compile
    monkeypatch.setenv("CC", "clang")           # another compiler: another library
    assert codegen.library_path(4) != path


# --- one rod law for both backends -------------------------------------------------------------------------
@pytest.fixture
def fresh_pieces():
    """Clears the caches of generated pieces around a test that changes the rod law."""
    def clear():
        codegen.expression_digest.cache_clear()
        codegen._source.cache_clear()
        compiled.library_pieces.cache_clear()
    clear()
    yield
    clear()


def test_a_changed_rod_law_reaches_both_backends_and_the_cache_key(monkeypatch, fresh_pieces):
    robot = cosserat.TendonRobot(gravity=(0.0, 0.0, 9.81))
    stiffer = cosserat.TendonRobot(youngs_modulus=2.0 * robot.youngs_modulus, gravity=robot.gravity)
    args = _loads(5)
    want = ShootingProblem(stiffer, 3)          # the unchanged law on a robot twice as stiff
    old_r = np.asarray(ShootingProblem(robot, 3).evaluate(*args)[0])
    key = codegen.library_path(4)
    law = rod.elastic_loads
    monkeypatch.setattr(rod, "elastic_loads", lambda p, v, u: tuple(2.0 * a for a in law(p, v, u)))
    codegen.expression_digest.cache_clear()
    vm, fast = ShootingProblem(robot, 3), compiled.CompiledShootingProblem(robot, 3, None)
    assert np.max(np.abs(np.asarray(vm.evaluate(*args)[0]) - old_r)) > 1e-3   # the change matters
    for problem in (vm, fast):
        _assert_same(problem.evaluate(*args), want.evaluate(*args), 1e-11)
        _assert_same(problem.residual_jacobian(*args), want.residual_jacobian(*args), 1e-11)
        _assert_same(problem.jacobian(("x", "tensions"))(*args), want.jacobian(("x", "tensions"))(*args), 1e-11)
    assert compiled.check_against_rod(fast) < 1e-12     # no stale copy for the self-check to catch
    assert codegen.library_path(4) != key                # a changed law is a new library, built afresh


# --- the compiled library (only when already cached) ------------------------------------------------------
def _cached_library():
    path = codegen.library_path(4)
    if not path.exists():
        pytest.skip(f"compiled library not cached ({path}); build it with `python -m cosserat.compiled`")
    return path


def test_compiled_library_matches_vm_at_default_steps():
    path = _cached_library()
    fast, vm = compiled.CompiledShootingProblem(ROBOT, 20, path), ShootingProblem(ROBOT, 20)
    assert compiled.check_against_rod(fast) < 1e-12
    for seed in range(2):
        args = _loads(seed)
        _assert_same(fast.evaluate(*args), vm.evaluate(*args), 1e-10)
        _assert_same(fast.residual_jacobian(*args), vm.residual_jacobian(*args), 1e-10)
        for wrt in (("x", "force"), ("tensions", "x", "moment")):
            _assert_same(fast.jacobian(wrt)(*args), vm.jacobian(wrt)(*args), 1e-10)


def test_solvers_agree_across_backends(monkeypatch):
    _cached_library()
    from cosserat.shooting import shooting_problem

    robot = cosserat.TendonRobot()
    tau, F = np.array([2.0, 0.3, 0.0, 0.5]), np.array([0.05, -0.04, 0.02])
    out = {}
    for name in ("vm", "compiled"):
        monkeypatch.setenv("SOFTFORCE_BACKEND", name)
        shooting_problem.cache_clear()
        try:
            problem = shooting_problem(robot)
            assert (getattr(problem, "backend", "vm") == "compiled") == (name == "compiled")
            shape = cosserat.solve_forward(robot, tau, tip_force=F)
            est = cosserat.estimate_tip_force(robot, tau, shape.at(np.linspace(0, robot.length, 25)))
            out[name] = (shape, est)
        finally:
            shooting_problem.cache_clear()
    (s_vm, e_vm), (s_c, e_c) = out["vm"], out["compiled"]
    assert s_vm.converged and s_c.converged and e_vm.converged and e_c.converged
    np.testing.assert_allclose(s_c.positions, s_vm.positions, atol=1e-12)
    np.testing.assert_allclose(e_c.force, e_vm.force, atol=1e-8)
    np.testing.assert_allclose(e_c.force, F, atol=1e-6)
