"""softforce: the calibrated pipeline as a library — streaming map, sensor file, estimates equal to compare.run's,
the coverage split by contact and the warnings when the uncertainty check cannot keep its promise."""
import json
import zipfile
from dataclasses import replace

import numpy as np
import pytest

import cosserat
import softforce
from softforce.replay import frames

SLOW_FIXTURES = ("sensor",)   # a sensor calibrated end to end on a generated rig (deselect: -m 'not slow')


@pytest.fixture(scope="module")
def tiny(make_tiny_testbed):
    return make_tiny_testbed(4, 9)      # the compare tests' tiny split (3 training sequences, 1 test)


@pytest.fixture(scope="module")
def sensor(tiny):
    return softforce.calibrate(softforce.load_dataset(tiny), model="cosserat", quick=True)


def _estimates(sensor, seq):
    sensor.reset()
    return [sensor.estimate(f) for f in frames(seq, sensor.depth_kind)]


@pytest.mark.parametrize("hold", cosserat.actuation.HOLDS)
def test_the_streaming_map_gives_the_batch_tensions(hold):
    rng = np.random.default_rng(3)
    m = replace(cosserat.PWMTensionMap.linear(4, 0.03, deadband=6.0, saturation=7.0), hysteresis=0.15,
                time_constant=0.2, exponent=1.2, pwm_scale=255.0, hold=hold)
    for _ in range(3):
        pwm = rng.uniform(0, 255, (40, 4))
        t = np.cumsum(rng.uniform(0.0, 0.5, 40))
        t[7] = t[6]                                               # a repeated time stamp too
        state, got = None, []
        for k in range(len(t)):
            tau, state = m.step(state, pwm[k], t[k])
            got.append(tau)
        np.testing.assert_allclose(got, m.tensions(pwm, t), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="must not decrease"):
        m.step(state, pwm[0], t[-1] - 1.0)


def test_save_load_estimate_gives_identical_forces(sensor, tiny, tmp_path):
    seq = softforce.load_dataset(tiny).split("test")[0]
    path = tmp_path / "rig.sensor"
    sensor.save(path)
    again = softforce.load(path)
    a, b = _estimates(sensor, seq), _estimates(again, seq)
    assert sum(e.converged for e in a) >= len(seq) - 1
    for x, y in zip(a, b):
        assert x.converged == y.converged
        np.testing.assert_array_equal(x.force, y.force)
        np.testing.assert_array_equal(x.covariance, y.covariance)
    assert again.uncertainty_note == sensor.uncertainty_note and again.depth_kind == sensor.depth_kind


def test_the_sensor_gives_compare_runs_cosserat_estimates(sensor, tiny):
    """compare's cosserat row and the library sensor, calibrated alike on the same split, on the same frames."""
    from compare.harness import run_method
    from compare.methods.physics import CosseratMethod
    from compare.method import RunConfig
    from compare.metrics import Predictions
    ds = softforce.load_dataset(tiny)
    preds = Predictions()
    run_method(CosseratMethod(RunConfig(quick=True, progress=False)), ds.split("train"), ds.split("test"), ds.meta,
               preds, progress=False)
    _, _, _, pred = preds.arrays("cosserat")
    std = preds.stds("cosserat")
    mine = [e for s in ds.split("test") for e in _estimates(sensor, s)]
    assert np.isfinite(pred).all(axis=1).sum() >= len(pred) - 1
    for e, p, s in zip(mine, pred, std):
        assert e.converged == bool(np.all(np.isfinite(p)))
        if e.converged:
            assert np.all(np.abs(e.force - p) <= 0.1 * s + 1e-12)


def test_reset_clears_the_map_state_and_the_warm_start(sensor, tiny):
    seq = softforce.load_dataset(tiny).split("test")[0]
    first = _estimates(sensor, seq)[0]
    assert sensor._map_state is not None and sensor._warm is not None
    sensor.reset()
    assert sensor._map_state is None and sensor._warm is None
    again = sensor.estimate(next(frames(seq, sensor.depth_kind)))
    np.testing.assert_array_equal(again.force, first.force)


