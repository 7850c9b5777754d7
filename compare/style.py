"""The one figure style of compare.run and compare.study: paper sizes, embedded TrueType fonts, a colour-blind-safe
palette and a fixed look per method (colour and marker by name, line by family), the same in every figure and run.

Families: ``physics`` (solid), ``network`` (dashed), ``hybrid`` (this toolkit's own estimators: solid, bold) and
``diagnostic`` (bounds fed with ground truth, marked † in the tables: thin, grey, dotted or dash-dotted).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SINGLE_COLUMN_IN = 3.5           # figure widths of two-column papers (IEEE / RA-L), inches
DOUBLE_COLUMN_IN = 7.2
MAX_SERIES = 8                   # default cap on the series of one axis
FAMILIES = ("physics", "network", "hybrid", "diagnostic")
FAMILY_NAMES = {"physics": "physics", "network": "networks", "hybrid": "hybrids (ours)",
                "diagnostic": "† diagnostic bounds"}

RC = {"pdf.fonttype": 42, "ps.fonttype": 42,          # TrueType (Type 42) fonts embedded, never Type 3
      "font.family": "DejaVu Sans", "mathtext.fontset": "dejavusans",
      "font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 7,
      "xtick.labelsize": 7, "ytick.labelsize": 7, "figure.titlesize": 8,
      "axes.linewidth": 0.6, "grid.linewidth": 0.4, "grid.alpha": 0.35, "lines.markersize": 4,
      "axes.spines.top": False, "axes.spines.right": False, "legend.frameon": False,
      "savefig.dpi": 300, "figure.dpi": 100}

# Okabe & Ito's colour-blind-safe palette, then Tol's "muted" indigo, wine and olive for the rest
BLUE, VERMILLION, GREEN, ORANGE, SKY, PURPLE = "#0072B2", "#D55E00", "#009E73", "#E69F00", "#56B4E9", "#CC79A7"
INDIGO, WINE, OLIVE, GREY = "#332288", "#882255", "#999933", "#6E6E6E"
PALETTE = (BLUE, VERMILLION, GREEN, ORANGE, SKY, PURPLE, INDIGO, WINE, OLIVE)
MARKERS = ("o", "s", "^", "D", "v", "<", ">", "p", "h", "P", "X", "*")
TRUTH = "#000000"                # the ground truth in every figure

# colour and marker of every registered method, by name: fixed, so a method looks the same everywhere
KNOWN = {"cosserat": (BLUE, "o"), "pcc": (VERMILLION, "s"), "prbm": (GREEN, "^"),
         "tmcalexpwmnet": (ORANGE, "D"), "mcalexpwmnet": (SKY, "v"), "mcalexnet-pwm": (PURPLE, "<"),
         "mcalexnet": (OLIVE, ">"), "scalexnet": (WINE, "p"),
         "hybrid-token": (PURPLE, "P"), "hybrid": (PURPLE, "P"), "hybrid-fusion": (INDIGO, "X"),
         "cosserat-metric": (GREY, "x"), "cosserat-tension": (GREY, "+"), "cosserat-oracle": (GREY, "1")}
LINES = {"physics": ("-", 1.3), "network": ("--", 1.1), "hybrid": ("-", 2.3), "diagnostic": (":", 0.9)}
DIAGNOSTIC_LINES = {"cosserat-metric": ":", "cosserat-tension": "-.", "cosserat-oracle": (0, (4, 1, 1, 1, 1, 1))}


@dataclass(frozen=True)
class Info:
    """What the figures know of a method: registry name, label, family (one of FAMILIES)."""

    name: str
    label: str
    family: str

    @property
    def legend(self) -> str:
        return self.label + (" †" if self.family == "diagnostic" and "†" not in self.label else "")


@dataclass(frozen=True)
class Style:
    """A series' look: colour, line style, line width, marker (matplotlib keywords via ``line()``)."""

    color: str
    ls: object
    lw: float
    marker: str

    def line(self) -> dict:
        return {"color": self.color, "ls": self.ls, "lw": self.lw}

    def point(self) -> dict:
        return {"color": self.color, "marker": self.marker, "ls": "none",
                "mfc": self.color if self.lw < 2 else "white", "mew": 1.2 if self.lw >= 2 else 0.8}


