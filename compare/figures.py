"""The figures of a run, drawn from its results folder alone (matplotlib, Agg backend), each as PNG and PDF.

- ``fig_errors``: RMSE (N) and MRE (%) per axis and |Fc|, grouped markers on a linear axis (whiskers where the
  rows carry intervals);
- ``fig_timeseries``: true vs predicted force over one test sequence around contact and detachment, with each
  σ-reporting method's ±2σ band;
- ``fig_overlay``: a test frame with the true, reconstructed and Cosserat-fitted centrelines, in the image and
  in a side view that shows the camera's depth axis;
- ``fig_time_per_frame``: compute time per frame per method (mean and median);
- ``fig_coverage``: each σ-reporting method's 2σ coverage on contact and on free frames, and what its
  uncertainty note says it cannot promise.

A run writes what the figures need beside its CSVs (``figure_data.npz``: the time series' sequence, the
overlay's frame and centrelines, the camera and plate), so that ``python -m compare.figures RESULTS_DIR
[--methods a,b] [--out DIR]`` redraws every figure of a finished run or study without recomputing anything.
Looks (sizes, fonts, palette, the line of each family) come from compare.style.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import textwrap
from pathlib import Path

import numpy as np

from . import style
from .metrics import uncertainty_note_of
from .style import plt

AXES = ("fx", "fy", "fz", "fc")
AXIS_LABELS = ("$F_x$", "$F_y$", "$F_z$", "$|F|$")
FIGURE_DATA = "figure_data.npz"
TIMESERIES_SERIES = 4          # default series of the time series (each with its band): fewer than elsewhere
OUTLIER = 4.0                  # a value above OUTLIER x the median of its group is drawn clipped at the top


def save_figure(fig, out, stem: str, dpi: int = 200, crop: bool = False) -> list[Path]:
    """Save a matplotlib figure as OUT/STEM.png and .pdf (at its own size unless crop=True), close it, and return
    the two paths."""
    paths = [Path(out) / f"{stem}.png", Path(out) / f"{stem}.pdf"]
    for p in paths:
        fig.savefig(p, dpi=dpi, bbox_inches="tight" if crop else None)
    plt.close(fig)
    return paths


# --- what a run writes for its figures ---------------------------------------------------------------------
def _transitions(contact: np.ndarray) -> tuple[int, int]:
    d = np.diff(np.asarray(contact, bool).astype(int))
    return int(np.sum(d == 1)), int(np.sum(d == -1))


def pick_sequence(test: list) -> object:
    """The test sequence that best shows contact and detachment (both transitions, most contact changes)."""
    best, score = test[0], (-1, -1)
    for seq in test:
        if "contact" not in seq.keys():
            continue
        on, off = _transitions(seq["contact"])
        s = (int(on > 0 and off > 0), on + off)
        if s > score:
            best, score = seq, s
    return best


def _overlay_frame(seq) -> int:
    if "contact" in seq.keys() and np.any(seq["contact"]):
        idx = np.flatnonzero(seq["contact"])
        return int(idx[len(idx) // 2])
    return len(seq) // 2


def _points(p) -> np.ndarray:
    return np.zeros((0, 3)) if p is None else np.asarray(p, float).reshape(-1, 3)


def figure_data(test: list, meta: dict, cache) -> dict:
    """The arrays the time series and the overlay need (one test sequence, one of its frames, the camera and
    plate, the run's reconstruction and Cosserat fit of that frame from ``cache``, a RunCache) -> {name: array}."""
    from . import physics
    seq = pick_sequence(test)
    T = len(seq)
    k = _overlay_frame(seq)
    contact = np.asarray(seq["contact"], bool) if "contact" in seq.keys() else np.zeros(T, bool)
    d = {"sequence": np.array(seq.name), "time": np.asarray(seq["time"], float) if "time" in seq.keys()
         else np.arange(T, dtype=float), "force": np.asarray(seq["force"], float), "contact": contact,
         "frame": np.array(k), "rgb": np.asarray(physics.frame_of(seq, "rgb", k)),
         "true": _points(seq["centreline"][k] if "centreline" in seq.keys() else None)}
    cam = meta.get("camera", {})
    for key in ("K", "R_CB", "t_CB"):
        d[key] = np.asarray(cam.get(key, np.full((3, 3) if key != "t_CB" else 3, np.nan)), float)
    plane = meta.get("plane") or {}
    d["plane_point"] = np.asarray(plane.get("point", [np.nan] * 3), float).reshape(3)
    d["plane_normal"] = np.asarray(plane.get("normal", [np.nan] * 3), float).reshape(3)
    recs = [(label, v) for (label, name), v in cache.reconstruction.items() if name == seq.name]
    rec, rec_label, failed = None, "", ""
    if recs:
        rec_label, r = recs[0]
        rec = r.points[k]
        failed = "" if rec is not None else str(r.failed.get(k, "reconstruction failed"))
    d.update(rec=_points(rec), rec_label=np.array(str(rec_label)), rec_failed=np.array(failed),
             fit=_points(cache.fitted_shapes.get(("cosserat", seq.name), {}).get(k)), fit_label=np.array("Cosserat"))
    return d


def write_figure_data(out, test: list, meta: dict, cache) -> Path:
    """Write OUT/figure_data.npz (figure_data) -> its path."""
    path = Path(out) / FIGURE_DATA
    np.savez_compressed(path, **figure_data(test, meta, cache))
    return path


# --- reading a results folder ------------------------------------------------------------------------------
def _value(text: str):
    if text in ("", None):
        return None
    if text in ("True", "False"):
        return text == "True"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def read_rows(path) -> list[dict]:
    """A CSV written by the toolkit -> dict rows, numbers as int/float, True/False as bool, empty cells None."""
    with open(path, newline="") as f:
        return [{k: _value(v) for k, v in r.items()} for r in csv.DictReader(f)]


def _manifest(folder: Path) -> dict:
    p = folder / "manifest.json"
    return json.loads(p.read_text()) if p.is_file() else {}


def infos_of(names: list, manifest: dict | None = None) -> list:
    """style.Info of each method name (registry first, else its manifest entry)."""
    entries = (manifest or {}).get("methods", {})
    return [style.info(n, entries.get(n)) for n in names]


def _need(folder: Path, name: str) -> Path:
    p = folder / name
    if not p.is_file():
        raise ValueError(f"{folder} has no {name}: not the results folder of a finished compare.run")
    return p


# --- the four figures --------------------------------------------------------------------------------------
def _finite(v) -> float:
    return float(v) if isinstance(v, (int, float)) and np.isfinite(v) else np.nan


@style.styled
def fig_errors(out, metrics: list[dict], chosen: list, stem: str = "fig_errors") -> list[Path]:
    """RMSE (N) and MRE (%) per axis, one marker per method per axis group, linear axes; whiskers from the rows'
    ``{kind}_{axis}_lo/_hi`` where present; values far above the rest drawn clipped at the top -> paths."""
    rows = {m["method"]: m for m in metrics}
    styles = style.styles_for(chosen)
    fig, axs = plt.subplots(1, 2, figsize=(style.DOUBLE_COLUMN_IN, 2.5), layout="constrained")
    n = len(chosen)
    width = 0.8 / max(n, 1)
    for ax, kind, title in zip(axs, ("rmse", "mre"), ("RMSE (N)", "MRE (% of $F_{max}$)")):
        vals = np.array([[_finite(rows[i.name].get(f"{kind}_{a}")) for a in AXES] for i in chosen]).reshape(n, 4)
        med = np.nanmedian(vals, axis=0) if np.isfinite(vals).any() else np.full(4, np.nan)
        cap = np.where(np.isfinite(vals) & (vals > OUTLIER * med), np.nan, vals)
        top = 1.12 * np.nanmax(cap) if np.isfinite(cap).any() else 1.0
        for j, inf in enumerate(chosen):
            x = np.arange(4) + (j - (n - 1) / 2) * width
            y = vals[j]
            lo = np.array([_finite(rows[inf.name].get(f"{kind}_{a}_lo")) for a in AXES])
            hi = np.array([_finite(rows[inf.name].get(f"{kind}_{a}_hi")) for a in AXES])
            st = styles[inf.name].point()
            if np.isfinite(lo).any():
                ax.errorbar(x, y, yerr=[np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)], fmt="none",
                            ecolor=st["color"], elinewidth=0.8, capsize=1.5)
            clipped = np.isfinite(y) & (y > top)
            ax.plot(x[~clipped], y[~clipped], ms=4.5, label=inf.legend, **st)
            for xc, yc in zip(x[clipped], y[clipped]):
                ax.plot([xc], [top * 0.985], marker="^", color=st["color"], ms=4.5, ls="none")
                ax.annotate(f"{yc:.3g}", (xc, top * 0.985), xytext=(2, -2), textcoords="offset points",
                            fontsize=5.5, color=st["color"], va="top", rotation=90)
        for b in np.arange(3) + 0.5:
            ax.axvline(b, color="0.85", lw=0.5)
        ax.set_xticks(np.arange(4), AXIS_LABELS)
        ax.set_xlim(-0.5, 3.5)
        ax.set_ylim(0, top)
        ax.set_ylabel(title)
        ax.grid(True, axis="y")
    h, lab = axs[0].get_legend_handles_labels()
    style.legend_below(fig, h, lab)
    return save_figure(fig, out, stem)


