"""Table I (ablation layout) and Table II (related work) as Markdown and LaTeX (booktabs).

Measured rows come from this run's metrics; cited rows come from compare.cited and are labelled so.
"""
from __future__ import annotations

import math
from pathlib import Path

from . import cited
from .metrics import uncertainty_note_of
from .style import without_aliases

AXES = ("fx", "fy", "fz", "fc")
AXIS_NAMES = ("Fx", "Fy", "Fz", "\\|Fc\\|")


def _gt(method) -> bool:
    return bool(getattr(method, "uses_ground_truth", False))


OWN = "this toolkit's own method"


def _own(method) -> str:
    """'; this toolkit's own method' for the toolkit's own estimators (the hybrids), else ''."""
    return f"; {OWN}" if getattr(method, "own", False) else ""


def _tex(text: str) -> str:
    """Escape LaTeX special characters of a plain string; the symbols the tables use become math (pdflatex needs
    no package for them)."""
    rep = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
           "{": r"\{", "}": r"\}", "~": r"$\sim$", "^": r"\^{}", "|": r"$|$", "→": r"$\to$", "†": r"$^\dagger$",
           "±": r"$\pm$", "σ": r"$\sigma$", "Δ": r"$\Delta$", "−": r"$-$", "↔": r"$\leftrightarrow$", "–": "--",
           "°": r"$^\circ$", "≤": r"$\leq$", "≥": r"$\geq$", "×": r"$\times$", "≈": r"$\approx$", "·": r"$\cdot$",
           "✓": r"$\checkmark$", "✗": r"$\times$", "<": r"$<$", ">": r"$>$"}
    return "".join(rep.get(c, c) for c in str(text))


def _flag(v, tex: bool) -> str:
    if v is None:
        return "–" if not tex else "--"
    if v == "concat":
        return "concat" if not tex else r"concat."
    if v:
        return "✓" if not tex else r"$\checkmark$"
    return "✗" if not tex else r"$\times$"


def _num(v, digits: int) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


COVERAGE_CONTACT = "coverage_2sigma_contact"


def _measured(metrics: list[dict]) -> list[dict]:
    """The metrics rows a table shows: an alias (hybrid beside hybrid-token) once, under the method's own name."""
    keep = set(without_aliases([m["method"] for m in metrics]))
    return [m for m in metrics if m["method"] in keep]


def _dropped_aliases(metrics: list[dict]) -> list[str]:
    keep = set(without_aliases([m["method"] for m in metrics]))
    return [m["method"] for m in metrics if m["method"] not in keep]


def _coverage_key(metrics: list[dict]) -> str:
    """The coverage column Table I shows: on contact frames where the metrics have it, else over all frames."""
    return COVERAGE_CONTACT if any(COVERAGE_CONTACT in m for m in metrics) else "coverage_2sigma"


def _note_marks(rows: list[dict]) -> dict:
    """{row label: letter} for the measured rows with a non-empty uncertainty note (a, b, ...)."""
    noted = [r for r in rows if r.get("note")]
    return note_letters(r["label"] for r in noted)


def note_letters(keys) -> dict:
    """{key: letter} for the keys in order (a, b, ...): the marks that tie a table's values to its footnotes."""
    return {key: "abcdefghijklmnopqrstuvwxyz"[k % 26] for k, key in enumerate(keys)}


def ablation_rows(metrics: list[dict], methods: dict, dataset_label: str) -> list[dict]:
    """Rows of Table I: measured methods first (as run, an alias once), then the paper's cited Table I rows."""
    rows = []
    cov = _coverage_key(metrics)
    for m in _measured(metrics):
        meth = methods.get(m["method"])
        inputs = getattr(meth, "inputs", None)
        label = (getattr(meth, "label", m["method"]) or m["method"]) + (" †" if _gt(meth) else "")
        rows.append({"label": label, "name": m["method"], "gt": _gt(meth),
                     "inputs": (inputs.multi_inputs, inputs.pwm_info, inputs.time_series) if inputs else
                     (None, None, None),
                     "rmse": tuple(m[f"rmse_{a}"] for a in AXES), "mre": tuple(m[f"mre_{a}"] for a in AXES),
                     "source": f"measured on {dataset_label}{_own(meth)}", "n_frames": m["n_frames"], "measured": True,
                     "coverage": m.get(cov), "note": uncertainty_note_of(m)})
    for c in cited.TABLE_I:
        rows.append({"label": c["label"], "name": "", "gt": False, "inputs": c["inputs"], "rmse": c["rmse"], "mre": c["mre"],
                     "source": cited.TABLE_I_SOURCE, "n_frames": None, "measured": False, "coverage": None,
                     "note": ""})
    return rows


