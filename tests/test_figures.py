"""compare.figures and compare.style: every figure drawn from a results folder alone, at paper widths, with
embedded TrueType fonts, at most 8 series per axis by default, no two series alike, a method alike everywhere."""
import shutil
import subprocess

import numpy as np
import pytest

import testbed
from compare import figures, registry, style
from compare.method import Reconstructed, RunCache
from compare.metrics import Predictions, write_metrics_csv, write_rows

ALL = registry.available_methods()
STEMS = ("fig_errors", "fig_timeseries", "fig_overlay", "fig_time_per_frame", "fig_coverage")


@pytest.fixture
def captured(monkeypatch):
    """Every figure saved while the test runs, by stem: {stem: matplotlib Figure} (saved as usual)."""
    figs = {}
    save = figures.save_figure

    def keep(fig, out, stem, **kw):
        figs[stem] = fig
        return save(fig, out, stem, **kw)
    monkeypatch.setattr(figures, "save_figure", keep)
    return figs


@pytest.fixture(scope="module")
def folder(tiny_testbed, tmp_path_factory):
    """A results folder as compare.run writes it, every registered method in it, numbers made up (no compute)."""
    out = tmp_path_factory.mktemp("results")
    ds = testbed.load_dataset(tiny_testbed)
    test = list(ds.split("test"))
    preds = Predictions()
    rng = np.random.default_rng(0)
    for k, name in enumerate(ALL):
        reports_std = style.info(name).family in ("physics", "hybrid", "diagnostic")
        for seq in test:
            true = np.asarray(seq["force"], float)
            pred = true + 0.01 * (k + 1) * rng.standard_normal(true.shape)
            preds.add(name, seq.name, np.arange(len(seq)), true, pred, 0.02 * np.ones_like(true) if reports_std
                      else None)
    metrics = preds.metrics()
    write_metrics_csv(metrics, out / "metrics.csv")
    preds.write_csv(out / "predictions.csv")
    write_rows([{"method": n, "family": registry.method_class(n).family, "ms_per_frame": 2.0 + 3 * k,
                 "ms_per_frame_median": 1.5 + 3 * k} for k, n in enumerate(ALL)], out / "runtime.csv")
    cache = RunCache()
    seq = figures.pick_sequence(test)
    k = figures._overlay_frame(seq)
    cl = np.asarray(seq["centreline"], float)
    cache.fitted_shapes[("cosserat", seq.name)] = {k: cl[k] + [0.002, 0.0, 0.0]}
    cache.reconstruction[("stored+relative", seq.name)] = Reconstructed(
        [c[::3] + [0.0, 0.004, 0.0] for c in cl], np.ones(len(seq), bool), np.zeros(len(seq)), {})
    figures.write_figure_data(out, test, ds.meta, cache)
    return out


def _series(ax) -> list:
    """The labelled artists of an axis (what its legend would list)."""
    return [h for h, lab in zip(*ax.get_legend_handles_labels())]


def _look(h) -> tuple:
    return (h.get_color(), str(h.get_linestyle()), h.get_marker())


def test_every_method_has_one_look_whatever_is_drawn_beside_it():
    infos = [style.info(n) for n in style.without_aliases(ALL)]                # hybrid: hybrid-token's look
    looks = style.styles_for(infos)
    assert len({(s.color, str(s.ls)) for s in looks.values()}) == len(infos) == len(ALL) - 1   # colour + line
    for inf in infos:
        assert style.styles_for([inf])[inf.name] == looks[inf.name]             # same look alone or with others
        s = looks[inf.name]
        if inf.family == "physics":
            assert s.ls == "-" and s.lw < 2
        elif inf.family == "network":
            assert s.ls == "--"
        elif inf.family == "hybrid":
            assert s.ls == "-" and s.lw >= 2
        else:
            assert s.color == style.GREY and s.lw < 1
    assert style.alias_of("hybrid") == "hybrid-token"
    assert style.styles_for([style.info("hybrid")])["hybrid"] == looks["hybrid-token"]


