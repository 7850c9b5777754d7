"""compare: a quick run on tiny generated data writes every output, and the outputs are consistent."""
import csv
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

import compare
from compare import cited, registry
from compare.manifest import dataset_hash
from compare.metrics import Predictions, force_metrics, metrics_from_predictions, read_metrics_csv
from compare.method import Method, Prediction, RunConfig
from compare.run import main

SLOW_FIXTURES = ("run", "flat_rig")   # end-to-end runs of the harness on generated data (deselect: -m 'not slow')

METHODS = "cosserat,cosserat-oracle,pcc,tmcalexpwmnet"
OUTPUTS = ["metrics.csv", "predictions.csv", "runtime.csv", "manifest.json", "figure_data.npz", "table_ablation.md",
           "table_ablation.tex", "table_related_work.md", "table_related_work.tex"] + [
    f"{stem}.{ext}" for stem in ("fig_errors", "fig_timeseries", "fig_overlay", "fig_time_per_frame", "fig_coverage")
    for ext in ("png", "pdf")]


@pytest.fixture(scope="module")
def tiny(make_tiny_testbed):
    return make_tiny_testbed(4, 9)      # 4 x 9: 3 x 7 frames left the 13-parameter PWM map undetermined


@pytest.fixture(scope="module")
def run(tiny, quick_compare_run):
    return quick_compare_run(tiny, METHODS)


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_quick_run_writes_every_file(run):
    for name in OUTPUTS:
        assert (run / name).is_file() and (run / name).stat().st_size > 0, name
    assert (run / "fig_errors.png").read_bytes()[:4] == b"\x89PNG"
    assert (run / "fig_errors.pdf").read_bytes()[:4] == b"%PDF"


def test_compare_figures_redraws_the_runs_figures_from_its_folder(run, tmp_path):
    from compare import figures
    assert figures.main([str(run), "--out", str(tmp_path)]) == 0
    for stem in ("fig_errors", "fig_timeseries", "fig_overlay", "fig_time_per_frame", "fig_coverage"):
        assert (tmp_path / f"{stem}.png").read_bytes() == (run / f"{stem}.png").read_bytes(), stem


def test_csv_columns_follow_the_conventions(run):
    with open(run / "metrics.csv") as f:
        assert f.readline().strip().split(",") == ["method", "rmse_fx", "rmse_fy", "rmse_fz", "rmse_fc", "mre_fx",
                                                   "mre_fy", "mre_fz", "mre_fc", "fmax", "n_frames",
                                                   "coverage_2sigma", "coverage_2sigma_contact",
                                                   "coverage_2sigma_free", "contact_errors", "uncertainty_note"]
    with open(run / "predictions.csv") as f:
        assert f.readline().strip().split(",") == ["method", "sequence", "frame", "fx", "fy", "fz", "fx_pred",
                                                   "fy_pred", "fz_pred", "fx_std", "fy_std", "fz_std",
                                                   "contact", "contact_pred"]
    rows = _read(run / "metrics.csv")
    assert [r["method"] for r in rows] == METHODS.split(",")
    preds = _read(run / "predictions.csv")
    for r in rows:      # the physics rows report their uncertainty's coverage, the networks none
        is_physics = compare.create_method(r["method"]).family == "physics"
        assert (r["coverage_2sigma"] != "") == is_physics, r["method"]
        if is_physics:  # the fraction of components within 2 sigma, recomputed here from the predictions
            inside = [abs(float(p[c]) - float(p[f"{c}_pred"])) <= 2 * float(p[f"{c}_std"])
                      for p in preds if p["method"] == r["method"] for c in ("fx", "fy", "fz")
                      if math.isfinite(float(p[f"{c}_pred"])) and math.isfinite(float(p[f"{c}_std"]))]
            assert inside and float(r["coverage_2sigma"]) == pytest.approx(sum(inside) / len(inside))