def _ablation_cells(r: dict, best: dict, tex: bool) -> list[str]:
    cells = []
    for kind, digits in (("rmse", 3), ("mre", 2)):
        for j in range(4):
            v = r[kind][j]
            s = _num(v, digits)
            if r["measured"] and not r["gt"] and not math.isnan(v) and v == best[(kind, j)]:
                s = f"**{s}**" if not tex else rf"\textbf{{{s}}}"
            cells.append(s)
    return cells


def _coverage_text(cov_key: str) -> tuple[str, str]:
    """(markdown, LaTeX) description of the coverage column."""
    frames = "contact frames" if cov_key == COVERAGE_CONTACT else "all test frames"
    md = (f"2σ coverage ({frames}): the fraction of force components within two of the method's own standard "
          "deviations (methods that report one; about 0.95 when the uncertainty is honest)")
    return md, (rf"Cov.: fraction of force components on {frames} within $2\sigma$ of the method's own "
                r"uncertainty (about 0.95 when it is honest)")


def _alias_text(metrics: list[dict]) -> str:
    from .style import alias_of
    return " ".join(f"{a} is {alias_of(a)} under another name: shown once." for a in _dropped_aliases(metrics))


def _notes(rows: list[dict], marks: dict, tex: bool) -> list[str]:
    """The uncertainty notes of the marked rows, one line each ("a: label: note")."""
    out = []
    for r in rows:
        if r["label"] in marks:
            if tex:
                out.append(rf"$^{{{marks[r['label']]}}}$\,{_tex(r['label'])}: {_tex(r['note'])}")
            else:
                out.append(f"{marks[r['label']]}: {r['label']}: {r['note']}")
    return out