def test_default_selection_is_the_best_of_each_family_without_bounds_or_aliases():
    infos = [style.info(n) for n in ALL]
    score = {n: float(k) for k, n in enumerate(reversed(ALL))}     # later registered = better
    chosen = [i.name for i in style.select(infos, score)]
    assert len(chosen) <= style.MAX_SERIES
    assert not any(style.info(n).family == "diagnostic" for n in chosen)
    assert not {"hybrid", "hybrid-token"} <= set(chosen)
    for fam in ("physics", "network", "hybrid"):
        mine = [i for i in infos if i.family == fam and i.name not in ("hybrid",)]
        assert min(mine, key=lambda i: score[i.name]).name in chosen, fam
    assert [i.name for i in style.select(infos, score, ["pcc", "cosserat-oracle"])] == ["pcc", "cosserat-oracle"]
    with pytest.raises(ValueError, match="nosuch"):
        style.select(infos, score, ["nosuch"])


def test_a_results_folder_redraws_every_figure_readably(folder, tmp_path, captured):
    paths = figures.redraw(folder, tmp_path)
    assert sorted(p.name for p in paths) == sorted(f"{s}.{e}" for s in STEMS for e in ("png", "pdf"))
    assert set(captured) == set(STEMS)
    for stem, fig in captured.items():
        w, h = fig.get_size_inches()
        assert w in (style.SINGLE_COLUMN_IN, style.DOUBLE_COLUMN_IN), stem
        for ax in fig.axes:
            series = _series(ax)
            assert len(series) <= style.MAX_SERIES + 1, (stem, len(series))      # + the truth
            assert len({_look(s) for s in series}) == len(series), stem
            assert ax.get_yscale() == "linear" or stem == "fig_time_per_frame"
    errors = captured["fig_errors"].axes[0]
    labels = errors.get_legend_handles_labels()[1]
    assert not any("†" in lab for lab in labels) and 3 <= len(labels) <= style.MAX_SERIES
    assert sum(lab.startswith("Hybrid") for lab in labels) <= 2         # hybrid-token and hybrid-fusion at most
    ts = captured["fig_timeseries"].axes[0]
    assert len(ts.collections) >= 1                                     # a ±2σ band (besides the contact spans)
    overlay = captured["fig_overlay"]
    assert [ax.get_xlabel() for ax in overlay.axes][1].startswith("depth")
    assert len(overlay.legends) == 1 and not overlay.axes[0].get_legend()   # the legend sits off the data
    from matplotlib.image import imread
    assert imread(tmp_path / "fig_errors.png").shape[1] == round(style.DOUBLE_COLUMN_IN * 200)


def test_methods_option_draws_just_those(folder, tmp_path, captured):
    assert figures.main([str(folder), "--methods", "cosserat,pcc,tmcalexpwmnet", "--out", str(tmp_path)]) == 0
    want = [registry.method_class(n).label for n in ("cosserat", "pcc", "tmcalexpwmnet")]
    assert captured["fig_errors"].axes[0].get_legend_handles_labels()[1] == want
    assert captured["fig_timeseries"].axes[0].get_legend_handles_labels()[1] == ["true"] + want
    assert [t.get_text() for t in captured["fig_time_per_frame"].axes[0].get_yticklabels()] == want[::-1]   # slowest (here tmcalexpwmnet) at the bottom
    with pytest.raises(SystemExit):
        figures.main([str(folder), "--methods", "nosuch", "--out", str(tmp_path)])


def test_pdfs_embed_truetype_fonts(folder, tmp_path):
    figures.redraw(folder, tmp_path)
    for stem in STEMS:
        pdf = (tmp_path / f"{stem}.pdf").read_bytes()
        assert b"/FontFile2" in pdf and b"/Type3" not in pdf, stem        # TrueType embedded, no Type 3
        if shutil.which("pdffonts"):
            listing = subprocess.run(["pdffonts", str(tmp_path / f"{stem}.pdf")], capture_output=True, text=True,
                                     check=True).stdout.splitlines()[2:]
            assert listing and all("TrueType" in ln and "Type 3" not in ln for ln in listing), listing
            assert all(ln.split()[-5] == "yes" for ln in listing), listing        # the "emb" column


