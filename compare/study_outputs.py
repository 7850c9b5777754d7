"""What the studies write: CSV rows, Markdown/LaTeX tables and PNG + PDF figures."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import perturb
from .intervals import MIN_SEQUENCES
from .metrics import write_rows
from .registry import method_class
from .tables import _tex

__all__ = ["write_rows", "robustness_table", "seeds_table", "ranking_table", "data_size_table",
           "robustness_figures", "seeds_figure", "data_size_figure", "write_table"]


def _label(name: str) -> str:
    try:
        return method_class(name).label or name
    except ValueError:
        return name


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


# --- robustness ------------------------------------------------------------------------------------------
def robustness_table(rows: list, out, label: str) -> None:
    """table_robustness.md/.tex: one row per perturbation and magnitude, |Fc| MRE (change vs baseline) per method."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cells = {}
    for r in rows:
        cells[(r["perturbation"], str(r["magnitude"]), r["method"])] = r
    keys = list(dict.fromkeys((r["perturbation"], str(r["magnitude"])) for r in rows))
    keys.sort(key=lambda k: (k[0] != perturb.BASELINE,))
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
                row.append(_fmt(r["mre_fc"]))
            else:
                star = "*" if r.get("delta_significant") else ""
                row.append(f"{_fmt(r['mre_fc'])} ({r['delta_mre_fc']:+.2f}{star})")
        body.append(row)
    write_table(out, "table_robustness", ["perturbation", "magnitude"] + [_label(m) for m in methods], body,
                f"|Fc| MRE (%) under perturbations of what the pipeline is told, measured on {label}; in brackets "
                "the change against the baseline (*: significant, its paired-bootstrap 95 % interval over test "
                "sequences excludes 0).",
                "n/a: the perturbation does not reach the method's inputs (networks never read the declared rig). "
                "No estimate: no test frame gave a converged (trusted) estimate.")


def robustness_figures(rows: list, out) -> list[Path]:
    """fig_robustness.png/.pdf (|Fc| MRE) and fig_robustness_coverage.png/.pdf (2σ coverage): one panel per
    perturbation, magnitude on x (0 = baseline), one line per method."""
    from .figures import plt, save_figure      # matplotlib on the Agg backend, imported on first use
    names = [p for p in dict.fromkeys(r["perturbation"] for r in rows) if p != perturb.BASELINE]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    base = {r["method"]: r for r in rows if r["perturbation"] == perturb.BASELINE}
    colours = {m: f"C{i}" for i, m in enumerate(methods)}
    written = []
    for key, stem, ylabel in (("mre_fc", "fig_robustness", "|Fc| MRE (%)"),
                              ("coverage_2sigma", "fig_robustness_coverage", "2σ coverage")):
        n = max(1, len(names))
        ncol = min(n, 3)
        nrow = int(np.ceil(n / ncol))
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.0 * ncol, 3.0 * nrow), squeeze=False)
        for ax, p in zip(axes.flat, names):
            pert = perturb.perturbation(p)
            missing = []
            for meth in methods:
                mine = [r for r in rows if r["perturbation"] == p and r["method"] == meth]
                if not mine or (key == "coverage_2sigma" and not np.isfinite([r[key] for r in mine]).any()):
                    continue
                if pert.name == "tip_cap":
                    xs, lab = [0.0, 1.0], ["declared", "swapped"]
                    ys = [base[meth][key] if meth in base else np.nan, mine[0][key]]
                    ax.set_xticks(xs, lab)
                else:
                    pts = sorted([(float(r["magnitude"]), r[key]) for r in mine]
                                 + ([(0.0, base[meth][key])] if meth in base else []))
                    xs, ys = [a for a, _ in pts], [b for _, b in pts]
                style = "-" if method_class(meth).family == "physics" else "--"
                ax.plot(xs, ys, style, marker="o", ms=3, color=colours[meth], label=_label(meth))
                missing += [(x, colours[meth]) for x, y in zip(xs, ys) if not np.isfinite(y)]
            ax.ticklabel_format(axis="y", useOffset=False)
            if key == "coverage_2sigma":
                ax.axhline(0.95, color="0.6", lw=0.8, ls=":")
                ax.set_ylim(0, 1.05)
            else:
                ax.set_ylim(bottom=0)
            top = ax.get_ylim()[1]
            for x, c in missing:           # no trusted estimate on any test frame: an x at the top
                ax.plot([x], [top * 0.97], "x", color=c, ms=7, mew=2)
            if missing:
                ax.text(0.02, 0.9, "x: no estimate", transform=ax.transAxes, fontsize=7, color="0.3")
            ax.set_title(pert.label, fontsize=10)
            ax.set_xlabel(pert.unit or "")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(names):]:
            ax.axis("off")
        handles, labels = [], []
        for ax in axes.flat:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        if handles:
            fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        written.extend(save_figure(fig, out, stem, dpi=130, crop=False))
    return written


