"""compare.study: the perturbation table, the bootstrap statistics, and each study's cells, cache, resume and
outputs on tiny generated data."""
import csv
import json
import shutil

import numpy as np
import pytest

from compare import intervals, perturb
from compare.cells import cell_key, train_subset
from compare.metrics import force_metrics
from compare.study import main

# the three studies run end to end on generated data are marked slow (deselect: -m 'not slow')

FIGS = lambda stem: [f"{stem}.png", f"{stem}.pdf"]      # noqa: E731


@pytest.fixture(scope="module")
def tiny(tiny_testbed):
    return tiny_testbed


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _cells(out):
    return json.loads((out / "manifest.json").read_text())["records"]["cells"]


def _check_files(out, names):
    for n in names:
        assert (out / n).is_file() and (out / n).stat().st_size > 0, n
        if n.endswith(".png"):
            assert (out / n).read_bytes()[:4] == b"\x89PNG"
        if n.endswith(".pdf"):
            assert (out / n).read_bytes()[:4] == b"%PDF"


# --- statistics ------------------------------------------------------------------------------------------
def _synthetic(n_seq=8, n_frames=10, seed=0):
    rng = np.random.default_rng(seed)
    groups = np.repeat([f"s{i}" for i in range(n_seq)], n_frames)
    true = rng.normal(0, 1, (len(groups), 3))
    pred = true + rng.normal(0, 0.1, true.shape) + np.repeat(rng.normal(0, 0.2, (n_seq, 3)), n_frames, axis=0)
    return groups, true, pred


def test_frame_terms_average_to_the_one_metric():
    groups, t, p = _synthetic()
    p[3] = np.nan
    fmax = float(np.linalg.norm(t, axis=1).max())
    terms = intervals.frame_terms(t, p, fmax)
    m = force_metrics(t, p, fmax)
    assert np.isnan(terms["mre_fc"][3])
    assert np.nanmean(terms["mre_fc"]) == pytest.approx(m["mre_fc"], rel=1e-12)
    assert np.sqrt(np.nanmean(terms["rmse_fy"])) == pytest.approx(m["rmse_fy"], rel=1e-12)
    ci = intervals.bootstrap_mean_ci(terms["rmse_fy"], groups, "rmse_fy", n_boot=500)
    assert ci["value"] == pytest.approx(m["rmse_fy"]) and ci["lo"] < ci["value"] < ci["hi"]


def test_constant_offset_is_significant_and_identical_methods_are_not():
    groups, t, p = _synthetic()
    fmax = float(np.linalg.norm(t, axis=1).max())
    a = intervals.frame_terms(t, p, fmax)["mre_fx"]
    worse = a + 0.5                                # every frame 0.5 points worse
    d = intervals.paired_bootstrap(worse, a, groups, n_boot=500)
    assert d["significant"] and d["diff"] == pytest.approx(0.5) and d["lo"] == pytest.approx(0.5)
    same = intervals.paired_bootstrap(a, a.copy(), groups, n_boot=500)
    assert not same["significant"] and same["diff"] == 0.0
    # a difference that changes sign between sequences is not established
    flip = a + np.where(np.isin(groups, ["s0", "s1", "s2", "s3"]), 0.3, -0.3)
    assert not intervals.paired_bootstrap(flip, a, groups, n_boot=500)["significant"]


def test_seed_spread_enters_the_paired_interval():
    groups, t, p = _synthetic()
    fmax = float(np.linalg.norm(t, axis=1).max())
    a = intervals.frame_terms(t, p, fmax)["mre_fx"]
    runs_a = np.stack([a, a, a])
    for spread, significant in ((0.01, True), (1.0, False)):
        # B is 0.2 points worse on average; its three training seeds differ by +-spread everywhere
        runs_b = np.stack([a + 0.2 - spread, a + 0.2, a + 0.2 + spread])
        d = intervals.paired_bootstrap(runs_b, runs_a, groups, n_boot=1000)
        assert d["diff"] == pytest.approx(0.2) and d["significant"] is significant, spread
    ci = intervals.bootstrap_mean_ci(np.stack([a - 1, a + 1]), groups, n_boot=1000)
    assert ci["value"] == pytest.approx(np.mean(a)) and ci["hi"] - ci["lo"] > 1.0