def test_redraw_reproduces_a_folders_figures(folder, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    figures.redraw(folder, a)
    figures.redraw(folder, b)
    for stem in STEMS:
        assert (a / f"{stem}.png").read_bytes() == (b / f"{stem}.png").read_bytes(), stem


def test_a_folder_without_results_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="robustness.csv, seeds.csv or data_size.csv"):
        figures.redraw(tmp_path)
    (tmp_path / "metrics.csv").write_text("method\n")
    with pytest.raises(ValueError, match="runtime.csv"):
        figures.redraw(tmp_path)


def test_study_figures_redraw_from_their_csvs(tmp_path, captured):
    methods = ["cosserat", "pcc", "prbm", "scalexnet", "tmcalexpwmnet"]
    rows = [{"axis": axis, "size": n, "method": m, "family": registry.method_class(m).family,
             "mre_fc": 10.0 / n + k, "rmse_fc": 0.1, "coverage_2sigma": None, "n_frames": 10}
            for axis in ("train_sequences", "calibration_frames") for n in (2, 4, 8) for k, m in enumerate(methods)
            if axis == "train_sequences" or registry.method_class(m).family == "physics"]
    write_rows(rows, tmp_path / "data_size.csv")
    assert [p.name for p in figures.redraw(tmp_path)] == ["fig_data_size.png", "fig_data_size.pdf"]
    fig = captured["fig_data_size"]
    assert tuple(fig.get_size_inches()) == (style.DOUBLE_COLUMN_IN, 2.7)
    lines = _series(fig.axes[0])
    assert len(lines) == len(methods) and len({_look(h) for h in lines}) == len(methods)
    looks = style.styles_for([style.info(m) for m in methods])
    assert [h.get_color() for h in lines] == [looks[m].color for m in methods]     # compare.run's looks
    figures.main([str(tmp_path), "--methods", "cosserat,pcc"])
    assert len(_series(captured["fig_data_size"].axes[0])) == 2
    summary = [{"method": m, "family": registry.method_class(m).family, "mre_fc_mean": 2.0 + k, "mre_fc_lo": 1.5 + k,
                "mre_fc_hi": 2.5 + k} for k, m in enumerate(methods)]
    per_seed = [{"method": m, "seed": s, "mre_fc": 2.0 + k + 0.1 * s} for k, m in enumerate(methods) for s in range(3)]
    seeds = tmp_path / "seeds"
    seeds.mkdir()
    write_rows(summary, seeds / "seeds.csv")
    write_rows(per_seed, seeds / "seeds_per_seed.csv")
    figures.redraw(seeds)
    assert (seeds / "fig_seeds.pdf").read_bytes().count(b"/Type3") == 0
    assert len(captured["fig_seeds"].axes[0].get_xticklabels()) == len(methods)


def test_run_refuses_figure_methods_it_does_not_run(tmp_path, capsys):
    from compare.run import main
    with pytest.raises(SystemExit):
        main(["--methods", "cosserat", "--figure-methods", "pcc", "--out", str(tmp_path / "o")])
    assert "--figure-methods ['pcc'] not in --methods" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()                    # refused before anything was made


def test_coverage_figure_shows_contact_and_free_frames_and_marks_what_cannot_be_promised(tmp_path, captured):
    rows = [{"method": "cosserat", "coverage_2sigma": 0.97, "coverage_2sigma_contact": 0.94,
             "coverage_2sigma_free": 1.0, "uncertainty_note": "rig calibration did not converge"},
            {"method": "pcc", "coverage_2sigma": 0.99, "coverage_2sigma_contact": 0.98, "coverage_2sigma_free": 1.0,
             "uncertainty_note": ""},
            {"method": "scalexnet", "coverage_2sigma": float("nan")}]            # reports no σ: not drawn
    figures.fig_coverage(tmp_path, rows, figures.infos_of(["cosserat", "pcc", "scalexnet"]))
    fig = captured["fig_coverage"]
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels == [registry.method_class("cosserat").label + " *", registry.method_class("pcc").label]
    points = {tuple(np.round(line.get_xydata()[0], 3)) for line in ax.lines if len(line.get_xydata()) == 1}
    assert {(0.94, 0.0), (1.0, 0.0), (0.98, 1.0), (1.0, 1.0)} <= points
    assert any(f"* {labels[0][:-2]}: rig calibration did not converge" in t.get_text() for t in [fig._suptitle])
    assert (tmp_path / "fig_coverage.png").is_file() and (tmp_path / "fig_coverage.pdf").is_file()