def test_predictions_cover_the_test_split_with_true_forces(run, tiny):
    import testbed
    ds = testbed.load_dataset(tiny)
    rows = _read(run / "predictions.csv")
    for name in METHODS.split(","):
        mine = [r for r in rows if r["method"] == name]
        assert len(mine) == sum(len(s) for s in ds.split("test"))
        for seq in ds.split("test"):
            got = np.array([[float(r[c]) for c in ("fx", "fy", "fz")] for r in mine if r["sequence"] == seq.name])
            np.testing.assert_allclose(got, seq["force"], atol=1e-12)


def test_metrics_recomputed_from_predictions_agree(run):
    written = {m["method"]: m for m in read_metrics_csv(run / "metrics.csv")}
    again = {m["method"]: m for m in metrics_from_predictions(run / "predictions.csv")}
    assert written.keys() == again.keys()
    rows = _read(run / "predictions.csv")
    frames = {(r["sequence"], r["frame"]): [float(r[c]) for c in ("fx", "fy", "fz")] for r in rows}
    fmax = max(math.dist(v, (0, 0, 0)) for v in frames.values())
    for name, m in written.items():
        for k, v in m.items():
            if k not in ("method", "uncertainty_note"):     # the note comes from the fit, not the predictions
                assert again[name][k] == pytest.approx(v, rel=1e-9, abs=1e-12), (name, k)
        # independent recomputation (plain Python) of two columns
        t = np.array([[float(r[c]) for c in ("fx", "fy", "fz")] for r in rows if r["method"] == name])
        p = np.array([[float(r[c]) for c in ("fx_pred", "fy_pred", "fz_pred")] for r in rows if r["method"] == name])
        ok = ~np.isnan(p).any(axis=1)
        assert m["fmax"] == pytest.approx(fmax)
        assert m["n_frames"] == ok.sum()
        assert m["rmse_fy"] == pytest.approx(math.sqrt(sum((a - b) ** 2 for a, b in zip(t[ok, 1], p[ok, 1])) / ok.sum()))
        dn = [abs(math.dist(a, (0, 0, 0)) - math.dist(b, (0, 0, 0))) for a, b in zip(t[ok], p[ok])]
        assert m["mre_fc"] == pytest.approx(100 * sum(dn) / len(dn) / fmax)


def test_the_oracle_row_is_measured_on_every_frame_with_the_datasheet_rod(run):
    m = {r["method"]: r for r in read_metrics_csv(run / "metrics.csv")}
    man = json.loads((run / "manifest.json").read_text())
    # the true centreline and tension with the declared robot: what is left is the datasheet's error
    assert m["cosserat-oracle"]["n_frames"] == man["dataset"]["n_test_frames"]
    assert man["records"]["cosserat-oracle"]["robot"]["source"] == "declared"
    assert np.isfinite(m["cosserat-oracle"]["mre_fc"]) and "coverage_2sigma" in m["cosserat-oracle"]


def test_related_work_table_holds_every_cited_row(run):
    md = (run / "table_related_work.md").read_text()
    tex = (run / "table_related_work.tex").read_text()
    # rows of the paper's Table II (contributors, MRE as printed there)
    paper = [("Aloi et al.", "6.7%"), ("Al-Ahmad et al.", "5.5%"), ("Diezinger et al.", "2.2%"),
             ("Back et al.", "10.5%"), ("Black et al.", "8%"), ("Khan et al.", "6.9%"),
             ("Hooshiar et al.", "7.5%"), ("Yasin et al.", "9.55%"), ("Diezinger et al.", "10.5%"),
             ("Brumfiel et al.", "7%"), ("Proposed method", "0.84%")]
    lines = [ln for ln in md.splitlines() if ln.startswith("| (")]
    for who, mre in paper:
        assert any(who in ln and f"| {mre} |" in ln and "cited" in ln for ln in lines), (who, mre)
    assert sum("cited" in ln for ln in lines) == len(cited.TABLE_II) == 12
    assert any("Aloi et al." in ln and "| – |" in ln for ln in lines)        # the row without an MRE
    for name in METHODS.split(","):
        label = compare.create_method(name).label
        assert sum(label in ln and "measured on tb" in ln for ln in lines) == 1, name
    for cmd in (r"\toprule", r"\midrule", r"\bottomrule", r"\cite{diezinger20223d}", r"\begin{tabular}"):
        assert cmd in tex
    assert tex.count(r"\\") == 1 + len(paper) + 1 + len(METHODS.split(","))