def test_an_edited_a_corrupted_or_a_foreign_file_is_refused(sensor, tmp_path):
    path = tmp_path / "rig.sensor"
    sensor.save(path)
    with zipfile.ZipFile(path) as z:
        entries = {n: z.read(n) for n in z.namelist()}

    def rewrite(name, **changed):
        out = tmp_path / name
        with zipfile.ZipFile(out, "w") as z:
            for n, b in {**entries, **changed}.items():
                z.writestr(n, b)
        return out

    payload = json.loads(entries["sensor.json"])
    payload["contact_probability"] = 0.5
    with pytest.raises(ValueError, match="sensor.json fails its SHA-256 check"):
        softforce.load(rewrite("edited.sensor", **{"sensor.json": json.dumps(payload).encode()}))
    header = json.loads(entries["header.json"])
    with pytest.raises(ValueError, match="format version 99"):
        softforce.load(rewrite("future.sensor", **{"header.json": json.dumps({**header, "version": 99}).encode()}))
    broken = tmp_path / "broken.sensor"
    broken.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match="broken.sensor"):
        softforce.load(broken)
    with pytest.raises(ValueError, match="not found"):
        softforce.load(tmp_path / "missing.sensor")


def test_a_frame_without_depth_or_pwm_is_a_clear_error(sensor, tiny):
    seq = softforce.load_dataset(tiny).split("test")[0]
    frame = next(frames(seq, sensor.depth_kind))
    state = sensor._map_state                     # wherever earlier tests left the stream
    with pytest.raises(ValueError, match="'depth'"):
        sensor.estimate({k: v for k, v in frame.items() if k != "depth"})
    with pytest.raises(ValueError, match="'mask'"):
        sensor.estimate({k: v for k, v in frame.items() if k not in ("mask", "rgb")})
    assert sensor._map_state is state             # a refused frame does not advance the PWM map
    sensor.reset()
    with pytest.raises(ValueError, match="'pwm'"):
        sensor.estimate({k: v for k, v in frame.items() if k != "pwm"})


def test_coverage_columns_split_contact_from_free_and_count_wrong_decisions():
    from compare.metrics import Predictions, read_metrics_csv, write_metrics_csv
    p = Predictions()
    true = [[1.0, 0, 0], [0, 2.0, 0], [0, 0, 0], [0, 0, 0]]
    pred = [[1.05, 0, 0], [0, 0, 0], [0, 0, 0], [0.5, 0, 0]]          # frame 1 read free, frame 3 read in contact
    std = [[0.1, 0.1, 0.1], [1e-21] * 3, [1e-21] * 3, [0.1, 0.1, 0.1]]
    p.add("m", "s", range(4), true, pred, std, contact=[1, 1, 0, 0], contact_pred=[0.9, 0.1, 0.05, 0.8])
    p.add("net", "s", range(4), true, pred)                            # no uncertainty, no decision
    p.notes["m"] = "coverage check not run: 0 check frames"
    row, net = p.metrics()
    assert row["coverage_2sigma_contact"] == pytest.approx(5 / 6)     # frame 1's y component is missed
    assert row["coverage_2sigma_free"] == pytest.approx(5 / 6)        # frame 3's x: 0.5 > 2 x 0.1
    assert row["coverage_2sigma"] == pytest.approx(10 / 12)
    assert row["contact_errors"] == 2 and row["uncertainty_note"].startswith("coverage check not run")
    assert not any(k in net for k in ("coverage_2sigma_contact", "contact_errors", "uncertainty_note"))


def test_a_check_that_cannot_run_warns_on_the_console(tiny, capsys):
    ds = softforce.load_dataset(tiny)
    with pytest.warns(softforce.UncertaintyWarning, match="coverage check not run"):
        s = softforce.calibrate(ds, model="cosserat", frames={"free": 2, "contact": 1, "check": 0})
    assert "coverage check not run" in s.uncertainty_note
    assert "warning: cosserat" in capsys.readouterr().err


@pytest.fixture(scope="module")
def few_check(tiny):
    """A rig calibration with 2 check frames (the check is cross-validated) and its training split."""
    from softforce.calibration import calibrate_shared
    train = softforce.load_dataset(tiny).split("train")
    return calibrate_shared(train, softforce.load_dataset(tiny).meta, counts={"free": 8, "contact": 8, "check": 2},
                            max_iterations=4), train


def _pcc_check(shared):
    from softforce.error_model import calibrate_error_model
    return calibrate_error_model(shared, "pcc", cosserat.build_model("pcc", shared.robot),
                                 cosserat.estimator_of("pcc")).record


