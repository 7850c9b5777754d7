"""The documentation describes the repository as it is: every repository path and module it names exists, it
cites no document the repository does not hold, it speaks of the software (not of how it was built), and the
README names the paper the toolkit reproduces.

What counts as a repository path (the rule, so that renaming a file fails here until its docs follow):

- a token of letters, digits and ``_ . - /`` that contains a ``/`` and whose first part is a top-level entry
  of the repository (``cosserat/``, ``docs/``, ``tests/``, ``Makefile``, ...): it must exist, as a file or
  folder (``cosserat/`` and ``cosserat/estimation.py`` alike); a first part that is no top-level entry
  (``results/compare/...``, ``DATASET/calibration.json``, ``sequences/<name>/frames.csv``) names an output
  or a user's folder and is not checked;
- a bare file name ending in ``.py`` (``centreline.py``): some file of that name exists in the repository;
- a module run as ``python -m a.b``, or a name of three parts or more in backticks (``a.b.c``; two-part names
  are often attributes of a variable, ``shape.state``), whose first part is a top-level package:
  its file exists (``a/b.py`` or ``a/b/__init__.py``); for a dotted name, the longest prefix that is a module
  must mention the next part (``testbed.load_dataset``: ``testbed/__init__.py`` names ``load_dataset``);
- not checked: a comment line of a fenced code block (``# compare/methods/mymodel.py`` heads a file the
  example asks the reader to create).
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]
PAPER = ('X. Zhu, R. Bu, Z. Li, F. Xu and H. Wang, "A three-dimensional force estimation method for the '
         'cable-driven soft robot based on monocular images"')
TOP = {p.name for p in ROOT.iterdir() if not p.name.startswith(".") or p.name == ".ci"} - {"results"}
PACKAGES = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
PY_NAMES = {p.name for p in ROOT.rglob("*.py") if ".venv" not in p.parts}

_PATH = re.compile(r"(?<![\w./-])(\.?[A-Za-z_][\w.-]*(?:/[\w.-]+)*/?)")
_RUN = re.compile(r"python -m ([A-Za-z_][\w.]*)")
_DOTTED = re.compile(r"`([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+)")


def _prose(page: Path) -> str:
    """A page's text without the comment lines of its fenced code blocks (files an example creates)."""
    out, fenced = [], False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not (fenced and line.lstrip().startswith("#")):
            out.append(line)
    return "\n".join(out)


def repository_paths(text: str) -> set:
    """The repository paths (rule of the module docstring) a page's text names."""
    out = set()
    for tok in _PATH.findall(text):
        tok = tok.rstrip(".")
        if "/" in tok and tok.split("/")[0] in TOP:
            out.add(tok)
    return out


def bare_python_files(text: str) -> set:
    """File names like ``name.py`` that a page names without a folder."""
    return {t for t in re.findall(r"(?<![\w/.-])([A-Za-z_]\w*\.py)\b", text)}


def module_names(text: str) -> set:
    """Modules a page runs (``python -m a.b``) or names in backticks with three parts or more (``a.b.c``; two
    parts are often an attribute of a variable, ``shape.state``) under a top-level package."""
    names = set(_RUN.findall(text)) | {n for n in _DOTTED.findall(text) if n.count(".") >= 2}
    return {n.rstrip(".") for n in names if n.split(".")[0] in PACKAGES}


def _module_exists(name: str) -> bool:
    """True when ``name`` is a module file of the repository, or its longest module prefix mentions the next part."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        base = ROOT.joinpath(*parts[:k])
        file = base.with_suffix(".py") if base.with_suffix(".py").is_file() else base / "__init__.py"
        if file.is_file():
            return k == len(parts) or re.search(rf"\b{re.escape(parts[k])}\b", file.read_text()) is not None
    return False


def test_the_rule_finds_what_it_should():
    text = ("see `cosserat/estimation.py`, docs/compare.md and `results/compare/metrics.csv`; run "
            "`python -m compare.run`, `shape.state`, `cosserat.estimation.estimate`; centreline.py; "
            "DATASET/calibration.json")
    assert repository_paths(text) == {"cosserat/estimation.py", "docs/compare.md"}
    assert bare_python_files(text) >= {"centreline.py"} and "estimation.py" not in bare_python_files(text)
    assert module_names(text) == {"compare.run", "cosserat.estimation.estimate"}
    assert _module_exists("testbed.load_dataset") and _module_exists("compare.run")
    assert not _module_exists("compare.no_such_module") and not _module_exists("testbed.no_such_function")
    assert not (ROOT / "cosserat/fitting.py").exists()
    assert repository_paths("cosserat/fitting.py") == {"cosserat/fitting.py"}       # would be reported


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_path_a_page_names_exists(page):
    text = _prose(page)
    missing = sorted(p for p in repository_paths(text) if not (ROOT / p).exists())
    missing += sorted(f for f in bare_python_files(text) if f not in PY_NAMES)
    missing += sorted(m for m in module_names(text) if not _module_exists(m))
    assert not missing, f"{page.name} names what the repository does not hold: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_no_page_cites_a_document_outside_the_repository(page):
    text = _prose(page)
    for outside in ("CONVENTIONS.md", "NOTES.md", "seed-paper", "../shared"):
        assert outside not in text, f"{page.name} cites {outside}"
    assert not re.search(r"(?<![\w/])/work/", text), f"{page.name} names a folder of the machine it was written on"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_pages_speak_of_the_software_not_of_how_it_was_built(page):
    bad = re.compile(r"stop [0-9]|\bthe lead\b|agents? ran|session|issue #", re.IGNORECASE)
    hits = [line for line in _prose(page).splitlines() if bad.search(line)]
    assert not hits, f"{page.name}: {hits}"


def test_readme_names_the_paper():
    assert PAPER in " ".join(_prose(ROOT / "README.md").split())