def test_ablation_table_has_measured_and_cited_rows(run):
    md = (run / "table_ablation.md").read_text()
    lines = [ln for ln in md.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    assert len(lines) == len(METHODS.split(",")) + 5
    tm = [ln for ln in lines if ln.startswith("| TMCAlexPWMNet |")]
    assert len(tm) == 2 and any("cited" in ln and "| 0.84 |" in ln for ln in tm)
    assert any("measured on tb" in ln for ln in tm)
    assert r"\bottomrule" in (run / "table_ablation.tex").read_text()
    oracle = [ln for ln in lines if ln.startswith("| Cosserat (true shape")]
    assert len(oracle) == 1 and "†" in oracle[0] and "**" not in oracle[0]   # a bound, never "best"
    assert "**" in md


def test_manifest_records_the_run(run, tiny):
    man = json.loads((run / "manifest.json").read_text())
    assert man["dataset"]["sha256"] == dataset_hash(tiny)
    assert man["arguments"]["methods"] == METHODS.split(",") and man["arguments"]["quick"] is True
    assert man["seeds"]["run"] == 0
    assert man["packages"]["numpy"] == np.__version__
    repo = Path(compare.__file__).resolve().parents[1]
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True)
    assert man["git"]["commit"] == (head.stdout.strip() if head.returncode == 0 else None)
    label = man["records"]["cosserat"]["views"]["label"]
    assert label == "stored+relative"                          # the monocular default on testbed data
    assert man["records"]["calibration"][label]["frames_used"] >= 2
    import testbed
    n_test = sum(len(s) for s in testbed.load_dataset(tiny).split("test"))
    preds = _read(run / "predictions.csv")
    for name in METHODS.split(","):
        entry = man["methods"][name]
        trusted = sum(all(math.isfinite(float(p[c])) for c in ("fx_pred", "fy_pred", "fz_pred"))
                      for p in preds if p["method"] == name)
        assert entry["n_frames_total"] == n_test and entry["n_valid"] == trusted, name
        assert entry["ms_per_frame"] > 0
        assert man["records"][name]["views"]["label"] == label  # networks and physics saw the same inputs