def family_of(cls_or_obj) -> str:
    """The figure family of a Method class or instance: diagnostic, hybrid, network or physics."""
    if getattr(cls_or_obj, "uses_ground_truth", False):
        return "diagnostic"
    if getattr(cls_or_obj, "own", False):
        return "hybrid"
    return "network" if getattr(cls_or_obj, "family", "physics") == "learned" else "physics"


def info(name: str, fallback: dict | None = None) -> Info:
    """Info of a method by registry name; a name the registry lacks (a run of another version) uses
    ``fallback`` (its manifest entry: label, family) or the name itself."""
    from .registry import method_class
    try:
        cls = method_class(name)
        return Info(name, cls.label or name, family_of(cls))
    except ValueError:
        fb = fallback or {}
        fam = fb.get("family", "physics")
        return Info(name, fb.get("label") or name, fam if fam in FAMILIES else
                    "network" if fam == "learned" else "physics")


def alias_of(name: str) -> str | None:
    """The registered method that ``name`` only renames (a subclass changing nothing but its name, label,
    description), e.g. ``hybrid`` -> ``hybrid-token``; None when ``name`` is its own method."""
    from .registry import available_methods, method_class
    try:
        cls = method_class(name)
    except ValueError:
        return None
    renames = {"name", "label", "description", "__doc__", "__module__", "__qualname__", "__firstlineno__",
               "__static_attributes__"}
    parent = cls.__mro__[1]
    if set(vars(cls)) - renames:
        return None
    return next((n for n in available_methods() if n != name and method_class(n) is parent), None)


def without_aliases(names: list) -> list:
    """``names`` with every alias dropped whose method is also listed (``hybrid`` beside ``hybrid-token``)."""
    names = list(names)
    return [n for n in names if alias_of(n) not in names]


def styles_for(infos: list) -> dict:
    """{name: Style} for the methods drawn together: each its fixed colour and marker, the line of its family;
    no two share both colour and line style (an unknown or clashing method takes the next free colour)."""
    out, used = {}, set()
    for k, inf in enumerate(infos):
        ls, lw = LINES[inf.family]
        if inf.family == "diagnostic":
            ls = DIAGNOSTIC_LINES.get(inf.name, ls)
        color, marker = KNOWN.get(alias_of(inf.name) or inf.name, (None, MARKERS[k % len(MARKERS)]))
        if color is None or (color, str(ls)) in used:
            free = [c for c in PALETTE + (GREY,) if (c, str(ls)) not in used]
            if not free:           # every colour taken with this line: another dash pattern
                ls, free = (0, (1 + k % 5, 1 + k % 3)), list(PALETTE)
            color = free[0]
        used.add((color, str(ls)))
        out[inf.name] = Style(color, ls, lw, marker)
    return out


def select(infos: list, score: dict, requested: list | None = None, limit: int = MAX_SERIES) -> list:
    """The methods a figure draws: ``requested`` (names, in that order; every one must be in ``infos``), else
    the estimators by family in turn (physics, network, hybrid), each family's best |Fc| MRE (``score``)
    first, up to ``limit``; diagnostic bounds only when requested. Aliases appear once."""
    by_name = {i.name: i for i in infos}
    if requested:
        unknown = [n for n in requested if n not in by_name]
        if unknown:
            raise ValueError(f"--methods names {unknown}, not in these results (they hold {sorted(by_name)})")
        return [by_name[n] for n in without_aliases(list(dict.fromkeys(requested)))]
    kept = [by_name[n] for n in without_aliases(list(by_name))]

    def rank(i):
        v = score.get(i.name, np.nan)
        return (not np.isfinite(v), v if np.isfinite(v) else 0.0)
    queues = [sorted([i for i in kept if i.family == f], key=rank) for f in ("physics", "network", "hybrid")]
    chosen = []
    while len(chosen) < limit and any(queues):
        for q in queues:
            if q and len(chosen) < limit:
                chosen.append(q.pop(0))
    order = {i.name: k for k, i in enumerate(kept)}
    return sorted(chosen, key=lambda i: (FAMILIES.index(i.family), order[i.name]))


def styled(fn):
    """Decorator: run a figure function under the style's rcParams (fonts, sizes) so they hold at savefig."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with plt.rc_context(RC):
            return fn(*args, **kwargs)
    return wrapper


def legend_below(fig, handles: list, labels: list, ncol: int | None = None) -> None:
    """One figure legend under the axes, off the data."""
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=ncol or min(len(labels), 4),
                   handlelength=2.6, columnspacing=1.2)