def test_few_check_frames_are_cross_validated_with_the_rig_refitted_without_each_fold(few_check):
    shared, train = few_check
    rec = _pcc_check(shared)
    assert rec["check"].startswith("cross-validated over 3 training sequences")
    assert "rig model refitted per fold" in rec["check"]
    assert rec["checked_frames"] > 2                       # the calibration frames, each checked out of its fold
    cal = shared.fit_data["pairs"]["calibration"]
    assert len(rec["fold_refits"]) == 3
    for fold in rec["fold_refits"]:
        used = {tuple(f) for f in fold["frames_used"]}
        held = {s for s in range(len(train))} - {i for i, _ in used}
        assert len(held) == 1                              # one training sequence held out per fold ...
        assert used == {p for p in cal if p[0] not in held}   # ... and every other one's frames fitted on
    assert len({f["youngs_modulus_Pa"] for f in rec["fold_refits"]}) == 3   # each fold's own fit


def test_a_fold_refit_on_every_calibration_frame_is_the_whole_calibration(few_check):
    # the folds must replicate the procedure whose model they check (same start, same whitened stage, same
    # limit): refitted on all of its frames, the rig fit gives back the calibration's own modulus and map
    from softforce.calibration import refit_rig
    shared, _ = few_check
    robot, tmap, _ = refit_rig(shared, range(len(shared.fit_data["frames"])))
    assert robot.youngs_modulus == pytest.approx(shared.robot.youngs_modulus, rel=1e-9)
    for k in ("gain", "deadband"):
        np.testing.assert_allclose(getattr(tmap, k), getattr(shared.tension_map, k), rtol=1e-9)
    assert tmap.exponent == pytest.approx(shared.tension_map.exponent, rel=1e-9)


def test_a_failed_fold_refit_falls_back_to_the_initial_map_not_the_whole_calibration(few_check):
    # a fold fit that fails (here: a single frame) gives the declared robot and the initial map, never the whole
    # calibration's map, which has seen the fold's held-out frames
    from softforce.calibration import refit_rig
    shared, _ = few_check
    robot, tmap, rec = refit_rig(shared, [0])
    assert not rec["converged"] and "calibration failed" in rec["message"]
    assert tmap is shared.fit_data["initial"] and robot is shared.fit_data["robot"]


def test_a_check_on_too_few_components_cannot_pass_and_says_so(few_check, monkeypatch):
    from softforce import error_model
    from softforce.error_model import resolves_target, uncertainty_note
    assert not resolves_target(12) and resolves_target(30)
    rec = {"check_coverage_2sigma": 1.0, "checked_frames": 4, "checked_components": 12, "std_scale": 1.0,
           "prior_inflation": 1.0, "coverage_target_reached": False, "check": "held out: 4 check frames"}
    assert uncertainty_note({}, rec).startswith("coverage check on 12 components only")
    assert uncertainty_note({}, {**rec, "checked_frames": 10, "checked_components": 30,
                                 "coverage_target_reached": True}) == ""
    monkeypatch.setattr(error_model, "MAX_CHECK_TOLERANCE", 0.005)      # as if the tiny check were a handful
    rec = _pcc_check(few_check[0])
    assert rec["checked_components"] < 1900 and not rec["coverage_target_reached"]
    assert f"coverage check on {rec['checked_components']} components only" in rec["uncertainty_note"]


def test_a_coverage_just_short_of_the_target_is_not_printed_as_the_target():
    from softforce.error_model import uncertainty_note
    rec = {"check_coverage_2sigma": 0.9497, "checked_frames": 82, "checked_components": 246, "std_scale": 8.0,
           "prior_inflation": 3.0, "coverage_target_reached": False, "check": "cross-validated"}
    note = uncertainty_note({}, rec)
    assert "checked coverage 0.949 < 0.95 even with sigma x8 and the prior x3" in note, note


def test_a_public_noise_measurement_for_every_model():
    robot = cosserat.TendonRobot()
    rng = np.random.default_rng(0)
    tau = rng.uniform(0, 2, (6, 4))
    F = np.zeros((6, 3))
    pts = [cosserat.solve_forward(robot, t).at(np.linspace(0, robot.length, 20)) + rng.normal(0, 3e-4, (20, 3))
           for t in tau]
    for name in cosserat.MODEL_NAMES:
        noise = cosserat.measure_noise(name, tau, F, pts, camera_B=(0.0, -0.3, 0.07), robot=robot)
        assert isinstance(noise, cosserat.PointNoise) and 1e-5 < noise.lateral_white + noise.lateral_std < 5e-3
    with pytest.raises(ValueError, match="model must be one of"):
        cosserat.measure_noise("beam", tau, F, pts, robot=robot)


