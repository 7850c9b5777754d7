"""What the studies write: CSV rows, Markdown/LaTeX tables and PNG + PDF figures."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import perturb
from .intervals import MIN_SEQUENCES
from .metrics import uncertainty_note_of, write_rows
from .registry import method_class
from .tables import _tex, note_letters

__all__ = ["write_rows", "robustness_table", "seeds_table", "ranking_table", "data_size_table",
           "robustness_figures", "seeds_figure", "data_size_figure", "write_table"]


def _label(name: str) -> str:
    try:
        return method_class(name).label or name
    except ValueError:
        return name


def _num(v) -> float:
    """A cell as a float (NaN for None, text or a missing value): rows read back from CSV may hold either."""
    return float(v) if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) else np.nan


def _fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}" if isinstance(v, (float, np.floating)) else str(v)


def _markdown(header: list, body: list) -> str:
    def cell(c):
        return str(c).replace("|", "\\|")
    lines = ["| " + " | ".join(map(cell, header)) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(map(cell, r)) + " |" for r in body]
    return "\n".join(lines) + "\n"


def _latex(header: list, body: list, caption: str) -> str:
    cols = "l" + "r" * (len(header) - 1)
    esc = [[_tex(c) for c in row] for row in [header] + body]
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{_tex(caption)}}}",
             rf"\begin{{tabular}}{{{cols}}}",
             r"\toprule", " & ".join(esc[0]) + r" \\", r"\midrule"]
    lines += [" & ".join(r) + r" \\" for r in esc[1:]]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def write_table(out, stem: str, header: list, body: list, caption: str, note: str = "") -> tuple[Path, Path]:
    """Write OUT/stem.md (caption, table, note) and OUT/stem.tex (booktabs) -> their paths."""
    out = Path(out)
    md = out / f"{stem}.md"
    md.write_text(f"**{caption}**\n\n" + _markdown(header, body) + (f"\n{note}\n" if note else ""))
    tex = out / f"{stem}.tex"
    tex.write_text(_latex(header, body, caption + (f" {note}" if note else "")))
    return md, tex


def _mag(r) -> str:
    m = r["magnitude"]
    if r["perturbation"] == perturb.BASELINE:
        return "–"
    return f"{m:+g} {r['unit']}".strip() if isinstance(m, (int, float)) else str(m)


def _coverages(r: dict, marks: dict, suffix: str = "") -> list[str]:
    """A row's 2σ coverage on contact frames (with its uncertainty note's mark) and on free frames -> 2 cells."""
    return [_fmt(r.get(f"coverage_2sigma_contact{suffix}")) + _mark(r, marks),
            _fmt(r.get(f"coverage_2sigma_free{suffix}"))]


def _mark(r: dict, marks: dict) -> str:
    """' (a)' when the row's uncertainty note has mark a in ``marks``, else ''."""
    m = marks.get(uncertainty_note_of(r))
    return f" ({m})" if m else ""


def _note_marks(rows: list) -> dict:
    """{uncertainty note: letter} for the distinct non-empty notes of a table's rows, in order (a, b, ...)."""
    notes = [n for n in dict.fromkeys(uncertainty_note_of(r) for r in rows) if n]
    return note_letters(notes)


def _coverage_note(marks: dict) -> str:
    """The footnote of a table's coverage columns: what they count and each marked note."""
    text = ("2σ cov.: the fraction of force components within two of the method's own standard deviations, on "
            "contact frames and on free frames (about 0.95 when the uncertainty is honest; – where the method "
            "reports none).")
    return text + _marked_notes(marks)


def _marked_notes(marks: dict) -> str:
    """' (a) The uncertainty cannot be promised: <note>.' for each marked note (the tables' footnote)."""
    return "".join(f" ({m}) The uncertainty cannot be promised: {n}." for n, m in marks.items())


