"""The paper's figures from a run (matplotlib, Agg backend), each saved as PNG and PDF.

- ``fig_errors``: RMSE (N) and MRE (%) per axis and |Fc| for every method (the paper's error figure);
- ``fig_timeseries``: true vs predicted force around contact and detachment (the visualisation figure);
- ``fig_overlay``: a test image with the reconstructed, fitted and true centrelines projected onto it;
- ``fig_time_per_frame``: compute time per frame per method.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

AXES = ("fx", "fy", "fz", "fc")
AXIS_LABELS = ("$F_x$", "$F_y$", "$F_z$", "$|F_c|$")
RMSE_FLOOR, MRE_FLOOR = 1e-4, 1e-2      # log-scale floors of the error figure (N, %)


def save_figure(fig, out, stem: str, dpi: int = 150, crop: bool = True) -> list[Path]:
    """Save a matplotlib figure as OUT/STEM.png and .pdf (cropped to its content unless crop=False), close it,
    and return the two paths."""
    paths = [Path(out) / f"{stem}.png", Path(out) / f"{stem}.pdf"]
    for p in paths:
        fig.savefig(p, dpi=dpi, bbox_inches="tight" if crop else None)
    plt.close(fig)
    return paths


def _label(methods: dict, name: str) -> str:
    return getattr(methods.get(name), "label", name) or name


def fig_errors(out: Path, metrics: list[dict], methods: dict) -> list[Path]:
    """RMSE and MRE per axis for every method (line chart like the paper's error figure) -> paths."""
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    x = np.arange(4)
    floors = (RMSE_FLOOR, MRE_FLOOR)
    for m in metrics:
        lab = _label(methods, m["method"])
        style = "o--" if getattr(methods.get(m["method"]), "uses_ground_truth", False) else "o-"
        for ax, kind, floor in zip(axs, ("rmse", "mre"), floors):
            ax.plot(x, np.maximum([m[f"{kind}_{a}"] for a in AXES], floor), style, label=lab)
    for ax, title, floor in zip(axs, ("RMSE (N)", "MRE (% of $F_{max}$)"), floors):
        ax.set_xticks(x, AXIS_LABELS)
        ax.set_title(title)
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.7 * floor)
        ax.grid(True, which="both", alpha=0.3)
    axs[0].text(0.01, 0.01, f"values below {RMSE_FLOOR:g} N / {MRE_FLOOR:g} % drawn at that floor",
                transform=axs[0].transAxes, fontsize=6, color="0.4")
    axs[1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.suptitle("Force estimation error per axis (test split)")
    return save_figure(fig, out, "fig_errors")


def _transitions(contact: np.ndarray) -> tuple[int, int]:
    c = np.asarray(contact, bool).astype(int)
    d = np.diff(c)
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


def fig_timeseries(out: Path, predictions, test: list, methods: dict) -> list[Path]:
    """True vs predicted Fx, Fy, Fz, |F| over one test sequence with contact shaded -> paths."""
    seq = pick_sequence(test)
    T = len(seq)
    t = np.asarray(seq["time"], float) if "time" in seq.keys() else np.arange(T) / 5.0
    true = np.asarray(seq["force"], float)
    contact = np.asarray(seq["contact"], bool) if "contact" in seq.keys() else np.zeros(T, bool)
    fig, axs = plt.subplots(1, 4, figsize=(15, 3.4), sharex=True)
    true4 = np.column_stack([true, np.linalg.norm(true, axis=1)])
    for j, ax in enumerate(axs):
        ax.plot(t, true4[:, j], "k-", lw=2.2, label="true")
        for k in np.flatnonzero(contact):
            ax.axvspan(t[k] - 0.5 * (t[1] - t[0] if T > 1 else 0.2), t[k] + 0.5 * (t[1] - t[0] if T > 1 else 0.2),
                       color="0.9", lw=0)
        ax.set_title(AXIS_LABELS[j])
        ax.set_xlabel("time (s)")
        ax.grid(True, alpha=0.3)
    axs[0].set_ylabel("force (N)")
    for name in predictions.methods():
        seqs, frames, _, pred = predictions.arrays(name)
        sel = seqs == seq.name
        if not sel.any():
            continue
        p = np.full((T, 3), np.nan)
        p[frames[sel]] = pred[sel]
        p4 = np.column_stack([p, np.linalg.norm(p, axis=1)])
        style = ".--" if getattr(methods.get(name), "uses_ground_truth", False) else ".-"
        for j, ax in enumerate(axs):
            ax.plot(t, p4[:, j], style, lw=1, ms=3, label=_label(methods, name))
    axs[-1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.suptitle(f"Sequence {seq.name}: true vs predicted tip force (grey: contact with the plate)")
    return save_figure(fig, out, "fig_timeseries")


def _overlay_frame(seq) -> int:
    if "contact" in seq.keys() and np.any(seq["contact"]):
        idx = np.flatnonzero(seq["contact"])
        return int(idx[len(idx) // 2])
    return len(seq) // 2


def fig_overlay(out: Path, test: list, meta: dict, config) -> list[Path]:
    """A test frame with the run's reconstructed and Cosserat-fitted centrelines and the true one -> paths.

    Reuses what the run computed (the physics methods' reconstructions and fitted shapes); solves nothing.
    """
    import shape
    from . import physics
    seq = pick_sequence(test)
    k = _overlay_frame(seq)
    rgb = physics.frame_of(seq, "rgb", k)
    rig = physics.Rig.from_meta(meta)
    fig, (ax, ax3) = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw={"width_ratios": [1.35, 1]})
    ax.imshow(rgb, interpolation="nearest")
    curves = {}
    if "centreline" in seq.keys():
        curves["true centreline"] = (np.asarray(seq["centreline"][k], float), "g-")
    recs = [(label, v) for (label, name), v in config.cache.reconstruction.items() if name == seq.name]
    if recs:
        label, rec = recs[0]
        if rec.points[k] is not None:
            curves[f"reconstructed ({label})"] = (rec.points[k], "r.")
        else:
            ax.text(2, 8, f"reconstruction failed: {rec.failed.get(k, '')}"[:80], color="w", fontsize=7)
    fitted = config.cache.fitted_shapes.get(("cosserat", seq.name), {})
    if k in fitted:
        curves["Cosserat fit"] = (fitted[k], "b--")
    for name, (P, style) in curves.items():
        uv = shape.project(shape.base_to_camera(P, rig.R_CB, rig.t_CB), rig.K)
        ax.plot(uv[:, 0], uv[:, 1], style, ms=4, lw=1.5, label=name)
        ax3.plot(P[:, 0] * 1e3, P[:, 2] * 1e3, style, ms=4, lw=1.5, label=name)
    ax.set_title(f"{seq.name}, frame {k}" + (" (contact)" if "contact" in seq.keys() and seq["contact"][k] else ""))
    ax.axis("off")
    ax.legend(fontsize=7, loc="lower right")
    ax3.set_xlabel("$x_B$ (mm)")
    ax3.set_ylabel("$z_B$ (mm)")
    ax3.invert_yaxis()
    ax3.set_aspect("equal", adjustable="datalim")
    ax3.grid(True, alpha=0.3)
    ax3.set_title("centrelines in the base frame (x-z)")
    return save_figure(fig, out, "fig_overlay")


def fig_time_per_frame(out: Path, runtime: list[dict]) -> list[Path]:
    """Mean compute time per frame (ms, log scale) per method -> paths."""
    fig, ax = plt.subplots(figsize=(7, 0.45 * max(len(runtime), 2) + 1.2))
    labels = [r["label"] or r["method"] for r in runtime]
    ms = [r["ms_per_frame"] for r in runtime]
    colors = ["tab:blue" if r["family"] == "physics" else "tab:orange" for r in runtime]
    y = np.arange(len(runtime))
    ax.barh(y, ms, color=colors)
    for yi, v in zip(y, ms):
        ax.text(v, yi, f" {v:.1f} ms", va="center", fontsize=8)
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    ax.set_xscale("log")
    finite = [v for v in ms if np.isfinite(v) and v > 0]
    if finite:
        ax.set_xlim(0.5 * min(finite), 4 * max(finite))
    ax.set_xlabel("time per frame (ms), this machine (blue: physics, orange: networks)")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    return save_figure(fig, out, "fig_time_per_frame")


def write_figures(out: Path, result, test: list, meta: dict, config, metrics: list[dict]) -> list[Path]:
    """All four figures of a run into out -> list of written paths."""
    out = Path(out)
    paths = fig_errors(out, metrics, result.methods)
    paths += fig_timeseries(out, result.predictions, test, result.methods)
    paths += fig_overlay(out, test, meta, config)
    paths += fig_time_per_frame(out, result.runtime)
    return paths
