"""Hypothesis fuzzing of the numeric APIs: every option is either refused with a ValueError that names it
(and, for sizes, the memory or time it would take) or gives a result that is right or says it did not converge.
"""
import math
import os
import sys

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import cosserat
import shape
from cosserat import CalibrationFrame, PWMTensionMap, TendonRobot, calibrate_rig, pcc, prbm, solve_forward

sys.path.insert(0, os.path.dirname(__file__))
import _shape_render as R  # noqa: E402

ROBOT = TendonRobot()
TAU = [1.0, 0.0, 0.0, 0.0]
FAST = settings(max_examples=40, deadline=None)
REF = solve_forward(ROBOT, TAU, tip_force=(0.01, 0.0, 0.0))

junk = st.one_of(st.just(float("nan")), st.just(float("inf")), st.just(-float("inf")), st.text(max_size=3),
                 st.none(), st.just([1, 2]), st.booleans())


# ------------------------------------------------------------------ solver options
@FAST
@given(tol=st.one_of(st.floats(allow_nan=True, allow_infinity=True), junk))
def test_forward_tol(tol):
    if tol is None:                                             # None: the model's default, 1e-9 N
        assert solve_forward(ROBOT, TAU, tip_force=(0.01, 0, 0), tol=None).residual_norm <= 1e-9
        return
    valid = isinstance(tol, float) and math.isfinite(tol) and 1e-12 <= tol <= 1e-3
    if not valid:
        with pytest.raises(ValueError, match="tol"):
            solve_forward(ROBOT, TAU, tip_force=(0.01, 0, 0), tol=tol)
        return
    s = solve_forward(ROBOT, TAU, tip_force=(0.01, 0, 0), tol=tol)
    assert s.converged and s.residual_norm <= tol
    # a balance to tol N moves the tip by at most about tol L^2 / EI
    assert np.linalg.norm(s.tip_position - REF.tip_position) <= 10 * tol * ROBOT.length ** 2 / ROBOT.EI + 1e-9


@FAST
@given(n=st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True), junk))
def test_forward_max_iterations(n):
    valid = isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 10_000
    valid = valid or (isinstance(n, float) and n.is_integer() and 1 <= n <= 10_000)
    if not valid:
        with pytest.raises(ValueError, match="max_iterations"):
            solve_forward(ROBOT, TAU, tip_force=(0.01, 0, 0), max_iterations=n)
        return
    s = solve_forward(ROBOT, TAU, tip_force=(0.01, 0, 0), max_iterations=n)
    if s.converged:
        np.testing.assert_allclose(s.tip_position, REF.tip_position, atol=1e-8)
    else:
        assert "iteration limit" in s.message


@FAST
@given(n=st.one_of(st.integers(-10**9, 10**9).filter(lambda v: not 2 <= v <= 200), st.floats(allow_nan=True), junk))
def test_forward_n_steps_out_of_range(n):
    assume(n is not None)                                       # None: the default (test_none_is_the_default_...)
    assume(not (isinstance(n, float) and n.is_integer() and 2 <= n <= 200))
    with pytest.raises(ValueError, match=r"n_steps") as e:
        solve_forward(ROBOT, TAU, n_steps=n)
    if isinstance(n, int) and not isinstance(n, bool) and n > 200:
        assert "GB" in str(e.value) and " s " in str(e.value)


@FAST
@given(n=st.one_of(st.integers(-10**9, 10**9).filter(lambda v: not 1 <= v <= 64), st.floats(allow_nan=True), junk))
def test_pcc_n_segments_out_of_range(n):
    assume(n is not None)
    assume(not (isinstance(n, float) and n.is_integer() and 1 <= n <= 64))
    with pytest.raises(ValueError, match="n_segments") as e:
        pcc.solve_forward(ROBOT, TAU, n_segments=n)
    if isinstance(n, int) and not isinstance(n, bool) and n > 64:
        assert "GB" in str(e.value)