# --- robustness ------------------------------------------------------------------------------------------
def robustness_table(rows: list, out, label: str) -> None:
    """table_robustness.md/.tex: one row per perturbation and magnitude, |Fc| MRE (change vs baseline) per method."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cells = {}
    for r in rows:
        cells[(r["perturbation"], str(r["magnitude"]), r["method"])] = r
    keys = list(dict.fromkeys((r["perturbation"], str(r["magnitude"])) for r in rows))
    keys.sort(key=lambda k: (k[0] != perturb.BASELINE,))
    marks = _note_marks(rows)
    body = []
    for p, m in keys:
        any_r = next(r for r in rows if r["perturbation"] == p and str(r["magnitude"]) == m)
        name = "baseline (as declared)" if p == perturb.BASELINE else perturb.perturbation(p).label
        row = [name, _mag(any_r)]
        for meth in methods:
            r = cells.get((p, m, meth))
            if r is None:
                row.append("n/a")
            elif not math.isfinite(r["mre_fc"]):
                row.append(f"no estimate (0/{r['n_test_frames']})")
            elif p == perturb.BASELINE:
                row.append(_fmt(r["mre_fc"]) + _mark(r, marks))
            else:
                star = "*" if r.get("delta_significant") else ""
                row.append(f"{_fmt(r['mre_fc'])} ({r['delta_mre_fc']:+.2f}{star}){_mark(r, marks)}")
        body.append(row)
    write_table(out, "table_robustness", ["perturbation", "magnitude"] + [_label(m) for m in methods], body,
                f"|Fc| MRE (%) under perturbations of what the pipeline is told, measured on {label}; in brackets "
                "the change against the baseline (*: significant, its paired-bootstrap 95 % interval over test "
                "sequences excludes 0).",
                "n/a: the perturbation does not reach the method's inputs (networks never read the declared rig). "
                "No estimate: no test frame gave a converged (trusted) estimate." + _marked_notes(marks))


def _styles(methods: list) -> tuple[dict, dict]:
    """({name: style.Info}, {name: style.Style}) of a study's methods: the looks of compare.run's figures."""
    from . import style
    infos = [style.info(m) for m in methods]
    return {i.name: i for i in infos}, style.styles_for(infos)


def robustness_figures(rows: list, out) -> list[Path]:
    """fig_robustness.png/.pdf (|Fc| MRE) and fig_robustness_coverage.png/.pdf (2σ coverage on contact frames,
    where a free frame estimated free is covered trivially): one panel per
    perturbation, magnitude on x (0 = baseline), one line per method in its compare.style look."""
    from . import style
    from .figures import plt, save_figure      # matplotlib on the Agg backend, imported on first use
    names = [p for p in dict.fromkeys(r["perturbation"] for r in rows) if p != perturb.BASELINE]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    base = {r["method"]: r for r in rows if r["perturbation"] == perturb.BASELINE}
    infos, styles = _styles(methods)
    written = []
    for key, stem, ylabel in (("mre_fc", "fig_robustness", "|Fc| MRE (%)"),
                              ("coverage_2sigma_contact", "fig_robustness_coverage", "2σ coverage, contact")):
        with plt.rc_context(style.RC):
            n = max(1, len(names))
            ncol = min(n, 3)
            nrow = int(np.ceil(n / ncol))
            fig, axes = plt.subplots(nrow, ncol, figsize=(style.DOUBLE_COLUMN_IN, 1.9 * nrow + 0.5), squeeze=False,
                                     layout="constrained")
            for ax, p in zip(axes.flat, names):
                pert = perturb.perturbation(p)
                missing = []
                for meth in methods:
                    mine = [r for r in rows if r["perturbation"] == p and r["method"] == meth]
                    if not mine or not np.isfinite([_num(r.get(key)) for r in mine]).any():
                        continue
                    if pert.name == "tip_cap":
                        xs, lab = [0.0, 1.0], ["declared", "swapped"]
                        ys = [_num(base[meth].get(key)) if meth in base else np.nan, _num(mine[0].get(key))]
                        ax.set_xticks(xs, lab)
                    else:
                        pts = sorted([(float(r["magnitude"]), _num(r.get(key))) for r in mine]
                                     + ([(0.0, _num(base[meth].get(key)))] if meth in base else []))
                        xs, ys = [a for a, _ in pts], [b for _, b in pts]
                    st = styles[meth]
                    ax.plot(xs, ys, marker=st.marker, ms=3, label=infos[meth].legend, **st.line())
                    missing += [(x, st.color) for x, y in zip(xs, ys) if not np.isfinite(y)]
                ax.ticklabel_format(axis="y", useOffset=False)
                if key == "coverage_2sigma_contact":
                    ax.axhline(0.95, color="0.6", lw=0.8, ls=":")
                    ax.set_ylim(0, 1.05)
                else:
                    ax.set_ylim(bottom=0)
                top = ax.get_ylim()[1]
                for x, c in missing:           # no trusted estimate on any test frame: an x at the top
                    ax.plot([x], [top * 0.97], "x", color=c, ms=6, mew=1.5)
                if missing:
                    ax.text(0.02, 0.9, "x: no estimate", transform=ax.transAxes, fontsize=6, color="0.3")
                ax.set_title(pert.label)
                ax.set_xlabel(pert.unit or "")
                ax.set_ylabel(ylabel)
                ax.grid(True)
            for ax in list(axes.flat)[len(names):]:
                ax.axis("off")
            handles, labels = [], []
            for ax in axes.flat:
                for h, lab in zip(*ax.get_legend_handles_labels()):
                    if lab not in labels:
                        handles.append(h)
                        labels.append(lab)
            style.legend_below(fig, handles, labels, ncol=min(len(labels), 4))
            written.extend(save_figure(fig, out, stem))
    return written


# --- seeds -----------------------------------------------------------------------------------------------
def seeds_table(summary: list, out, label: str, n_seeds: int, n_seq: int) -> None:
    """table_seeds.md/.tex: Table I with mean ± std over seeds and the 95 % bootstrap interval of |Fc| MRE."""
    body = []
    marks = _note_marks(summary)
    for r in summary:
        row = [_label(r["method"])]
        for a in ("fx", "fy", "fz", "fc"):
            row.append(f"{_fmt(r[f'mre_{a}_mean'])} ± {_fmt(r[f'mre_{a}_std'])}")
        row.append(f"[{_fmt(r['mre_fc_lo'])}, {_fmt(r['mre_fc_hi'])}]")
        row.append(f"{_fmt(r['rmse_fc_mean'], 3)} ± {_fmt(r['rmse_fc_std'], 3)}")
        row.extend(_coverages(r, marks, "_mean"))
        body.append(row)
    write_table(out, "table_seeds", ["method", "MRE Fx", "MRE Fy", "MRE Fz", "MRE |Fc|", "95 % CI |Fc|",
                                     "RMSE |Fc| (N)", "2σ cov. contact", "2σ cov. free"], body,
                f"Table I over {n_seeds} seeds, measured on {label}: MRE (%) mean ± std over seeds; 95 % bootstrap "
                f"interval of |Fc| MRE resampling the {n_seq} test sequences and the seeds.",
                "Physics seeds change the calibration frames drawn; network seeds the training (initialisation, "
                "dropout, batches; the validation split is the data's). No interval (–) from fewer than "
                f"{MIN_SEQUENCES} test sequences. Coverage: the mean over seeds. " + _coverage_note(marks))


def ranking_table(ranking: list, out) -> None:
    """table_ranking.md/.tex: each pair of methods, the paired-bootstrap |Fc| MRE difference and significance."""
    body = [[_label(r["better"]), _label(r["worse"]), f"{r['diff']:+.2f}", f"[{_fmt(r['lo'])}, {_fmt(r['hi'])}]",
             _fmt(r["p"], 3), "yes" if r["significant"] else "no" if math.isfinite(r["lo"]) else "–"]
            for r in ranking]
    write_table(out, "table_ranking", ["method A", "method B", "Δ MRE |Fc| (A − B)", "95 % CI", "p", "significant"],
                body, "Paired bootstrap of the |Fc| MRE difference over the same test frames: test sequences "
                "resampled (the same draw for both methods), each method's seeds resampled on their own.",
                "Significant: the 95 % interval of the difference excludes 0 (never from fewer than "
                f"{MIN_SEQUENCES} test sequences).")


def seeds_figure(summary: list, per_seed: list, out) -> list[Path]:
    """fig_seeds.png/.pdf: |Fc| MRE per method, seed mean with its bootstrap interval and each seed's value."""
    from . import style
    from .figures import plt, save_figure      # matplotlib on the Agg backend, imported on first use
    infos, styles = _styles([r["method"] for r in summary])
    with plt.rc_context(style.RC):
        fig, ax = plt.subplots(figsize=(style.SINGLE_COLUMN_IN if len(summary) <= 5 else style.DOUBLE_COLUMN_IN,
                                        2.6), layout="constrained")
        for i, r in enumerate(summary):
            st = styles[r["method"]]
            mean, lo, hi = _num(r["mre_fc_mean"]), _num(r["mre_fc_lo"]), _num(r["mre_fc_hi"])
            if np.isfinite(lo) and np.isfinite(hi):
                ax.errorbar([i], [mean], yerr=[[max(mean - lo, 0)], [max(hi - mean, 0)]], fmt="none",
                            ecolor=st.color, elinewidth=1.0, capsize=3)
            ax.plot([i], [mean], ms=5, **st.point())
            v = [_num(s["mre_fc"]) for s in per_seed if s["method"] == r["method"]]
            ax.plot(np.full(len(v), i + 0.22), v, "x", color="0.4", ms=3.5, mew=0.8)
        ax.set_xticks(range(len(summary)), [infos[r["method"]].legend for r in summary], rotation=35, ha="right")
        for tick, r in zip(ax.get_xticklabels(), summary):
            tick.set_color(styles[r["method"]].color)
        ax.set_ylabel("|Fc| MRE (%)")
        ax.set_ylim(bottom=0)
        ax.set_title("seed mean, 95 % CI; x: each seed")
        ax.grid(True, axis="y")
        return save_figure(fig, out, "fig_seeds")