def _band_of_magnitude(p: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """First-order σ of |F| from per-axis σ (axes taken as uncorrelated): sqrt(Σ (F_i/|F|)² σ_i²)."""
    mag = np.linalg.norm(p, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.sum((p / mag[:, None]) ** 2 * sd ** 2, axis=1))


@style.styled
def fig_timeseries(out, predictions, data: dict, chosen: list) -> list[Path]:
    """True vs predicted Fx, Fy, Fz, |F| over the figure data's sequence, contact shaded, ±2σ bands -> paths."""
    name = str(data["sequence"])
    t, true, contact = data["time"], data["force"], np.asarray(data["contact"], bool)
    T = len(t)
    dt = float(np.median(np.diff(t))) if T > 1 else 0.2
    styles = style.styles_for(chosen)
    fig, axs = plt.subplots(2, 2, figsize=(style.DOUBLE_COLUMN_IN, 4.0), sharex=True, layout="constrained")
    axs = axs.ravel()
    true4 = np.column_stack([true, np.linalg.norm(true, axis=1)])
    for j, ax in enumerate(axs):
        for k in np.flatnonzero(contact):
            ax.axvspan(t[k] - dt / 2, t[k] + dt / 2, color="0.9", lw=0)
        ax.plot(t, true4[:, j], color=style.TRUTH, lw=1.2, label="true", zorder=8)
        ax.set_ylabel(f"{AXIS_LABELS[j]} (N)")
        ax.grid(True)
    for ax in axs[2:]:
        ax.set_xlabel("time (s)")
    for inf in chosen:
        seqs, frames, _, pred = predictions.arrays(inf.name)
        sd = predictions.stds(inf.name)
        sel = seqs == name
        if not sel.any():
            continue
        p, s = np.full((T, 3), np.nan), np.full((T, 3), np.nan)
        p[frames[sel]], s[frames[sel]] = pred[sel], sd[sel]
        p4 = np.column_stack([p, np.linalg.norm(p, axis=1)])
        s4 = np.column_stack([s, _band_of_magnitude(p, s)])
        st = styles[inf.name]
        for j, ax in enumerate(axs):
            ax.plot(t, p4[:, j], label=inf.legend, zorder=6, **st.line())
            if np.isfinite(s4[:, j]).any():
                lo = p4[:, j] - 2 * s4[:, j]
                ax.fill_between(t, np.maximum(lo, 0) if j == 3 else lo, p4[:, j] + 2 * s4[:, j], color=st.color,
                                alpha=0.16, lw=0, zorder=4)
    h, lab = axs[0].get_legend_handles_labels()
    style.legend_below(fig, h, lab, ncol=min(len(lab), 5))
    fig.suptitle(f"test sequence {name}; grey: contact with the plate; bands: ±2σ of the methods that report σ")
    return save_figure(fig, out, "fig_timeseries")


def _plane_trace(ax, n_C: np.ndarray, p_C: np.ndarray, i: int, j: int, depth_of_rest: float) -> None:
    """Draw where the plate's plane (normal n_C through p_C, camera frame) cuts the view plane of axes (i, j)."""
    k = 3 - i - j
    rhs = n_C @ p_C - n_C[k] * depth_of_rest
    xl, yl = ax.get_xlim(), ax.get_ylim()
    if abs(n_C[j]) >= abs(n_C[i]) and abs(n_C[j]) > 1e-9:
        a = np.linspace(*xl, 2)
        b = (rhs - n_C[i] * a * 1e-3) / n_C[j] * 1e3
    elif abs(n_C[i]) > 1e-9:
        b = np.linspace(*yl, 2)
        a = (rhs - n_C[j] * b * 1e-3) / n_C[i] * 1e3
    else:
        return
    ax.plot(a, b, color="0.55", lw=4, alpha=0.35, solid_capstyle="butt", label="plate", zorder=2,
            scalex=False, scaley=False)         # the plate's trace spans the view, it does not widen it


def _zoom(uv, W: int, H: int, margin: float = 0.3) -> tuple:
    """Image limits ((u0, u1), (v0, v1)) around the projected curves uv (N, 2) with a margin of their extent,
    at the image's aspect ratio and inside it (the whole image when there are no curves)."""
    full = ((-0.5, W - 0.5), (-0.5, H - 0.5))
    if uv is None or not np.isfinite(uv).all() or len(uv) == 0:
        return full
    c = (uv.min(0) + uv.max(0)) / 2
    half = (1 + 2 * margin) * max(np.ptp(uv[:, 0]) / W, np.ptp(uv[:, 1]) / H) / 2
    half = min(max(half, 0.15), 0.5)
    hw, hh = half * W, half * H
    u = np.clip(c[0], hw - 0.5, W - 0.5 - hw)
    v = np.clip(c[1], hh - 0.5, H - 0.5 - hh)
    return (u - hw, u + hw), (v - hh, v + hh)


@style.styled
def fig_overlay(out, data: dict) -> list[Path]:
    """The figure data's frame with the true, reconstructed and fitted centrelines: (a) projected on the image,
    (b) a side view with the camera's depth z_C on x (the direction monocular depth is weakest in) -> paths."""
    import shape
    K, R, t = data["K"], data["R_CB"], data["t_CB"]
    from matplotlib import patheffects
    halo = [patheffects.withStroke(linewidth=3.0, foreground="white")]
    curves = [("true centreline", data["true"], dict(color=style.TRUTH, lw=1.1, path_effects=halo, zorder=4)),
              ("Cosserat fit", data["fit"], dict(color=style.BLUE, lw=1.3, ls=(0, (3, 1.5)), path_effects=halo,
                                                 zorder=5)),
              (f"reconstructed ({data['rec_label']})" if str(data["rec_label"]) else "reconstructed", data["rec"],
               dict(color=style.VERMILLION, ls="none", marker="o", ms=2.8, mfc="none", mew=0.8, zorder=6))]
    curves = [(lab, P, kw) for lab, P, kw in curves if len(P)]
    rgb = data["rgb"]
    H, W = rgb.shape[:2]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(style.DOUBLE_COLUMN_IN, 3.1), layout="constrained",
                                  gridspec_kw={"width_ratios": [W / H * 1.0, 1.0]})
    ax.imshow(rgb, interpolation="nearest")
    inC = {lab: shape.base_to_camera(P, R, t) for lab, P, _ in curves}
    for lab, P, kw in curves:
        uv = shape.project(inC[lab], K)
        ax.plot(uv[:, 0], uv[:, 1], label=lab, **kw)
    (u0, u1), (v0, v1) = _zoom(np.concatenate([shape.project(P, K) for P in inC.values()]) if inC else None, W, H)
    ax.set_xlim(u0, u1)
    ax.set_ylim(v1, v0)
    ax.set_xticks([])
    ax.set_yticks([])
    contact = bool(np.asarray(data["contact"], bool)[int(data["frame"])])
    ax.set_title(f"(a) image: {data['sequence']}, frame {int(data['frame'])}" + (" (contact)" if contact else ""))
    if str(data["rec_failed"]):
        ax.text(0.01, 0.01, f"reconstruction failed: {data['rec_failed']}"[:90], transform=ax.transAxes,
                color="w", fontsize=6)
    pts = np.concatenate(list(inC.values())) if inC else np.zeros((0, 3))
    # the image axis along which the rod spreads most stays vertical; depth z_C runs along x
    i_img = 1 if len(pts) == 0 or np.ptp(pts[:, 1]) >= np.ptp(pts[:, 0]) else 0
    for lab, P, kw in curves:
        ax2.plot(inC[lab][:, 2] * 1e3, inC[lab][:, i_img] * 1e3, **kw)
    ax2.set_aspect("equal", adjustable="datalim")
    if i_img == 1:
        ax2.invert_yaxis()                    # image-down y_C drawn downwards, as in the image
    ax2.set_xlabel("depth $z_C$ (mm)")
    ax2.set_ylabel(f"${'y' if i_img == 1 else 'x'}_C$ (mm)")
    ax2.grid(True)
    ax2.set_title("(b) side view: the camera's depth axis")
    if len(pts) and np.all(np.isfinite(data["plane_normal"])):
        fig.canvas.draw()                      # settle the equal-aspect limits before tracing the plate
        n_C, p_C = R @ data["plane_normal"], R @ data["plane_point"] + t
        _plane_trace(ax2, n_C, p_C, 2, i_img, float(np.mean(pts[:, 1 - i_img])))
    h, lab = ax.get_legend_handles_labels()
    h2, lab2 = ax2.get_legend_handles_labels()
    style.legend_below(fig, h + h2, lab + lab2)
    return save_figure(fig, out, "fig_overlay")