def test_bootstrap_resamples_sequences_seeded():
    groups, t, p = _synthetic()
    # all the spread between sequences, none within: every replicate is a mean of whole-sequence values
    v = np.repeat(np.arange(8.0), 10)
    a = intervals.bootstrap_mean_ci(v, groups, n_boot=400, seed=3)
    b = intervals.bootstrap_mean_ci(v, groups, n_boot=400, seed=3)
    assert a == b and a["lo"] < 3.5 < a["hi"]
    assert a["hi"] - a["lo"] > 1.0                 # frame resampling would give about a third of it
    few = np.repeat([f"s{i}" for i in range(intervals.MIN_SEQUENCES - 1)], 3)
    one = intervals.bootstrap_mean_ci(np.ones(len(few)), few)
    assert one["value"] == 1.0 and np.isnan(one["lo"])     # too few sequences: no interval
    assert not intervals.paired_bootstrap(np.ones(len(few)), np.zeros(len(few)), few)["significant"]


# --- perturbations ---------------------------------------------------------------------------------------
def test_perturbations_change_only_what_the_pipeline_is_told(tiny):
    import testbed
    meta = testbed.load_dataset(tiny).meta
    K0 = np.array(meta["camera"]["K"], float).copy()
    pp = perturb.apply_declared(meta, "principal_point", 0.5)
    assert np.allclose(np.array(pp["camera"]["K"]) - K0, [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    assert np.array_equal(np.array(meta["camera"]["K"]), K0)           # the dataset's meta is untouched
    rot = perturb.apply_declared(meta, "camera_rotation", 0.5)
    centre = lambda m: -np.array(m["camera"]["R_CB"]).T @ np.array(m["camera"]["t_CB"]).reshape(3)  # noqa: E731
    assert np.allclose(centre(rot), centre(meta))                       # the camera turned about its centre
    assert not np.allclose(rot["camera"]["R_CB"], meta["camera"]["R_CB"])
    e = perturb.apply_declared(meta, "youngs_modulus", -10.0)
    assert e["robot"]["youngs_modulus"] == pytest.approx(0.9 * meta["robot"]["youngs_modulus"])
    assert perturb.apply_declared(meta, "tendon_offset", 0.25)["robot"]["tendon_offset"] == pytest.approx(
        meta["robot"]["tendon_offset"] + 2.5e-4)
    assert perturb.apply_declared(meta, "tip_cap", "swapped")["tip_cap"] != meta["tip_cap"]
    g = perturb.apply_declared(meta, "pwm_gain", 10.0)
    assert g["actuation"]["tension_max"] == pytest.approx(1.1 * meta["actuation"]["tension_max"])
    assert perturb.apply_declared(meta, "depth_noise", 1.0)["camera"]["K"].tolist() == K0.tolist()
    assert e["true_robot"] == meta["true_robot"]                          # never the data's truth
    with pytest.raises(ValueError, match="unknown perturbation 'gravity'"):
        perturb.perturbation("gravity")


def test_input_perturbations():
    rng = np.random.default_rng(0)
    img = rng.random((2, 6, 9)).astype(np.float32)
    shifted = perturb.shift_images(img, 1.0)
    assert np.allclose(shifted[:, :, 1:], img[:, :, :-1])
    mask = img > 0.5
    assert perturb.shift_images(mask, 1.0).dtype == bool
    depth = np.full((3, 50, 50), 0.4, np.float32)
    noisy = perturb.perturbation("depth_noise").apply(depth, 1.0, "depth", np.random.default_rng(1))
    assert np.std(noisy - depth) == pytest.approx(1e-3, rel=0.05)


def test_train_subsets_are_nested_and_cell_keys_ignore_runtime_paths():
    train = list(range(20))
    assert set(train_subset(train, 5, 0)) <= set(train_subset(train, 10, 0))
    assert train_subset(train, None, 0) == train
    spec = {"study": "seeds", "methods": ["cosserat"], "seed": 0}
    assert cell_key(spec, "d") == cell_key(dict(spec, runtime={"workdir": "/x"}), "d")
    assert cell_key(spec, "d") != cell_key(dict(spec, seed=1), "d") != cell_key(spec, "e")


def test_a_physics_pipeline_change_invalidates_the_cells_that_use_it_only(monkeypatch):
    from compare import cells
    specs = {m: {"study": "seeds", "methods": [m], "seed": 0} for m in ("cosserat", "hybrid-fusion", "mcalexnet")}
    before = {m: cell_key(s, "d") for m, s in specs.items()}
    monkeypatch.setattr(cells, "PHYSICS_VERSION", cells.PHYSICS_VERSION + 1)
    after = {m: cell_key(s, "d") for m, s in specs.items()}
    assert after["cosserat"] != before["cosserat"] and after["hybrid-fusion"] != before["hybrid-fusion"]
    assert after["mcalexnet"] == before["mcalexnet"]       # a network's cell does not depend on the physics


# --- the studies on tiny data ----------------------------------------------------------------------------
def _redraws_the_same(out, stems, tmp_path):
    """python -m compare.figures on a study folder draws its figures again, the same PNGs, from its CSVs alone."""
    from compare import figures
    assert figures.main([str(out), "--out", str(tmp_path / "redrawn")]) == 0
    for stem in stems:
        assert (tmp_path / "redrawn" / f"{stem}.png").read_bytes() == (out / f"{stem}.png").read_bytes(), stem


COMMON = ["--quick", "--epochs", "1", "--no-progress", "--backend", "serial"]
ORACLE_VIEWS = ["--segmentation", "oracle", "--depth", "oracle"]     # physics on 80x60 images needs true views


@pytest.mark.slow
def test_robustness_study_cells_cache_resume_and_outputs(tiny, tmp_path):
    out = tmp_path / "rob"
    argv = ["robustness", "--data", str(tiny), "--methods", "cosserat,scalexnet", "--perturbations",
            "tip_cap,depth_noise", "--out", str(out)] + COMMON + ORACLE_VIEWS
    assert main(argv) == 0
    _check_files(out, ["robustness.csv", "table_robustness.md", "table_robustness.tex", "manifest.json"]
                 + FIGS("fig_robustness") + FIGS("fig_robustness_coverage"))
    rows = _read(out / "robustness.csv")
    got = {(r["perturbation"], r["magnitude"], r["method"]) for r in rows}
    # physics: baseline, the swapped tip cap, depth noise; networks: baseline and depth noise only
    assert got == {("baseline", "", "cosserat"), ("tip_cap", "swapped", "cosserat"), ("depth_noise", "1.0", "cosserat"),
                   ("baseline", "", "scalexnet"), ("depth_noise", "1.0", "scalexnet")}
    by = {(r["perturbation"], r["method"]): r for r in rows}
    base = by[("baseline", "cosserat")]
    assert float(base["delta_mre_fc"]) == 0.0 and int(base["n_frames"]) > 0
    noisy = by[("depth_noise", "cosserat")]
    assert float(noisy["delta_mre_fc"]) == pytest.approx(float(noisy["mre_fc"]) - float(base["mre_fc"]))
    assert float(base["calibrated_modulus_Pa"]) > 0 and by[("baseline", "scalexnet")]["calibrated_modulus_Pa"] == ""
    # the test-input cell reused the baseline's calibration (same training split), checked by its digest
    cells = _cells(out)
    noise_cell = next(c for c in cells if c["spec"]["perturbation"] == "depth_noise"
                      and c["spec"]["methods"] == ["cosserat"])
    base_cell = next(c for c in cells if c["spec"]["perturbation"] == "baseline"
                     and c["spec"]["methods"] == ["cosserat"])
    noise_json = json.loads((out / "cells" / noise_cell["key"][:16] / "cell.json").read_text())
    base_json = json.loads((out / "cells" / base_cell["key"][:16] / "cell.json").read_text())
    assert noise_json["calibration_from"].endswith(base_cell["key"][:16]) and base_json["calibration_sha256"]
    assert noise_json["error_model"] == base_json["error_model"]
    md = (out / "table_robustness.md").read_text()
    assert "tip cap" in md and "depth noise" in md and "n/a" in md
    cells = _cells(out)
    assert len(cells) == 5 and all(c["status"] == "computed" for c in cells)
    # rerun: nothing computed
    assert main(argv) == 0
    assert all(c["status"] == "cached" for c in _cells(out))
    # an interrupted cell (half-written folder) and a deleted one: only the deleted one is computed again
    # (the depth-noise physics cell: it reuses the baseline's calibration, so redoing it costs its predictions)
    victim = next(c for c in cells
                  if c["spec"]["perturbation"] == "depth_noise" and c["spec"]["methods"] == ["cosserat"])
    shutil.rmtree(out / "cells" / victim["key"][:16])
    (out / "cells" / f".tmp-{victim['key'][:16]}-999").mkdir()
    assert main(argv + ["--report-only"]) == 0            # outputs from what is finished, nothing computed
    status = {c["key"]: c["status"] for c in _cells(out)}
    assert status[victim["key"]] == "missing" and "computed" not in status.values()
    assert ("depth_noise", "1.0", "cosserat") not in {(r["perturbation"], r["magnitude"], r["method"])
                                                       for r in _read(out / "robustness.csv")}
    assert main(argv) == 0
    status = {c["key"]: c["status"] for c in _cells(out)}
    assert status[victim["key"]] == "computed" and sum(s == "computed" for s in status.values()) == 1
    assert not list((out / "cells").glob(".tmp-*"))
    again = _read(out / "robustness.csv")
    assert [r["mre_fc"] for r in again] == [r["mre_fc"] for r in rows]        # deterministic cell
    _redraws_the_same(out, ["fig_robustness", "fig_robustness_coverage"], tmp_path)


@pytest.mark.slow
def test_seeds_study_in_a_process_pool(tiny, tmp_path):
    out = tmp_path / "seeds"
    argv = ["seeds", "--data", str(tiny), "--methods", "scalexnet,mcalexnet", "--seeds", "0,1", "--out", str(out),
            "--quick", "--epochs", "2", "--patience", "1", "--no-progress", "--workers", "2", "--bootstrap", "200"]
    assert main(argv) == 0
    assert all(c["spec"]["patience"] == 1 and c["spec"]["epochs"] == 2 for c in _cells(out))
    _check_files(out, ["seeds.csv", "seeds_per_seed.csv", "ranking.csv", "table_seeds.md", "table_seeds.tex",
                       "table_ranking.md", "table_ranking.tex", "manifest.json"] + FIGS("fig_seeds"))
    per_seed = _read(out / "seeds_per_seed.csv")
    assert sorted((r["method"], r["seed"]) for r in per_seed) == [("mcalexnet", "0"), ("mcalexnet", "1"),
                                                                   ("scalexnet", "0"), ("scalexnet", "1")]
    for r in per_seed:           # the epochs each network trained (at most --epochs) and the one it kept
        assert 1 <= int(r["best_epoch"]) <= int(r["epochs_trained"]) <= 2
        assert r["stopped_early"] == str(int(r["epochs_trained"]) - int(r["best_epoch"]) >= 1)
        assert float(r["training_epoch_seconds"]) > 0
    summary = {r["method"]: r for r in _read(out / "seeds.csv")}
    for name, r in summary.items():
        v = [float(s["mre_fc"]) for s in per_seed if s["method"] == name]
        assert float(r["epochs_trained_mean"]) == pytest.approx(np.mean([int(s["epochs_trained"]) for s in per_seed
                                                                          if s["method"] == name]))
        assert float(r["mre_fc_mean"]) == pytest.approx(np.mean(v))
        assert float(r["mre_fc_std"]) == pytest.approx(np.std(v, ddof=1))
    assert len(_read(out / "ranking.csv")) == 1
    assert "± " in (out / "table_seeds.md").read_text()
    assert main(argv) == 0 and all(c["status"] == "cached" for c in _cells(out))
    _redraws_the_same(out, ["fig_seeds"], tmp_path)


@pytest.mark.slow
def test_data_size_study(tiny, tmp_path):
    out = tmp_path / "size"
    argv = ["data-size", "--data", str(tiny), "--methods", "cosserat,scalexnet", "--sizes", "1,all",
            "--calibration-frames", "4", "--out", str(out)] + COMMON + ORACLE_VIEWS
    assert main(argv) == 0
    _check_files(out, ["data_size.csv", "table_data_size.md", "table_data_size.tex", "manifest.json"]
                 + FIGS("fig_data_size"))
    _redraws_the_same(out, ["fig_data_size"], tmp_path)
    rows = _read(out / "data_size.csv")
    assert {(r["axis"], r["size"], r["method"]) for r in rows} == {
        ("train_sequences", "1", "cosserat"), ("train_sequences", "2", "cosserat"),
        ("train_sequences", "1", "scalexnet"), ("train_sequences", "2", "scalexnet"),
        ("calibration_frames", "4", "cosserat")}
    man = json.loads((out / "manifest.json").read_text())
    assert man["command"].split()[1:3] == ["-m", "compare.study"] and "crossing" in man["records"]["results"]
    phys = [r for r in rows if r["method"] == "cosserat"]      # coverage counted apart on contact and free frames
    measured = [float(r["coverage_2sigma_contact"]) for r in phys if np.isfinite(float(r["mre_fc"]))]
    assert measured and all(0 <= c <= 1 for c in measured)
    assert all(np.isnan(float(r["coverage_2sigma_contact"])) for r in rows if r["method"] == "scalexnet")
    # 4 calibration frames leave no check frames: the cell's note reaches the study's CSV and table
    few = next(r for r in phys if r["axis"] == "calibration_frames")
    assert "coverage check not run" in few["uncertainty_note"]
    md = (out / "table_data_size.md").read_text()
    assert "2σ cov. contact" in md and "(a) The uncertainty cannot be promised: " in md
    assert f"The uncertainty cannot be promised: {few['uncertainty_note']}." in md


def test_study_tables_show_contact_coverage_and_mark_what_it_cannot_promise(tmp_path):
    from compare.study_outputs import data_size_table, seeds_table
    row = {"axis": "train_sequences", "size": 4, "method": "cosserat", "mre_fc": 3.0, "rmse_fc": 0.1,
           "coverage_2sigma": 0.97, "coverage_2sigma_contact": 0.71, "coverage_2sigma_free": 1.0, "n_frames": 40,
           "uncertainty_note": "the coverage check had 0 check frames"}
    rows = [row, dict(row, size=8, coverage_2sigma_contact=0.93, uncertainty_note=""),
            dict(row, size=2, coverage_2sigma_contact=0.5)]
    data_size_table(rows, tmp_path, "tiny")
    md = (tmp_path / "table_data_size.md").read_text()
    assert "| 0.71 (a) | 1.00 |" in md and "| 0.93 | 1.00 |" in md and "| 0.50 (a) |" in md and "(b)" not in md
    assert "(a) The uncertainty cannot be promised: the coverage check had 0 check frames." in md
    assert r"0.71 (a)" in (tmp_path / "table_data_size.tex").read_text()
    summary = [{"method": "cosserat", **{f"mre_{a}_{s}": 1.0 for a in ("fx", "fy", "fz", "fc") for s in ("mean", "std")},
                "mre_fc_lo": 0.5, "mre_fc_hi": 1.5, "rmse_fc_mean": 0.1, "rmse_fc_std": 0.01,
                "coverage_2sigma_contact_mean": 0.88, "coverage_2sigma_free_mean": 1.0,
                "uncertainty_note": "seed 1: the rig calibration did not converge"}]
    seeds_table(summary, tmp_path, "tiny", 2, 5)
    md = (tmp_path / "table_seeds.md").read_text()
    assert "| 0.88 (a) | 1.00 |" in md and "(a) The uncertainty cannot be promised: seed 1: the rig" in md
    from compare.study_outputs import robustness_table
    base = {"perturbation": "baseline", "magnitude": None, "unit": "", "method": "cosserat", "mre_fc": 2.0,
            "delta_mre_fc": 0.0, "n_test_frames": 40, "uncertainty_note": ""}
    bent = dict(base, perturbation="focal_length", magnitude=2.0, unit="%", mre_fc=2.5, delta_mre_fc=0.5,
                delta_significant=True, uncertainty_note="rig calibration did not converge")
    robustness_table([base, bent], tmp_path, "tiny")
    md = (tmp_path / "table_robustness.md").read_text()
    assert "| 2.00 |" in md and "| 2.50 (+0.50*) (a) |" in md
    assert "(a) The uncertainty cannot be promised: rig calibration did not converge." in md


def test_crossing_point_is_interpolated():
    from compare.studies import crossing_point
    rows = [{"axis": "train_sequences", "size": n, "family": f, "mre_fc": v, "method": f}
            for n, p, l in ((5, 3.0, 6.0), (10, 3.0, 4.0), (20, 3.0, 2.0)) for f, v in (("physics", p),
                                                                                         ("learned", l))]
    c = crossing_point(rows)
    assert c["size"] == pytest.approx(15.0) and c["networks_better_above"]
    assert crossing_point([r for r in rows if r["size"] < 20]) is None


def test_bad_options_are_named(tiny, tmp_path, capsys):
    for argv, word in ((["seeds", "--seeds", "0,x"], "--seeds"), (["robustness", "--perturbations", "gravity"],
                                                                  "gravity"),
                       (["data-size", "--sizes", "0"], "--sizes"), (["seeds", "--methods", "nope"], "nope")):
        with pytest.raises(SystemExit):
            main(argv + ["--data", str(tiny), "--out", str(tmp_path / "bad")])
        assert word in capsys.readouterr().err


def test_the_networks_precision_enters_a_cells_key_only_when_given():
    import argparse
    from compare.method import RunConfig
    from compare.studies import base_spec
    args = argparse.Namespace(quick=True, epochs=None, patience=None, segmentation="auto", depth="auto",
                              max_test_frames=None, precision=None)
    plain = base_spec("seeds", args)
    assert "precision" not in plain                       # the keys of earlier studies' cells stay valid
    bf16 = base_spec("seeds", argparse.Namespace(**{**vars(args), "precision": "bf16"}))
    assert bf16["precision"] == "bf16" and cell_key(bf16, "d") != cell_key(plain, "d")
    with pytest.raises(ValueError, match="precision must be one of"):
        RunConfig(precision="fp16")