def test_unknown_method_fails_listing_the_known_ones(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--methods", "cosserat,nosuchmethod"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "nosuchmethod" in err
    for name in ("cosserat", "cosserat-oracle", "pcc", "scalexnet", "mcalexnet-pwm", "tmcalexpwmnet"):
        assert name in err
    with pytest.raises(ValueError, match="known methods: cosserat"):
        compare.create_method("nosuchmethod")


@pytest.mark.slow
def test_recorded_layout_runs_and_skips_the_oracle(tiny, tmp_path):
    import testbed
    rec = testbed.write_recorded(testbed.load_dataset(tiny), tmp_path / "rec", with_tension=False,
                                 with_centreline=False)       # a real recording has no ground truth
    out = tmp_path / "out"
    # (a physics row on a recorded second-source rig: tests/test_recorded_encodings.py)
    assert main(["--methods", "cosserat-oracle,scalexnet", "--data", str(rec), "--quick", "--out", str(out),
                 "--epochs", "1", "--threads", "1", "--no-progress"]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert "skipped" in man["methods"]["cosserat-oracle"]
    assert [r["method"] for r in _read(out / "metrics.csv")] == ["scalexnet"]


def test_force_metrics_by_hand():
    true = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    pred = np.array([[0.0, 4.0, 0.0], [0.0, 0.0, 1.0], [np.nan, 0.0, 0.0]])
    m = force_metrics(true, pred, fmax=5.0)
    assert m["n_frames"] == 2                               # the NaN row is left out
    assert m["rmse_fx"] == pytest.approx(math.sqrt(9 / 2))
    assert m["rmse_fz"] == pytest.approx(math.sqrt(1 / 2))
    assert m["mre_fx"] == pytest.approx(100 * 1.5 / 5)
    assert m["rmse_fc"] == pytest.approx(math.sqrt((1 + 1) / 2))   # |F| 5 vs 4, 0 vs 1
    with pytest.raises(ValueError, match="fmax"):
        force_metrics(true, pred, fmax=0.0)
    with pytest.raises(ValueError, match="shape"):
        force_metrics(true[:, :2], pred[:, :2], fmax=1.0)


def test_predictions_fmax_is_shared_and_roundtrips(tmp_path):
    p = Predictions()
    p.add("a", "s0", [0, 1], [[1.0, 0, 0], [0, 2.0, 0]], [[1.0, 0, 0], [np.nan] * 3])
    p.add("b", "s0", [0, 1], [[1.0, 0, 0], [0, 2.0, 0]], [[0.0, 0, 0], [0, 2.0, 0]])
    ms = {m["method"]: m for m in p.metrics()}
    assert ms["a"]["fmax"] == ms["b"]["fmax"] == 2.0
    assert ms["a"]["n_frames"] == 1 and ms["a"]["mre_fx"] == 0.0
    assert ms["b"]["mre_fx"] == pytest.approx(100 * 0.5 / 2.0)
    p.write_csv(tmp_path / "p.csv")
    assert metrics_from_predictions(tmp_path / "p.csv") == p.metrics()


def test_network_methods_and_cited_rows_come_from_learned_table_i():
    import learned
    assert compare.force_metrics is learned.force_metrics          # one NaN-aware metric for both packages
    for model, row in zip(learned.TABLE_I.values(), cited.TABLE_I):
        cls = registry.method_class(model.name)
        assert (cls.label, cls.model_name) == (model.label, model.name)
        assert (cls.inputs.multi_inputs, cls.inputs.pwm_info, cls.inputs.time_series) == model.spec.input_types
        assert (row["label"], row["inputs"]) == (model.label, model.spec.input_types)


def test_registry_takes_one_class_and_rejects_bad_ones():
    class Zero(Method):
        name = "zero-test"
        label = "Zero"

        def predict(self, sequence):
            return Prediction(np.zeros((len(sequence), 3)))

    try:
        registry.register_method(Zero)
        assert "zero-test" in compare.available_methods()
        assert isinstance(compare.create_method("zero-test"), Zero)
        with pytest.raises(ValueError, match="twice"):
            registry.register_method(type("Other", (Method,), {"name": "zero-test"}))
    finally:
        registry._REGISTRY.pop("zero-test", None)
    with pytest.raises(ValueError, match="name"):
        registry.register_method(type("Bad", (Method,), {"name": "Has,Comma"}))


def test_prediction_marks_untrusted_frames_nan():
    p = Prediction(np.ones((3, 3)), valid=[True, False, True])
    assert np.isnan(p.forces[1]).all() and not np.isnan(p.forces[0]).any()
    with pytest.raises(ValueError, match="forces"):
        Prediction(np.ones((3, 2)))
    with pytest.raises(ValueError, match="seed"):
        RunConfig(seed=-1)


def test_latex_tables_have_consistent_rows(run):
    import re
    for name, cols in (("table_related_work.tex", 8), ("table_ablation.tex", 13)):
        tex = (run / name).read_text()
        assert len(re.findall(r"(?<!\\)\{", tex)) == len(re.findall(r"(?<!\\)\}", tex))
        body = tex.split(r"\midrule", 1)[1].split(r"\bottomrule")[0]
        rows = [ln for ln in body.splitlines() if ln.rstrip().endswith(r"\\") and r"\multicolumn" not in ln]
        assert rows
        for ln in rows:
            assert len(re.findall(r"(?<!\\)&", ln)) == cols - 1, ln
        assert tex.index(r"\toprule") < tex.index(r"\midrule") < tex.index(r"\bottomrule")


def test_list_prints_every_method(capsys):
    assert main(["--list"]) == 0
    out = capsys.readouterr().out
    for name in compare.available_methods():
        assert name in out


def test_checkpoint_is_used_instead_of_training(run, tiny, tmp_path):
    ckpt = next((run / "work").glob("*/learned/tmcalexpwmnet.pt"))
    out = tmp_path / "ck"
    assert main(["--methods", "tmcalexpwmnet", "--data", str(tiny), "--quick", "--out", str(out),
                 "--checkpoint", f"tmcalexpwmnet={ckpt}", "--no-progress", "--threads", "1"]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["records"]["tmcalexpwmnet"]["checkpoint"] == str(ckpt.resolve())
    assert not list((out / "work").glob("*/learned/*.pt"))            # nothing was trained
    first = [r for r in _read(run / "predictions.csv") if r["method"] == "tmcalexpwmnet"]
    again = _read(out / "predictions.csv")
    np.testing.assert_allclose([float(r["fx_pred"]) for r in again], [float(r["fx_pred"]) for r in first],
                               rtol=1e-6, atol=1e-9)
    with pytest.raises(SystemExit):
        main(["--methods", "tmcalexpwmnet", "--checkpoint", str(tmp_path / "missing.pt")])


def test_estimate_along_never_uses_failures_and_warm_starts_from_the_last_good_frame():
    from types import SimpleNamespace

    from compare.physics import ModelCalibration, estimate_along
    answers = iter([((0.1, 0.0, -0.5), True), ((0.0, 0.2, 3.0), False), ((0.0, 0.0, -0.2), True)])
    starts = []

    def fake(robot, tau, pts, *, warm_start, **kw):
        starts.append(warm_start)
        f, ok = next(answers)
        return SimpleNamespace(force=np.array(f), converged=ok, residual=1e-4, std=np.full(3, 0.01),
                               covariance=np.eye(3) * 1e-4, contact_probability=0.5, message="" if ok else "diverged",
                               shape=SimpleNamespace(positions=np.zeros((3, 3))))

    shared = SimpleNamespace(robot=None, prior=None, contact_probability=0.5, rig=SimpleNamespace(plate=None))
    pts = np.zeros((5, 3))
    forces, std, valid, _, info, shapes, cov = estimate_along(fake, shared, ModelCalibration(None, None, 1.0),
                                                              np.zeros((4, 4)), [pts, pts, None, pts],
                                                              np.ones(4, bool), progress=False)
    np.testing.assert_allclose(forces[0], [0.1, 0.0, -0.5])
    assert np.all(np.isnan(forces[1])) and not valid[1] and np.all(np.isnan(std[1]))   # not converged: unused
    assert np.all(np.isnan(forces[2])) and info["messages"]["2"] == "no reconstruction"
    assert valid[[0, 3]].all() and sorted(shapes) == [0, 3]
    np.testing.assert_allclose(cov[0], np.eye(3) * 1e-4)
    assert np.all(np.isnan(cov[1]))
    assert starts[0] is None and starts[1] is not None and starts[2] is None   # never warm from a failure


@pytest.fixture(scope="module")
def flat_rig(tmp_path_factory):
    """A second-source rig (independent renderer, flat tip, 320x240, rod off its datasheet), recorded layout."""
    from testbed.second_source import write_rig
    path = tmp_path_factory.mktemp("flat") / "rig"
    write_rig(path, "flat320", n_sequences=5, n_frames=10, seed=5)
    return path


def test_a_flat_tipped_rig_in_contact_is_not_read_as_free(flat_rig, tmp_path):
    out = tmp_path / "flat"
    assert main(["--methods", "cosserat", "--data", str(flat_rig), "--quick", "--out", str(out), "--no-progress",
                 "--threads", "1"]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["records"]["cosserat"]["views"]["label"] == "stored+oracle"      # what the folder holds
    rows = [r for r in _read(out / "predictions.csv") if r["method"] == "cosserat"]
    true = np.array([[float(r[c]) for c in ("fx", "fy", "fz")] for r in rows])
    pred = np.array([[float(r[c]) for c in ("fx_pred", "fy_pred", "fz_pred")] for r in rows])
    touching = np.linalg.norm(true, axis=1) > 0.05
    ok = touching & np.all(np.isfinite(pred), axis=1)
    assert touching.sum() >= 6 and ok.sum() >= 0.8 * touching.sum()
    # read as touching: the predicted force is there, and points the way the plate pushes
    normal = np.asarray(json.loads((flat_rig / "calibration.json").read_text())["plane"]["normal"])
    assert np.mean(np.linalg.norm(pred[ok], axis=1) > 0.3 * np.linalg.norm(true[ok], axis=1)) > 0.9
    assert np.all(pred[ok] @ normal > 0)


@pytest.mark.slow
def test_loads_on_a_free_tip_reach_the_calibration(tmp_path):
    """A rig that loads its tip without a plate (free400: contact flags all 0, the sensor reads the hung load):
    the calibration fits the modulus to those known loads, and the force prior is theirs."""
    from compare import physics
    from compare.method import RunConfig
    from softforce.views import ViewSpec, Views
    import testbed
    from testbed.second_source import write_rig
    write_rig(tmp_path / "free", "free400", n_sequences=3, n_frames=8, seed=2)
    ds = testbed.load_dataset(tmp_path / "free")
    train = ds.split("train")
    assert not any(np.any(s["contact"]) for s in train)
    views = Views(ViewSpec(), ds.meta, train)
    shared = physics.calibrate([views.wrap(s) for s in train], ds.meta, RunConfig(quick=True, progress=False),
                               views.label)
    used = [f for _, f, *_ in shared.frames["calibration"]]
    assert len(used) >= 8 and np.mean([np.linalg.norm(f) > 1e-3 for f in used]) > 0.9    # the sensor's readings
    assert "log_modulus" in shared.record["parameters"]                                  # fitted to them
    loads = np.concatenate([np.asarray(s["force"], float) for s in train])
    np.testing.assert_allclose(shared.prior.mean, loads.mean(0), atol=1e-9)


def test_the_tension_map_takes_the_rigs_declared_pwm_hold():
    from compare.physics import initial_tension_map
    meta = {"pwm_max": 1000.0, "actuation": {"tension_max": 10.0}}
    assert initial_tension_map(meta, 4)[0].hold == "linear"             # a continuously driven motor, sampled
    assert initial_tension_map(dict(meta, pwm_hold="previous"), 4)[0].hold == "previous"
    with pytest.raises(ValueError, match="pwm_hold"):
        initial_tension_map(dict(meta, pwm_hold="spline"), 4)
    from cosserat.actuation import HOLDS
    from rigdata.validate import CALIBRATION_SCHEMA     # the recorded layout names the same holds
    assert tuple(CALIBRATION_SCHEMA["properties"]["pwm_hold"]["enum"]) == HOLDS


def test_the_runs_seed_reaches_the_depth_alignment(tiny_testbed, monkeypatch):
    import shape
    import testbed
    from softforce.views import ViewSpec, Views
    ds = testbed.load_dataset(tiny_testbed)
    train = ds.split("train")
    seen = []
    real = shape.align_relative_depth

    def spy(*args, **kw):
        seen.append(kw.get("seed"))
        return real(*args, **kw)

    monkeypatch.setattr(shape, "align_relative_depth", spy)
    views = Views(ViewSpec(segmentation="stored", depth="relative"), ds.meta, train, seed=3)
    masks, depths = views.arrays(train[0])
    assert seen and set(seen) == {3}
    assert np.isfinite(depths[masks]).any()