@style.styled
def fig_time_per_frame(out, runtime: list[dict], chosen: list) -> list[Path]:
    """Time per frame (ms, log axis) per method: mean (filled) and median (open) marker, fastest first -> paths."""
    rows = {r["method"]: r for r in runtime}
    drawn = sorted([i for i in chosen if i.name in rows], key=lambda i: -_finite(rows[i.name]["ms_per_frame"]))
    styles = style.styles_for(drawn)
    fig, ax = plt.subplots(figsize=(style.SINGLE_COLUMN_IN, 0.22 * max(len(drawn), 2) + 0.9), layout="constrained")
    for y, inf in enumerate(drawn):
        st = styles[inf.name]
        mean, med = _finite(rows[inf.name]["ms_per_frame"]), _finite(rows[inf.name].get("ms_per_frame_median"))
        ax.plot([med], [y], marker=st.marker, mfc="white", mec=st.color, ls="none", ms=7.5, mew=0.9)
        ax.plot([mean], [y], marker=st.marker, color=st.color, ls="none", ms=4.5)     # over the ring of the median
    ax.set_yticks(np.arange(len(drawn)), [i.legend for i in drawn])
    ax.set_xscale("log")
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("time per frame (ms)")
    ax.grid(True, axis="x", which="both")
    ax.set_ylim(-0.6, len(drawn) - 0.4)
    for tick, inf in zip(ax.get_yticklabels(), drawn):
        tick.set_color(styles[inf.name].color)
    handles = [plt.Line2D([], [], marker="o", color="0.3", ls="none", ms=4.5),
               plt.Line2D([], [], marker="o", mfc="white", mec="0.3", ls="none", ms=7.5)]
    style.legend_below(fig, handles, ["mean", "median"], ncol=2)
    return save_figure(fig, out, "fig_time_per_frame")


