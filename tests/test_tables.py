"""compare.tables: Table I and Table II from a hand-made metrics table; they compile with pdflatex and fit the
text width of a two-column paper (IEEE / RA-L: 7.16 in), coverage on contact frames and uncertainty notes shown."""
import re
import shutil
import subprocess

import pytest

from compare import cited, registry, tables
from compare.style import alias_of

NOTE = "coverage 0.61 on contact frames < 0.95 target (σ_z too small; 30% of frames)"


def _metrics(with_new_columns: bool = True) -> list[dict]:
    rows = []
    for k, name in enumerate(registry.available_methods()):
        r = {"method": name, "n_frames": 350, "fmax": 1.23}
        for j, a in enumerate(("fx", "fy", "fz", "fc")):
            r[f"rmse_{a}"] = 0.0123 * (k + 1) + 0.001 * j
            r[f"mre_{a}"] = 1.234 * (k + 1) + 0.1 * j
        r["coverage_2sigma"] = 0.9
        if with_new_columns:
            r["coverage_2sigma_contact"] = 0.5 + 0.03 * k
            r["coverage_2sigma_free"] = 0.97
            r["contact_errors"] = k
            r["uncertainty_note"] = NOTE if name in ("cosserat", "hybrid-fusion") else ""
        rows.append(r)
    return rows


def _runtime(metrics):
    return [{"method": m["method"], "ms_per_frame": 12.3 * (k + 1)} for k, m in enumerate(metrics)]


def _methods():
    return {n: registry.create_method(n) for n in registry.available_methods()}


LABEL = "testbed-v1.2-default-0123456789ab (10 test seq., 350 frames)"


def _data_rows(tex: str) -> list[str]:
    body = tex.split(r"\midrule", 1)[1].split(r"\bottomrule")[0]
    return [ln for ln in body.splitlines() if ln.rstrip().endswith(r"\\") and r"\multicolumn" not in ln]


def test_an_alias_is_one_row_and_the_source_is_said_once():
    assert alias_of("hybrid") == "hybrid-token" and alias_of("hybrid-token") is None
    metrics = _metrics()
    md, tex = tables.table_ablation(metrics, _methods(), LABEL)
    n_measured = len(metrics) - 1                      # hybrid shown once, as hybrid-token
    assert len(_data_rows(tex)) == n_measured + len(cited.TABLE_I)
    assert "Hybrid (ours) |" not in md and "Hybrid: physics token + residual (ours)" in md
    assert "hybrid is hybrid-token under another name" in md
    assert tex.count("testbed-v1.2-default") == 1      # in the caption, not in every row
    for ln in _data_rows(tex):
        assert len(re.findall(r"(?<!\\)&", ln)) == 12, ln
    _, tex2 = tables.table_related_work(metrics, _runtime(metrics), _methods(), LABEL)
    assert len(_data_rows(tex2)) == len(cited.TABLE_II) + n_measured
    assert tex2.count("testbed-v1.2-default") == 1


def test_coverage_on_contact_frames_and_uncertainty_notes():
    metrics = _metrics()
    md, tex = tables.table_ablation(metrics, _methods(), LABEL)
    assert "2σ coverage (contact)" in md and "on contact frames" in tex
    cos = [ln for ln in md.splitlines() if ln.startswith("| Cosserat (monocular) (a) |")]
    assert len(cos) == 1 and "| 0.50 |" in cos[0]      # coverage_2sigma_contact, not coverage_2sigma (0.90)
    assert any(ln.startswith("| Hybrid: precision-weighted fusion (ours) (b) |") for ln in md.splitlines())
    assert f"- a: Cosserat (monocular): {NOTE}" in md and "- b: Hybrid: precision-weighted fusion (ours): " in md
    assert tex.count("$^{a}$") == 2 and tex.count("$^{b}$") == 2       # the mark on the row and in the note
    assert r"30\% of frames" in tex and r"$\sigma$\_z" in tex
    # before the new columns exist: coverage over all frames, no marks
    md0, tex0 = tables.table_ablation(_metrics(False), _methods(), LABEL)
    assert "2σ coverage |" in md0 and "| 0.90 |" in md0 and "$^{a}$" not in tex0 and "all test frames" in tex0


DOC = r"""\documentclass[10pt,twocolumn]{article}
\usepackage[paperwidth=8.5in,paperheight=11in,textwidth=7.16in,textheight=9.5in,columnsep=0.17in]{geometry}
\usepackage[T1]{fontenc}
\usepackage[utf8]{inputenc}
\usepackage{booktabs,amssymb,multirow,array}
\begin{document}
\input{table_ablation.tex}
\input{table_related_work.tex}
Text.
\end{document}
"""


def test_tables_compile_and_fit_a_double_column_page(tmp_path):
    """pdflatex (where installed) builds both tables in a 7.16 in text width with no overfull box."""
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex not installed (Debian: texlive-latex-base, texlive-latex-recommended, "
                    "texlive-latex-extra)")
    metrics = _metrics()
    tables.write_tables(tmp_path, metrics, _runtime(metrics), _methods(), LABEL)
    (tmp_path / "doc.tex").write_text(DOC)
    r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    log = (tmp_path / "doc.log").read_text(errors="replace")
    assert r.returncode == 0, log[-3000:]
    assert (tmp_path / "doc.pdf").stat().st_size > 0
    assert "Overfull \\hbox" not in log, re.findall(r"Overfull \\hbox.*", log)
    assert "Overfull \\vbox" not in log