# --- seeds -----------------------------------------------------------------------------------------------
def seeds_table(summary: list, out, label: str, n_seeds: int, n_seq: int) -> None:
    """table_seeds.md/.tex: Table I with mean ± std over seeds and the 95 % bootstrap interval of |Fc| MRE."""
    body = []
    for r in summary:
        row = [_label(r["method"])]
        for a in ("fx", "fy", "fz", "fc"):
            row.append(f"{_fmt(r[f'mre_{a}_mean'])} ± {_fmt(r[f'mre_{a}_std'])}")
        row.append(f"[{_fmt(r['mre_fc_lo'])}, {_fmt(r['mre_fc_hi'])}]")
        row.append(f"{_fmt(r['rmse_fc_mean'], 3)} ± {_fmt(r['rmse_fc_std'], 3)}")
        row.append(_fmt(r["coverage_2sigma_mean"]))
        body.append(row)
    write_table(out, "table_seeds", ["method", "MRE Fx", "MRE Fy", "MRE Fz", "MRE |Fc|", "95 % CI |Fc|",
                                     "RMSE |Fc| (N)", "2σ cov."], body,
                f"Table I over {n_seeds} seeds, measured on {label}: MRE (%) mean ± std over seeds; 95 % bootstrap "
                f"interval of |Fc| MRE resampling the {n_seq} test sequences and the seeds.",
                "Physics seeds change the calibration frames drawn; network seeds the training (initialisation, "
                "batches, validation split). No interval (–) from fewer than "
                f"{MIN_SEQUENCES} test sequences.")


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
    from .figures import plt, save_figure      # matplotlib on the Agg backend, imported on first use
    fig, ax = plt.subplots(figsize=(max(4.5, 1.0 + 0.8 * len(summary)), 3.4))
    for i, r in enumerate(summary):
        c = "C0" if r["family"] == "physics" else "C1"
        lo, hi = r["mre_fc_lo"], r["mre_fc_hi"]
        ax.errorbar([i], [r["mre_fc_mean"]], yerr=[[max(r["mre_fc_mean"] - lo, 0)], [max(hi - r["mre_fc_mean"], 0)]],
                    fmt="o", color=c, capsize=4)
        v = [s["mre_fc"] for s in per_seed if s["method"] == r["method"]]
        ax.plot(np.full(len(v), i + 0.18), v, "x", color="0.4", ms=4)
    ax.set_xticks(range(len(summary)), [_label(r["method"]) for r in summary], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("|Fc| MRE (%)")
    ax.set_title("seed mean, 95 % CI (sequences + seeds); x: each seed", fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return save_figure(fig, out, "fig_seeds", dpi=130, crop=False)


# --- data size -------------------------------------------------------------------------------------------
def data_size_table(rows: list, out, label: str) -> None:
    """table_data_size.md/.tex: |Fc| MRE per method at each training-set size and calibration-frame count."""
    body = []
    for axis, title in (("train_sequences", "training sequences"), ("calibration_frames", "calibration frames")):
        mine = [r for r in rows if r["axis"] == axis]
        for n in sorted({r["size"] for r in mine}):
            for r in [r for r in mine if r["size"] == n]:
                body.append([title, str(n), _label(r["method"]), _fmt(r["mre_fc"]), _fmt(r["rmse_fc"], 3),
                             _fmt(r.get("coverage_2sigma")), str(r["n_frames"])])
    write_table(out, "table_data_size", ["axis", "size", "method", "MRE |Fc|", "RMSE |Fc| (N)", "2σ cov.",
                                         "frames used"], body,
                f"|Fc| MRE (%) against the amount of training data, measured on {label}.",
                "Training sequences: networks train on them, physics calibrates on them; calibration frames: "
                "free + contact frames of the physics calibration (all training sequences).")


def data_size_figure(rows: list, out, crossing: dict | None) -> list[Path]:
    """fig_data_size.png/.pdf: (a) |Fc| MRE vs training sequences, every method; (b) physics vs calibration frames."""
    from .figures import plt, save_figure      # matplotlib on the Agg backend, imported on first use
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.6))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for ax, axis, xlabel in ((axes[0], "train_sequences", "training sequences"),
                             (axes[1], "calibration_frames", "calibration frames (free + contact)")):
        for i, m in enumerate(methods):
            pts = sorted((r["size"], r["mre_fc"]) for r in rows if r["axis"] == axis and r["method"] == m)
            if pts:
                style = "-" if method_class(m).family == "physics" else "--"
                ax.plot(*zip(*pts), style, marker="o", ms=3, color=f"C{i}", label=_label(m))
        ax.set_xscale("log")
        sizes = sorted({r["size"] for r in rows if r["axis"] == axis})
        if sizes:
            from matplotlib.ticker import NullFormatter
            ax.set_xticks(sizes, [str(n) for n in sizes])
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(xlabel)
        ax.set_ylabel("|Fc| MRE (%)")
        ax.grid(alpha=0.3, which="both")
    if crossing:
        axes[0].axvline(crossing["size"], color="0.5", ls=":", lw=1)
    axes[0].set_title("(a) networks train, physics calibrates", fontsize=9)
    axes[1].set_title("(b) physics calibration frames", fontsize=9)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out, "fig_data_size", dpi=130, crop=False)