@style.styled
def fig_coverage(out, metrics: list[dict], chosen: list) -> list[Path]:
    """2σ coverage per σ-reporting method: contact frames (filled) and free frames (open), 0.95 dotted; a method
    whose uncertainty note says its σ cannot be promised is starred, and its note printed above the axis -> paths."""
    rows = {m["method"]: m for m in metrics}
    drawn = [i for i in chosen if i.name in rows and np.isfinite(_finite(rows[i.name].get("coverage_2sigma")))]
    styles = style.styles_for(drawn)
    noted = {}                                 # note -> the methods that carry it
    for inf in drawn:
        note = uncertainty_note_of(rows[inf.name])
        if note:
            noted.setdefault(note, []).append(inf.legend)
    lines = [w for n, who in noted.items() for w in textwrap.wrap(f"* {', '.join(who)}: {n}", 85)]
    fig, ax = plt.subplots(figsize=(style.SINGLE_COLUMN_IN, 0.22 * max(len(drawn), 2) + 1.0 + 0.1 * len(lines)),
                           layout="constrained")
    if lines:                     # the notes above the axis, as the figure's title (the layout makes room for it)
        fig.suptitle("\n".join(lines), x=0.01, ha="left", fontsize=5.5, color="0.3")
    labels = []
    for y, inf in enumerate(drawn):
        st, r = styles[inf.name], rows[inf.name]
        contact, free = _finite(r.get("coverage_2sigma_contact")), _finite(r.get("coverage_2sigma_free"))
        ax.plot([free], [y], marker=st.marker, mfc="white", mec=st.color, ls="none", ms=7.5, mew=0.9)
        ax.plot([contact], [y], marker=st.marker, color=st.color, ls="none", ms=4.5)
        labels.append(inf.legend + (" *" if uncertainty_note_of(r) else ""))
    ax.axvline(0.95, color="0.5", lw=0.8, ls=":")
    ax.set_yticks(np.arange(len(drawn)), labels)
    for tick, inf in zip(ax.get_yticklabels(), drawn):
        tick.set_color(styles[inf.name].color)
    low = min([0.85] + [v for i in drawn for v in (_finite(rows[i.name].get("coverage_2sigma_contact")),
                                                    _finite(rows[i.name].get("coverage_2sigma_free"))) if np.isfinite(v)])
    ax.set_xlim(max(0.0, np.floor(20 * low) / 20 - 0.02), 1.01)
    ax.set_ylim(-0.6, len(drawn) - 0.4)
    ax.set_xlabel("2σ coverage")
    ax.grid(True, axis="x")
    handles = [plt.Line2D([], [], marker="o", color="0.3", ls="none", ms=4.5),
               plt.Line2D([], [], marker="o", mfc="white", mec="0.3", ls="none", ms=7.5)]
    style.legend_below(fig, handles, ["contact frames", "free frames"], ncol=2)
    return save_figure(fig, out, "fig_coverage")