def table_ablation(metrics: list[dict], methods: dict, dataset_label: str) -> tuple[str, str]:
    """Table I layout (inputs, RMSE N and MRE % per axis and |Fc|, 2σ coverage) -> (markdown, latex). Best
    measured in bold; the LaTeX fits a double-column ``table*`` (about 7.2 in), its source said in the caption."""
    rows = ablation_rows(metrics, methods, dataset_label)
    measured = [r for r in rows if r["measured"] and not r["gt"]]
    best = {(k, j): min([r[k][j] for r in measured if not math.isnan(r[k][j])] or [float("nan")])
            for k in ("rmse", "mre") for j in range(4)}
    cov_key = _coverage_key(metrics)
    cov_md, cov_tex = _coverage_text(cov_key)
    marks = _note_marks(rows)
    alias = _alias_text(metrics)
    head = (["Method", "Multi-inputs", "PWM-info", "Time-series"] + [f"RMSE {a} (N)" for a in AXIS_NAMES]
            + [f"MRE {a} (%)" for a in AXIS_NAMES]
            + ["2σ coverage" + (" (contact)" if cov_key == COVERAGE_CONTACT else ""), "Frames", "Source"])
    md = ["**Table I layout: ablation.** RMSE in N, MRE in % of Fmax (one scalar: the largest true |F| of the "
          "evaluated split). Best measured estimator in bold; † marks diagnostic bounds fed with ground truth "
          "(true centreline and/or tension, or ground-truth mask and metric depth), not estimators. " + cov_md +
          ". Cited rows are the paper's (real rig) and are not comparable number-for-number with rows measured "
          "here." + (f" {alias}" if alias else "") + (" Letters mark a method whose uncertainty check did not "
                                                      "reach its target (notes below)." if marks else ""), "",
          "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        label = r["label"] + (f" ({marks[r['label']]})" if r["label"] in marks else "")
        cells = ([label] + [_flag(v, False) for v in r["inputs"]] + _ablation_cells(r, best, False)
                 + [_num(r["coverage"], 2), str(r["n_frames"]) if r["n_frames"] is not None else "–", r["source"]])
        md.append("| " + " | ".join(cells) + " |")
    md += [""] + [f"- {n}" for n in _notes(rows, marks, False)] if marks else []
    ncol = 13
    tex = [r"% Table I layout, generated by compare.run. Needs \usepackage{booktabs,amssymb,multirow,array}.",
           r"\begin{table*}[t]", r"\centering", r"\footnotesize", r"\setlength{\tabcolsep}{3.2pt}",
           r"\caption{Ablation (Table I layout). RMSE in N, MRE in \% of $F_{max}$ (the largest true $|F|$ of the "
           r"evaluated split). Measured rows: this toolkit on " + _tex(dataset_label) + r"; best measured "
           r"estimator in bold; (ours): this toolkit's own methods. Cited rows: the paper's Table I (real rig, "
           r"800 test sequences), not comparable number-for-number. $^\dagger$: diagnostic bound fed with ground "
           r"truth. MI, PWM, TS: multi-inputs, PWM information, time series. " + cov_tex + "."
           + (" " + _tex(alias) if alias else "") + r"}", r"\label{tab:ablation_measured}",
           r"\begin{tabular}{@{}>{\raggedright\arraybackslash}p{4.4cm}ccc|cccc|cccc|c@{}}", r"\toprule",
           r"\multirow{2}{*}{Method} & \multicolumn{3}{c|}{Inputs} & \multicolumn{4}{c|}{RMSE (N)} & "
           r"\multicolumn{4}{c|}{MRE (\%)} & \multirow{2}{*}{Cov.} \\",
           r"\cmidrule{2-4} \cmidrule{5-8} \cmidrule{9-12}",
           r" & MI & PWM & TS & $F_x$ & $F_y$ & $F_z$ & $|F_c|$ & $F_x$ & $F_y$ & $F_z$ & $|F_c|$ & \\", r"\midrule",
           rf"\multicolumn{{{ncol}}}{{@{{}}l}}{{\emph{{Measured}}}} \\"]
    prev_measured = True
    for r in rows:
        if prev_measured and not r["measured"]:
            tex += [r"\midrule", rf"\multicolumn{{{ncol}}}{{@{{}}l}}{{\emph{{Cited}}}} \\"]
        prev_measured = r["measured"]
        label = _tex(r["label"]) + (rf"$^{{{marks[r['label']]}}}$" if r["label"] in marks else "")
        cells = ([label] + [_flag(v, True) for v in r["inputs"]] + _ablation_cells(r, best, True)
                 + [_num(r["coverage"], 2).replace("–", "--")])
        tex.append(" & ".join(cells) + r" \\")
    tex += [r"\bottomrule", r"\end{tabular}"]
    if marks:
        tex += [r"\par\smallskip\parbox{\textwidth}{\raggedright Uncertainty check not met:\\"
                + "\\\\\n".join(_notes(rows, marks, True)) + "}"]
    tex += [r"\end{table*}"]
    return "\n".join(md) + "\n", "\n".join(tex) + "\n"


def related_rows(metrics: list[dict], runtime: list[dict], methods: dict, dataset_label: str) -> list[dict]:
    """Rows of Table II: every cited row of the paper, then one measured row per method run here (an alias once)."""
    rows = []
    for c in cited.TABLE_II:
        rows.append({**c, "mre_text": f"{c['mre']:g}%" if c["mre"] is not None else "–",
                     "time_text": c["time"] or "–", "source": "cited" + (f" [{c['cite']}]" if c["cite"] else
                                                                          " (paper)")})
    times = {r["method"]: r["ms_per_frame"] for r in runtime}
    for m in _measured(metrics):
        meth = methods.get(m["method"])
        ms = times.get(m["method"], float("nan"))
        gt = " †" if _gt(meth) else ""
        who = "This toolkit (own method)" if getattr(meth, "own", False) else "This toolkit"
        rows.append({"group": "(c)", "contributors": f"{who}: {getattr(meth, 'label', m['method'])}{gt}",
                     "label": f"{getattr(meth, 'label', m['method'])}{gt}",
                     "cite": None, "method": getattr(meth, "approach", "–"), "sensor": getattr(meth, "sensor", "–"),
                     "deflection": getattr(meth, "deflection", "3D"), "mre": m["mre_fc"],
                     "mre_text": _num(m["mre_fc"], 2) + "%", "time_text": f"{ms:.1f} ms" if not math.isnan(ms)
                     else "–", "source": f"measured on {dataset_label}{_own(meth)}"})
    return rows


def table_related_work(metrics: list[dict], runtime: list[dict], methods: dict, dataset_label: str
                       ) -> tuple[str, str]:
    """Table II (related work, MRE of |F| and time per frame), cited rows + measured rows -> (markdown, latex);
    the LaTeX fits a double-column ``table*`` (about 7.2 in)."""
    rows = related_rows(metrics, runtime, methods, dataset_label)
    head = ["Group", "Contributors", "Method", "Sensor", "Deflection", "Mean relative error", "Time per frame",
            "Source"]
    groups = "; ".join(f"{k} {v}" for k, v in cited.TABLE_II_GROUPS.items())
    alias = _alias_text(metrics)
    md = ["**Table II: related work.** Groups: " + groups + ". Cited rows are the paper's Table II (each from "
          "its own rig); measured rows are |Fc| MRE (% of Fmax) and mean compute time per frame on this machine; "
          "† marks diagnostic bounds fed with ground truth." + (f" {alias}" if alias else ""),
          "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        md.append("| " + " | ".join([r["group"], r["contributors"], r["method"], r["sensor"], r["deflection"],
                                     r["mre_text"], r["time_text"], r["source"]]) + " |")
    tex = [r"% Table II, generated by compare.run. Needs \usepackage{booktabs,array}.", r"\begin{table*}[t]",
           r"\centering", r"\footnotesize", r"\setlength{\tabcolsep}{3.2pt}",
           r"\caption{Accuracy comparison of tip-force estimation (-- for absence). Group (a): "
           r"elastic rod without actuation; (b): soft robot with actuation (both cited from the paper); (c): "
           r"measured by this toolkit on " + _tex(dataset_label) + r", mean relative error of $|F|$ in \% of "
           r"$F_{max}$ and mean compute time per frame on the machine that ran it; own: this toolkit's own "
           r"methods; $^\dagger$: diagnostic bound fed with ground truth." + (" " + _tex(alias) if alias else "")
           + r"}", r"\label{tab:related_measured}",
           r"\begin{tabular}{@{}l>{\raggedright\arraybackslash}p{3.9cm}>{\raggedright\arraybackslash}p{2.3cm}"
           r">{\raggedright\arraybackslash}p{2.6cm}cr>{\raggedright\arraybackslash}p{2.0cm}l@{}}", r"\toprule",
           r"Group & Contributors & Method & Sensor & Deflection & MRE & Time per frame & Source \\",
           r"\midrule"]
    prev = None
    for r in rows:
        if prev is not None and r["group"] != prev:
            tex.append(r"\midrule")
        measured = not r["source"].startswith("cited")
        contrib = _tex(r["label"] if measured else r["contributors"]) + (rf"~\cite{{{r['cite']}}}" if r["cite"]
                                                                         else "")
        src = ("measured, own" if OWN in r["source"] else "measured") if measured else "cited"
        tex.append(" & ".join([r["group"] if r["group"] != prev else "", contrib, _tex(r["method"]),
                               _tex(r["sensor"]), r["deflection"], _tex(r["mre_text"]).replace("–", "--"),
                               _tex(r["time_text"]).replace("–", "--"), src]) + r" \\")
        prev = r["group"]
    tex += [r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(md) + "\n", "\n".join(tex) + "\n"


def write_tables(out: Path, metrics: list[dict], runtime: list[dict], methods: dict, dataset_label: str) -> list:
    """Write table_ablation.md/.tex and table_related_work.md/.tex into out; returns the paths."""
    out = Path(out)
    paths = []
    for stem, (md, tex) in (("table_ablation", table_ablation(metrics, methods, dataset_label)),
                            ("table_related_work", table_related_work(metrics, runtime, methods, dataset_label))):
        for ext, text in (("md", md), ("tex", tex)):
            p = out / f"{stem}.{ext}"
            p.write_text(text, encoding="utf-8")
            paths.append(p)
    return paths