@FAST
@given(n=st.one_of(st.integers(-10**9, 10**9).filter(lambda v: not 1 <= v <= 100), st.floats(allow_nan=True), junk))
def test_prbm_n_joints_out_of_range(n):
    assume(n is not None)
    assume(not (isinstance(n, float) and n.is_integer() and 1 <= n <= 100))   # an integral float is a count
    with pytest.raises(ValueError, match="n_joints") as e:
        prbm.solve_forward(ROBOT, TAU, n_joints=n)
    if isinstance(n, int) and not isinstance(n, bool) and n > 100:
        assert "GB of memory" in str(e.value)


def test_none_is_the_default_discretisation_and_a_model_keeps_its_own():
    assert len(solve_forward(ROBOT, TAU, n_steps=None).s) == 21                     # 20 RK4 steps
    assert pcc.solve_forward(ROBOT, TAU, n_segments=None).state.shape == (8,)        # 4 arcs
    assert len(prbm.solve_forward(ROBOT, TAU, n_joints=None).s) == 11                 # 10 joints
    model = cosserat.build_model("pcc", ROBOT, n_segments=3)
    assert pcc.solve_forward(model, TAU).state.shape == (6,)
    with pytest.raises(ValueError, match="n_segments"):
        pcc.solve_forward(model, TAU, n_segments=5)                                 # the model has its own
    with pytest.raises(ValueError, match="pcc model"):
        prbm.solve_forward(model, TAU)                                              # not a PRB model
    assert solve_forward(model, TAU).model == "pcc"                                  # the generic entry takes any


def test_the_reported_blow_ups_are_refused_at_once():
    with pytest.raises(ValueError, match=r"n_joints must be <= 100: n_joints=300 would take about 4\d\.\d GB"):
        prbm.solve_forward(ROBOT, TAU, n_joints=300)
    with pytest.raises(ValueError, match=r"n_segments must be <= 64: n_segments=200 .* s and .* GB"):
        pcc.solve_forward(ROBOT, TAU, n_segments=200)
    with pytest.raises(ValueError, match=r"n_segments must be <= 64"):
        pcc.PCCProblem(ROBOT, 200)                                  # the problem constructor too
    with pytest.raises(ValueError, match="n_joints"):
        prbm.PRBChain(ROBOT, 300)
    with pytest.raises(ValueError, match="tol"):
        solve_forward(ROBOT, TAU, tol=float("nan"))                 # was: "no descent step" at 8e-15
    with pytest.raises(ValueError, match="n_steps"):
        cosserat.solve_plane_contact(ROBOT, [3.0, 0, 0, 0], (0.02, 0, 0.14), (-1.0, 0, 0), 0.5, n_steps=10**5)


@FAST
@given(tol=st.one_of(st.floats(allow_nan=True, allow_infinity=True), junk), which=st.sampled_from(["pcc", "prbm"]))
def test_pcc_and_prbm_tol(tol, which):
    solve = pcc.solve_forward if which == "pcc" else prbm.solve_forward
    valid = isinstance(tol, float) and math.isfinite(tol) and 1e-12 <= tol <= 1e-3
    if tol is None:                                             # None: the model's default
        s = solve(ROBOT, TAU, tip_force=(0.01, 0, 0), tol=None)
        assert s.converged and s.residual_norm <= (1e-10 if which == "pcc" else 1e-9)
    elif not valid:
        with pytest.raises(ValueError, match="tol"):
            solve(ROBOT, TAU, tip_force=(0.01, 0, 0), tol=tol)
    else:
        s = solve(ROBOT, TAU, tip_force=(0.01, 0, 0), tol=tol)
        assert s.converged and s.residual_norm <= tol


# ------------------------------------------------------------------ PWM -> tension map
values = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.just(float("nan")))


@FAST
@given(d=st.lists(values, min_size=1, max_size=4), g=st.lists(values, min_size=1, max_size=4),
       s=st.lists(values, min_size=1, max_size=4), h=values, tc=values)