# --- data size -------------------------------------------------------------------------------------------
def data_size_table(rows: list, out, label: str) -> None:
    """table_data_size.md/.tex: |Fc| MRE per method at each training-set size and calibration-frame count."""
    body = []
    marks = _note_marks(rows)
    for axis, title in (("train_sequences", "training sequences"), ("calibration_frames", "calibration frames")):
        mine = [r for r in rows if r["axis"] == axis]
        for n in sorted({r["size"] for r in mine}):
            for r in [r for r in mine if r["size"] == n]:
                body.append([title, str(n), _label(r["method"]), _fmt(r["mre_fc"]), _fmt(r["rmse_fc"], 3),
                             *_coverages(r, marks), str(r["n_frames"])])
    write_table(out, "table_data_size", ["axis", "size", "method", "MRE |Fc|", "RMSE |Fc| (N)", "2σ cov. contact",
                                         "2σ cov. free", "frames used"], body,
                f"|Fc| MRE (%) against the amount of training data, measured on {label}.",
                "Training sequences: networks train on them, physics calibrates on them; calibration frames: "
                "free + contact frames of the physics calibration (all training sequences). " + _coverage_note(marks))


def data_size_figure(rows: list, out, crossing: dict | None) -> list[Path]:
    """fig_data_size.png/.pdf: (a) |Fc| MRE vs training sequences, every method; (b) physics vs calibration frames."""
    from matplotlib.ticker import NullFormatter
    from . import style
    from .figures import plt, save_figure      # matplotlib on the Agg backend, imported on first use
    methods = list(dict.fromkeys(r["method"] for r in rows))
    infos, styles = _styles(methods)
    with plt.rc_context(style.RC):
        fig, axes = plt.subplots(1, 2, figsize=(style.DOUBLE_COLUMN_IN, 2.7), layout="constrained")
        for ax, axis, xlabel in ((axes[0], "train_sequences", "training sequences"),
                                 (axes[1], "calibration_frames", "calibration frames (free + contact)")):
            for m in methods:
                pts = sorted((r["size"], _num(r["mre_fc"])) for r in rows if r["axis"] == axis and r["method"] == m)
                if pts:
                    st = styles[m]
                    ax.plot(*zip(*pts), marker=st.marker, ms=3, label=infos[m].legend, **st.line())
            ax.set_xscale("log")
            sizes = sorted({r["size"] for r in rows if r["axis"] == axis})
            if sizes:
                ax.set_xticks(sizes, [str(n) for n in sizes])
                ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_xlabel(xlabel)
            ax.set_ylabel("|Fc| MRE (%)")
            ax.set_ylim(bottom=0)
            ax.grid(True, which="both")
        if crossing:
            axes[0].axvline(crossing["size"], color="0.5", ls=":", lw=1)
        axes[0].set_title("(a) networks train, physics calibrates")
        axes[1].set_title("(b) physics calibration frames")
        handles, labels = axes[0].get_legend_handles_labels()
        style.legend_below(fig, handles, labels, ncol=min(len(labels), 5))
        return save_figure(fig, out, "fig_data_size")