# --- whole folders -----------------------------------------------------------------------------------------
def draw_run(folder, out=None, methods: list | None = None) -> list[Path]:
    """Every figure of a finished compare.run folder, from its CSVs and figure_data.npz, into ``out`` (default the
    folder); ``methods`` (names) chooses the series, else compare.style.select's default -> written paths."""
    from .metrics import Predictions
    folder = Path(folder)
    out = Path(out) if out else folder
    out.mkdir(parents=True, exist_ok=True)
    metrics = read_rows(_need(folder, "metrics.csv"))
    runtime = read_rows(_need(folder, "runtime.csv"))
    predictions = Predictions.read_csv(_need(folder, "predictions.csv"))
    with np.load(_need(folder, FIGURE_DATA), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    infos = infos_of([m["method"] for m in metrics], _manifest(folder))
    score = {m["method"]: _finite(m.get("mre_fc")) for m in metrics}
    chosen = style.select(infos, score, methods)
    paths = fig_errors(out, metrics, chosen)
    paths += fig_timeseries(out, predictions, data, chosen if methods else
                            style.select(infos, score, None, TIMESERIES_SERIES))
    paths += fig_overlay(out, data)
    paths += fig_time_per_frame(out, runtime, chosen)
    paths += fig_coverage(out, metrics, chosen)
    return paths


def write_figures(out, result, test: list, meta: dict, config, methods: list | None = None) -> list[Path]:
    """A run's figure data (figure_data.npz) and then its figures, drawn from the folder as
    ``python -m compare.figures`` draws them -> written paths."""
    write_figure_data(out, test, meta, config.cache)
    if methods:                           # a named method that could not run is left out, not an error
        methods = [m for m in methods if m in result.methods] or None
    return draw_run(out, out, methods)


def draw_study(folder, out=None, methods: list | None = None) -> list[Path]:
    """Every figure of a finished compare.study folder (robustness, seeds or data-size), from its CSVs -> paths."""
    from . import study_outputs, studies
    folder = Path(folder)
    out = Path(out) if out else folder
    out.mkdir(parents=True, exist_ok=True)

    def keep(rows):
        if not methods:
            return rows
        have = {r["method"] for r in rows}
        unknown = [m for m in methods if m not in have]
        if unknown:
            raise ValueError(f"--methods names {unknown}, not in these results (they hold {sorted(have)})")
        return [r for r in rows if r["method"] in methods]
    if (folder / "robustness.csv").is_file():
        return study_outputs.robustness_figures(keep(read_rows(folder / "robustness.csv")), out)
    if (folder / "seeds.csv").is_file():
        return study_outputs.seeds_figure(keep(read_rows(folder / "seeds.csv")),
                                          keep(read_rows(_need(folder, "seeds_per_seed.csv"))), out)
    if (folder / "data_size.csv").is_file():
        rows = keep(read_rows(folder / "data_size.csv"))
        return study_outputs.data_size_figure(rows, out, studies.crossing_point(rows))
    raise ValueError(f"{folder} holds no robustness.csv, seeds.csv or data_size.csv")


def redraw(folder, out=None, methods: list | None = None) -> list[Path]:
    """The figures of a compare.run or compare.study results folder, redrawn from its files -> written paths."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"results folder {folder} not found")
    if (folder / "metrics.csv").is_file():
        return draw_run(folder, out, methods)
    return draw_study(folder, out, methods)


def main(argv=None) -> int:
    """``python -m compare.figures RESULTS_DIR [--methods a,b] [--out DIR]``; returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m compare.figures", description="Redraw the figures of a finished "
                                "compare.run or compare.study results folder from its CSVs, without recomputing.")
    p.add_argument("results", help="results folder of compare.run or compare.study")
    p.add_argument("--methods", default=None, help="comma-separated method names to draw (default: the best of "
                   f"each family, at most {style.MAX_SERIES} series; diagnostic † rows only when named)")
    p.add_argument("--out", default=None, help="where to write the figures (default: the results folder)")
    a = p.parse_args(argv)
    methods = [m.strip().lower() for m in a.methods.split(",") if m.strip()] if a.methods else None
    try:
        paths = redraw(a.results, a.out, methods)
    except (ValueError, OSError, KeyError) as e:
        p.error(str(e))
    print(f"compare.figures: wrote {len(paths)} files into {Path(a.out or a.results)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