def test_tension_map_parameters(d, g, s, h, tc):
    def ok(v, inf=False):
        return not math.isnan(v) and v >= 0 and (inf or math.isfinite(v))
    n = len(d)
    valid = (len(g) == n and len(s) == n and all(map(ok, d)) and all(map(ok, g))
             and all(ok(v, True) for v in s) and ok(h) and ok(tc))
    if not valid:
        with pytest.raises(ValueError, match=r"(deadband|gain|saturation|hysteresis|time_constant)"):
            PWMTensionMap(d, g, s, h, tc)
        return
    m = PWMTensionMap(d, g, s, h, tc)
    pwm = np.linspace(0, 255, 7)[:, None].repeat(n, 1)
    with np.errstate(over="ignore", invalid="ignore"):
        tau = m.tensions(pwm, time=np.arange(7) * 0.2)
    big = not np.all(np.isfinite(np.asarray(g) * 255 * np.exp(h)))
    assert big or (np.all(np.isfinite(tau) | np.isinf(np.asarray(s))) and np.all(tau >= 0))


def test_tension_map_refuses_nan_saturation_and_bad_time():
    with pytest.raises(ValueError, match="saturation"):
        PWMTensionMap([0.0], [0.05], [float("nan")])
    with pytest.raises(ValueError, match="n_motors"):
        PWMTensionMap.linear(0, 0.05)
    m = PWMTensionMap([0.0], [0.05], [np.inf], time_constant=0.1)
    with pytest.raises(ValueError, match="time"):
        m.tensions([[10.0], [20.0]], time=[0.0, float("nan")])
    with pytest.raises(ValueError, match="time must not decrease"):
        m.tensions([[10.0], [20.0]], time=[0.2, 0.0])
    with pytest.raises(ValueError, match="pwm must be finite"):
        m.tensions([[float("nan")], [20.0]], time=[0.0, 0.2])


def _frames(points):
    return [CalibrationFrame(k, p) for k, p in enumerate(points)]


def test_calibration_on_degenerate_pwm_is_not_converged():
    pts = [solve_forward(ROBOT, [0.5, 0, 0, 0]).at(np.linspace(0, ROBOT.length, 15)) for _ in range(3)]
    with pytest.raises(ValueError, match="non-zero PWM"):                 # was: "converged" at 19 mm RMS
        calibrate_rig(ROBOT, np.zeros((3, 4)), _frames(pts), PWMTensionMap.linear(4, 0.02))
    # one motor never driven: its gain and deadband are reported, the others are fitted
    truth = PWMTensionMap.linear(4, 0.03, deadband=10.0)
    pwm = np.vstack([np.diag([60.0, 60, 60, 0]), np.diag([120.0, 120, 120, 0])])
    pts = [solve_forward(ROBOT, t).at(np.linspace(0, ROBOT.length, 15)) for t in truth.tensions(pwm)]
    rep = calibrate_rig(ROBOT, pwm, _frames(pts), PWMTensionMap.linear(4, 0.02), measure_noise=False)
    assert not rep.converged and "gain and deadband of motor 3" in rep.message and "motor 0" not in rep.message
    pwm1 = pwm.copy()
    pwm1[:, 3] = 80.0                                                    # motor 3 held at one level
    pts1 = [solve_forward(ROBOT, t).at(np.linspace(0, ROBOT.length, 15)) for t in truth.tensions(pwm1)]
    rep1 = calibrate_rig(ROBOT, pwm1, _frames(pts1), PWMTensionMap.linear(4, 0.02), measure_noise=False)
    assert not rep1.converged and "motor 3 separately" in rep1.message
    np.testing.assert_allclose(rep.tension_map.gain[:3], 0.03, rtol=1e-6)
    for kw, match in ((dict(max_iterations=0), "max_iterations"), (dict(tol=float("nan")), "tol"),
                      (dict(initial="map"), "initial")):
        with pytest.raises(ValueError, match=match):
            calibrate_rig(ROBOT, pwm, _frames(pts), **{"initial": PWMTensionMap.linear(4, 0.02), **kw})