def test_the_live_loop_example_runs(sensor, tiny, capsys, tmp_path, monkeypatch):
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location("live_loop", Path(__file__).parents[1] / "examples" / "live_loop.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    calls = []
    # the example's calibration is the module's sensor (softforce.calibrate on the same data, flags and seed:
    # tested above); the loop, the file round trip and the report are the example's own
    monkeypatch.setattr(mod.softforce, "calibrate", lambda ds, model, quick: calls.append((model, quick)) or sensor)
    assert mod.main(["--data", str(tiny), "--quick", "--sequences", "1", "--sensor", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    assert "saved and loaded" in out and "frames/s" in out and (tmp_path / "s").is_file()
    assert calls == [("cosserat", True)]


def test_the_noise_scale_moves_off_the_measured_noise_only_for_a_significant_gain():
    from softforce.error_model import better_noise_scale
    rng = np.random.default_rng(1)
    base = {k: 0.1 + 0.02 * rng.standard_normal() for k in range(40)}
    clear = {k: v - 0.03 for k, v in base.items()}                                 # every frame 30 mN better
    noise = {k: v + 0.05 * rng.standard_normal() - 0.002 for k, v in base.items()}  # 2 mN better on average
    assert better_noise_scale({1.0: base, 2.0: clear, 4.0: noise})[0] == 2.0
    assert better_noise_scale({1.0: base, 4.0: noise})[0] == 1.0


def test_with_a_plate_the_check_counts_the_contact_frames_only(few_check):
    # a stand-in estimator: free frames exactly right with a modest sigma (not trivially covered), contact
    # frames 2.2 sigma off. Counted together the free frames would cover for the contact ones; the check
    # promises the contact frames' coverage, so it counts those alone and widens sigma until they are covered
    from softforce.error_model import calibrate_error_model
    shared, _ = few_check
    held = shared.frames["calibration"] + shared.frames["check"]
    truth = {id(c[2]): (np.asarray(c[1], float), bool(c[4])) for c in held}
    n_contact = sum(contact for _, contact in truth.values())
    assert 0 < n_contact < len(held)

    def stand_in(robot, tau, points, warm=None, **kw):
        F, contact = truth[id(points)]
        sd = 0.05
        return cosserat.ForceEstimate(F + (2.2 * sd if contact else 0.0), True, 0.0, None, sd**2 * np.eye(3))

    rec = calibrate_error_model(shared, "stand-in", cosserat.build_model("pcc", shared.robot), stand_in).record
    assert rec["checked_frames"] == n_contact and rec["frames_left_out"] == len(held) - n_contact
    # 2.2 sigma = 2 x 1.1 sigma covers every contact component; the smallest factor that covers 95 % of them is
    # a little less (each covariance also carries the force scale's σ² F Fᵀ, which differs by component)
    assert 1.05 < rec["std_scale"] <= 1.1 + 1e-12 and rec["check_coverage_2sigma"] >= 0.95


@pytest.mark.parametrize("seed", range(5))
def test_the_covering_scale_is_the_smallest_factor_that_reaches_the_target(seed):
    from softforce.error_model import COVERAGE_TARGET, coverage_2sigma, covering_scale
    rng = np.random.default_rng(seed)
    std = rng.uniform(0.01, 0.1, (40, 3))
    err = std * rng.standard_t(3, (40, 3)) * 1.5              # heavier tails than the stated σ
    c = covering_scale(err, std)
    rank = int(np.ceil(COVERAGE_TARGET * (err.size + 1)))       # the split-conformal rank: 115 of 120
    assert c >= 1.0 and np.sum(np.abs(err) <= 2 * c * std) >= rank and coverage_2sigma(err, c * std) >= COVERAGE_TARGET
    if c > 1.0:                                                  # any smaller factor covers fewer
        assert np.sum(np.abs(err) <= 2 * c * (1 - 1e-9) * std) < rank
    assert covering_scale(0.1 * err, std) == 1.0                 # already covered: no widening
    err[0, 0], std[0, 0] = 0.2, 0.0                              # a certain component that misses ...
    assert covering_scale(err[:1], std[:1]) == np.inf            # ... cannot be covered by any factor


def test_the_covering_scale_keeps_its_promise_on_new_components_from_a_small_check():
    # 20 check frames (60 components) of errors 1.5x heavier than their stated σ, t-distributed: the factor
    # chosen on them covers new components of the same kind 95 % of the time on average. The checked
    # components' own 95 % (the ⌈0.95 n⌉-th ratio) would promise 57 / 61 = 0.934 on average
    from softforce.error_model import COVERAGE_TARGET, covering_scale
    rng = np.random.default_rng(7)
    covered = []
    for _ in range(3000):
        std = rng.uniform(0.01, 0.1, (20, 3))
        c = covering_scale(std * rng.standard_t(4, (20, 3)) * 1.5, std)
        new_std = rng.uniform(0.01, 0.1, 200)
        covered.append(np.mean(np.abs(new_std * rng.standard_t(4, 200) * 1.5) <= 2 * c * new_std))
    assert np.mean(covered) >= COVERAGE_TARGET - 0.004          # 3000 trials: a standard error of ~0.001


def test_a_rig_fit_that_did_not_converge_is_said_whatever_stopped_it():
    from softforce.error_model import uncertainty_note
    checked = {"check_coverage_2sigma": 0.95, "checked_frames": 20, "checked_components": 60, "std_scale": 1.0,
               "prior_inflation": 1.0, "coverage_target_reached": True, "check": "held out: 20 check frames"}
    assert uncertainty_note({"converged": True, "message": "converged"}, checked) == ""
    for why in ("no descent step found", "iteration limit 15 reached",
                "not determined by these frames: gain and deadband of motor 3"):
        note = uncertainty_note({"converged": False, "message": why}, checked)
        assert note == f"rig calibration did not converge ({why})"


def test_the_force_scale_uncertainty_is_the_larger_of_the_rig_fit_and_the_fold_refits():
    from softforce.calibration import MODULUS_TOLERANCE
    from softforce.error_model import scale_uncertainty
    fit = {"parameters": {"log_modulus": [-0.05, 0.004]}}
    refits = [{"youngs_modulus_Pa": e} for e in (0.96e6, 0.93e6, 0.94e6, 0.95e6)]
    logs = np.log([0.96e6, 0.93e6, 0.94e6, 0.95e6])
    jack = np.sqrt(3 / 4 * np.sum((logs - logs.mean()) ** 2))
    assert scale_uncertainty(fit, refits) == pytest.approx((jack, "jackknife over 4 per-fold rig refits"))
    # a fold whose fit failed returned the declared robot: no estimate of its own, not counted
    failed = {"youngs_modulus_Pa": 1.0e6, "message": "calibration failed, nominal model used: too few frames"}
    assert scale_uncertainty(fit, refits + [failed]) == pytest.approx((jack, "jackknife over 4 per-fold rig refits"))
    close = [{"youngs_modulus_Pa": 0.95e6 * (1 + 1e-4 * k)} for k in range(4)]
    assert scale_uncertainty(fit, close) == (0.004, "the rig fit's")
    assert scale_uncertainty(fit, []) == (0.004, "the rig fit's")
    # no frame of known load fixed the modulus (or the fit failed): the datasheet's tolerance, unless wider
    assert jack < MODULUS_TOLERANCE
    std, how = scale_uncertainty({"converged": False, "message": "calibration failed, nominal model used"}, refits)
    assert std == MODULUS_TOLERANCE and how.startswith("the datasheet's tolerance")


def test_every_covariance_carries_the_force_scale_through_the_modulus():
    # shapes fix F/E: an estimate's force is uncertain by its scale's sigma along F itself
    from softforce.sensor import Statistics, estimate_one
    robot = cosserat.TendonRobot()
    tau, F = np.array([1.5, 0.0, 0.3, 0.0]), np.array([0.08, -0.05, 0.02])
    points = cosserat.solve_forward(robot, tau, tip_force=F).at(np.linspace(0.01, robot.length, 25))
    noise = cosserat.PointNoise.isotropic(0.3e-3)
    plain = Statistics(noise, None, cosserat.ForcePrior.for_robot(robot), None, 0.5)
    est0, msg0 = estimate_one(cosserat.estimate_tip_force, robot, plain, tau, points, True)
    est1, msg1 = estimate_one(cosserat.estimate_tip_force, robot, replace(plain, force_scale_std=0.03, std_scale=1.6),
                              tau, points, True)
    assert msg0 == msg1 == ""
    np.testing.assert_array_equal(est0.force, est1.force)              # the estimate itself is unchanged
    np.testing.assert_allclose(est1.covariance, 1.6**2 * (est0.covariance + 0.03**2 * np.outer(est0.force, est0.force)),
                               rtol=1e-12, atol=0)
    assert np.all(est1.std > 1.6 * est0.std)


def _older_file(path, version: int, payload: dict, arrays: dict):
    """Write a sensor file as format ``version`` wrote it (the payload without the later fields) -> its path."""
    from softforce import io as sensor_io
    written = sensor_io.VERSION
    try:
        sensor_io.VERSION = version
        sensor_io.write_archive(path, payload, arrays)
    finally:
        sensor_io.VERSION = written
    return path


def test_a_version_1_sensor_file_loads_without_the_force_scale_term(sensor, tmp_path):
    from softforce import io as sensor_io
    path = tmp_path / "rig.sensor"
    sensor.save(path)
    payload, arrays = sensor_io.read_archive(path)
    assert payload["force_scale_std"] == sensor.stats.force_scale_std > 0
    del payload["force_scale_std"]
    again = softforce.load(_older_file(tmp_path / "v1.sensor", 1, payload, arrays))
    assert again.stats.force_scale_std == 0.0 and again.stats.std_scale == sensor.stats.std_scale


def test_the_decision_temperature_is_saved_and_older_files_load_without_one(sensor, tiny, tmp_path):
    from softforce import io as sensor_io
    hot = softforce.Sensor(sensor.model, sensor.meta, sensor.robot, sensor.tension_map,
                           replace(sensor.stats, decision_temperature=4.0), sensor.depth_kind, sensor.seed,
                           sensor.record)
    path = tmp_path / "hot.sensor"
    hot.save(path)
    again = softforce.load(path)
    assert again.stats.decision_temperature == 4.0
    seq = softforce.load_dataset(tiny).split("test")[0]
    a, b = _estimates(hot, seq), _estimates(again, seq)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.force, y.force)
        if np.isfinite(x.contact_log_odds):
            assert x.contact_probability == pytest.approx(1 / (1 + np.exp(-x.contact_log_odds / 4.0)), rel=1e-9)
    payload, arrays = sensor_io.read_archive(path)
    del payload["decision_temperature"]
    assert softforce.load(_older_file(tmp_path / "v2.sensor", 2, payload, arrays)).stats.decision_temperature == 1.0


def test_the_checks_decision_temperature_is_its_rule_on_its_own_frames(few_check):
    from softforce.error_model import DECISION_TEMPERATURES
    shared, _ = few_check
    from softforce.error_model import calibrate_error_model
    cal = calibrate_error_model(shared, "pcc", cosserat.build_model("pcc", shared.robot), cosserat.estimator_of("pcc"))
    rec = cal.record
    assert rec["decision_check"]["frames"] > 0
    table = {t: (loss, se) for t, loss, se in rec["decision_check"]["log_loss"]}
    assert sorted(table) == sorted(DECISION_TEMPERATURES)
    base = table[1.0][0]
    allowed = [t for t, (loss, se) in table.items() if t != 1.0 and base - loss > 2 * se]
    expect = min(allowed, key=lambda t: table[t][0]) if allowed else 1.0
    assert cal.decision_temperature == rec["decision_temperature"] == expect
    assert softforce.Statistics.of(shared, cal).decision_temperature == expect


def _profiled(noise: cosserat.PointNoise, multipliers) -> cosserat.PointNoise:
    return replace(noise, lateral_profile=tuple(multipliers), depth_profile=tuple(multipliers), length=0.15)


def test_the_check_takes_the_std_profile_only_for_a_significant_gain(few_check, monkeypatch):
    from softforce import error_model
    shared, _ = few_check
    measured = cosserat.calibration.fit_point_noise_forms

    def with_profile(multipliers):
        def forms(samples, **kw):
            constant, _ = measured(samples, **kw)
            return constant, _profiled(constant, multipliers)
        return forms

    # a profile of ones is the constant covariance: no gain, so the constant noise stays
    monkeypatch.setattr(cosserat.calibration, "fit_point_noise_forms", with_profile([1.0] * 6))
    rec = _pcc_check(shared)
    assert rec["noise_profile_check"]["gain_N"] == 0.0 and rec["noise_form"] == "constant"
    # whatever the profile, the record's choice is the rule's: the profile where its gain exceeds 2 SE
    monkeypatch.setattr(cosserat.calibration, "fit_point_noise_forms", with_profile([4.0, 1.0, 0.3, 0.3, 1.0, 4.0]))
    cal = error_model.calibrate_error_model(shared, "pcc", cosserat.build_model("pcc", shared.robot),
                                            cosserat.estimator_of("pcc"))
    chk = cal.record["noise_profile_check"]
    taken = chk["gain_N"] > 2 * chk["standard_error_N"]
    assert cal.record["noise_form"] == ("profile" if taken else "constant")
    assert cal.noise.profiled == taken
    assert cal.record["measured"]["noise_profile"]["lateral_profile"] == [4.0, 1.0, 0.3, 0.3, 1.0, 4.0]


def test_a_sensor_with_a_std_profile_saves_and_loads_it(sensor, tiny, tmp_path):
    noise = _profiled(sensor.stats.noise, [2.0, 1.0, 0.5, 0.5, 1.0, 3.0])
    profiled = softforce.Sensor(sensor.model, sensor.meta, sensor.robot, sensor.tension_map,
                                replace(sensor.stats, noise=noise), sensor.depth_kind, sensor.seed, sensor.record)
    path = tmp_path / "profiled.sensor"
    profiled.save(path)
    again = softforce.load(path)
    assert again.stats.noise == noise and again.stats.noise.profiled
    seq = softforce.load_dataset(tiny).split("test")[0]
    a, b, flat = _estimates(profiled, seq), _estimates(again, seq), _estimates(sensor, seq)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.force, y.force)
        np.testing.assert_array_equal(x.covariance, y.covariance)
    # the profile is used: the estimates are not the constant-noise sensor's
    assert any(not np.allclose(x.covariance, z.covariance) for x, z in zip(a, flat) if x.converged and z.converged)


def test_check_frames_are_checked_with_their_whole_sequence_held_out(few_check, monkeypatch):
    # held-out frames of the calibration's own sequences share what a sequence shares (its loads, its depth
    # alignment): with sequence labels the check holds whole sequences out, however many check frames there are;
    # every checked frame is estimated under a noise measured on other sequences' frames only
    from dataclasses import replace as dc_replace
    from softforce import error_model
    from softforce.error_model import MIN_CHECK_FRAMES, calibrate_error_model
    shared, _ = few_check
    cal, chk = shared.frames["calibration"], shared.frames["check"]
    frames = {"calibration": cal[:8], "check": cal[8:] + chk}
    groups = {"calibration": shared.groups["calibration"][:8],
              "check": shared.groups["calibration"][8:] + shared.groups["check"]}
    assert len(frames["check"]) >= MIN_CHECK_FRAMES and len(set(groups["calibration"])) >= 2
    seq_of = {id(c[2]): s for kind in frames for c, s in zip(frames[kind], groups[kind])}
    measured_on, checked = [], []
    real = error_model._measure

    def tagged(side, fs, rig):          # each measurement marked by its correlation length (which no scaling moves)
        forms = real(side, fs, rig)
        measured_on.append({seq_of[id(c[2])] for c in fs})
        if forms is None:
            return None
        return {"constant": dc_replace(forms["constant"], lateral_corr=1e-3 * len(measured_on))}

    def stand_in(robot, tau, points, noise=None, **kw):
        checked.append((seq_of[id(points)], round(noise.lateral_corr / 1e-3) - 1))
        return cosserat.ForceEstimate(np.zeros(3), True, 0.0, None, 0.01 * np.eye(3))

    monkeypatch.setattr(error_model, "_measure", tagged)
    rec = calibrate_error_model(shared, "stand-in", cosserat.build_model("pcc", shared.robot), stand_in,
                                frames=frames, groups=groups).record
    assert rec["check"].startswith("cross-validated over 3 training sequences")
    assert len({s for s, _ in checked}) >= 2          # (a fold whose other frames are too few to measure is not)
    assert all(m > 0 and s not in measured_on[m] for s, m in checked)   # never the whole calibration's noise
    # without sequence labels the check frames are simply held out
    checked.clear()
    rec = calibrate_error_model(shared, "stand-in", cosserat.build_model("pcc", shared.robot), stand_in,
                                frames=frames, groups={}).record
    assert rec["check"] == f"held out: {len(frames['check'])} check frames"
    assert {m for _, m in checked} == {len(measured_on) - 1}