@FAST
@given(field=st.sampled_from(["length", "radius", "youngs_modulus", "poisson_ratio", "density", "tendon_offset",
                              "n_tendons"]),
       value=st.one_of(st.just(float("nan")), st.just(float("inf")), st.just(-1.0), st.just(0.0), st.just(0.5)))
def test_robot_parameters_nan_inf_negative(field, value):
    allowed = {"poisson_ratio": (0.0, 0.49), "density": (0.0,), "n_tendons": ()}
    if (field == "poisson_ratio" and value == 0.0) or (field == "density" and value in (0.0, 0.5)) or \
            (field not in ("poisson_ratio", "density", "n_tendons", "tendon_offset") and value == 0.5):
        r = TendonRobot(**{field: value})
        assert getattr(r, field) == value
        return
    del allowed
    with pytest.raises(ValueError, match=field):
        TendonRobot(**{field: value})


# ------------------------------------------------------------------ shape: depth units
@pytest.fixture(scope="module")
def rod():
    return R.scene(curvature=6.0, f=330.0, width=320, height=240)


def test_integer_millimetre_depth_is_refused_with_a_units_hint(rod):
    mm = np.nan_to_num(np.round(rod["depth"] * 1000)).astype(np.uint16)
    with pytest.raises(ValueError, match=r"integer dtype uint16.*millimetres.*/ 1000"):
        shape.reconstruct(rod["mask"], mm, rod["K"], rod["base_uv"], rod_radius=0.01)


@pytest.mark.parametrize("scale, match", [(1000.0, "millimetres"), (0.001, "depth scale does not fit the rod")])
def test_depth_of_the_wrong_scale_is_refused(rod, scale, match):
    with pytest.raises(ValueError, match=match):
        shape.reconstruct(rod["mask"], rod["depth"] * scale, rod["K"], rod["base_uv"], rod_radius=0.01)


def test_metric_depth_still_reconstructs(rod):
    pts = shape.reconstruct_centreline(rod["mask"], rod["depth"], rod["K"], rod["base_uv"], rod_radius=0.01)
    assert np.linalg.norm(pts[0] - rod["truth_C"][0]) < 3e-3 and np.linalg.norm(pts[-1] - rod["truth_C"][-1]) < 5e-3


@FAST
@given(bad=st.sampled_from(["nan K", "negative f", "K shape", "base nan", "n_points 0", "radius nan", "mask 1-D",
                            "depth shape", "depth strings", "tip_cap", "n_points huge", "base far", "empty mask",
                            "depth complex"]))
def test_reconstruct_bad_inputs_are_value_errors(rod, bad):
    args = dict(mask=rod["mask"], depth=rod["depth"], K=rod["K"].copy(), base_uv=rod["base_uv"], rod_radius=0.01)
    kw = {}
    if bad == "nan K":
        args["K"][0, 0] = np.nan
    elif bad == "negative f":
        args["K"][1, 1] = -330.0
    elif bad == "K shape":
        args["K"] = args["K"][:2]
    elif bad == "base nan":
        args["base_uv"] = (np.nan, 3.0)
    elif bad == "n_points 0":
        kw["n_points"] = 0
    elif bad == "radius nan":
        args["rod_radius"] = float("nan")
    elif bad == "mask 1-D":
        args["mask"] = rod["mask"].ravel()
    elif bad == "depth shape":
        args["depth"] = rod["depth"][:-1]
    elif bad == "depth strings":
        args["depth"] = np.full(rod["depth"].shape, "x")
    elif bad == "tip_cap":
        kw["tip_cap"] = "pointy"
    elif bad == "n_points huge":
        kw["n_points"] = 10**9                                      # was: a memory blow-up
    elif bad == "base far":
        args["base_uv"] = (1e9, -1e9)                               # was: a silently reversed centreline
    elif bad == "empty mask":
        args["mask"] = np.zeros_like(rod["mask"])
    elif bad == "depth complex":
        args["depth"] = rod["depth"].astype(complex)
    with pytest.raises(ValueError):
        shape.reconstruct(args["mask"], args["depth"], args["K"], args["base_uv"], rod_radius=args["rod_radius"],
                          **kw)
