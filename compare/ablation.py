"""Component ablation of the Table I family: each component the paper says helps, removed or changed alone.

    python -m compare.ablation [--data DIR | --profile quick] --seeds 0,1,2 --out runs/ablation

trains (or resumes) every variant of :data:`VARIANTS` per seed in ``OUT/seed-S/VARIANT`` on the training split
as compare.run's networks see it (``--segmentation``, ``--depth``), predicts the test split and writes
``variants.csv`` (one row per variant and seed: metrics, epochs trained, best epoch, seconds),
``variants_summary.csv`` and ``variants.md`` (|Fc| MRE mean ± std over seeds, and its paired-bootstrap
difference to the variant's reference over test sequences and seeds, with the 95 % interval). Every variant is
a Table I network with config overrides (``learned.get_config`` fields), so it is reproducible with
``learned.train_model(base, ..., **overrides)``.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigdata.metrics import force_metrics

__all__ = ["Variant", "VARIANTS", "run_ablation", "summarise"]


@dataclass(frozen=True)
class Variant:
    """One ablation row: a Table I network, config overrides, the variant it is compared with and why."""

    base: str
    overrides: dict = field(default_factory=dict)
    reference: str | None = None
    tests: str = ""


#: name -> Variant. Each reference differs from its variant in one component only.
VARIANTS: dict[str, Variant] = {
    "tmcalexpwmnet": Variant("tmcalexpwmnet", {}, None, "the full network (Table I's best)"),
    "window-2": Variant("tmcalexpwmnet", {"seq_len": 2}, "tmcalexpwmnet", "LSTM window of 2 frames (0.4 s)"),
    "window-4": Variant("tmcalexpwmnet", {"seq_len": 4}, "tmcalexpwmnet", "LSTM window of 4 frames (0.8 s)"),
    "window-16": Variant("tmcalexpwmnet", {"seq_len": 16}, "tmcalexpwmnet", "LSTM window of 16 frames (3.2 s)"),
    "no-lstm": Variant("mcalexpwmnet", {}, "tmcalexpwmnet", "the LSTM removed (MCAlexPWMNet)"),
    "no-pretraining": Variant("tmcalexpwmnet", {"pwm_query": "signal"}, "tmcalexpwmnet",
                              "Feature-pwm replaced by a learned embedding of the PWM: no pre-training stage"),
    "image-feature-pwm": Variant("tmcalexpwmnet", {"pwm_query": "image"}, "tmcalexpwmnet",
                                 "Feature-pwm read from the images by the pre-trained PWM network, not "
                                 "elevated from the measured PWM"),
    "cross-attention-no-pretraining": Variant("mcalexpwmnet", {"pwm_query": "signal"}, "mcalexnet-pwm",
                                              "cross-attention on a learned PWM embedding, against concatenation "
                                              "of the same standardised PWM"),
    "mcalexnet-pwm": Variant("mcalexnet-pwm", {}, "mcalexnet", "the standardised PWM concatenated"),
    "mcalexnet-pwm-raw": Variant("mcalexnet-pwm", {"pwm_input": "raw"}, "mcalexnet-pwm",
                                 "the raw PWM (0-255) concatenated: the paper's mismatched amplitudes"),
    "mcalexnet": Variant("mcalexnet", {}, "scalexnet", "depth and mask beside RGB (the multi-input branches)"),
    "scalexnet": Variant("scalexnet", {}, None, "RGB only"),
}
METRIC_KEYS = ("mre_fx", "mre_fy", "mre_fz", "mre_fc", "rmse_fc")


def _test_terms(predictor, test: list, fmax: float) -> tuple[dict, np.ndarray, np.ndarray]:
    """(metrics, per-frame |Fc| MRE terms (N,), sequence labels (N,)) of a predictor on the test sequences."""
    from .intervals import frame_terms
    true = [np.asarray(s["force"], float) for s in test]
    pred = [np.asarray(predictor.predict_sequence(s), float) for s in test]
    t, p = np.concatenate(true), np.concatenate(pred)
    groups = np.concatenate([[str(s.name)] * len(s) for s in test])
    return force_metrics(t, p, fmax), frame_terms(t, p, fmax)["mre_fc"], groups


def run_ablation(dataset, out_dir, variants: list[str], seeds: list[int], segmentation: str = "auto",
                 depth: str = "auto", epochs: int | None = None, patience: int | None = None,
                 progress: bool = True) -> tuple[list[dict], dict]:
    """Train (resume) and test every (variant, seed) -> (rows, {(variant, seed): (terms, groups)})."""
    from learned.predict import load_predictor
    from learned.train import viewed_splits
    from learned.training import best_epoch, train_model
    out_dir = Path(out_dir)
    rows, terms = [], {}
    for seed in seeds:
        train, test = viewed_splits(dataset, segmentation, depth, seed, progress)
        fmax = max(float(np.linalg.norm(np.asarray(s["force"], float), axis=1).max()) for s in test)
        for name in variants:
            v = VARIANTS[name]
            t0 = time.perf_counter()
            path = train_model(v.base, train, config="small", out_dir=out_dir / f"seed-{seed}" / name, seed=seed,
                               progress=progress, epochs=epochs, patience=patience, **v.overrides)
            predictor = load_predictor(path)
            metrics, frame, groups = _test_terms(predictor, test, fmax)
            hist = predictor.history
            terms[(name, seed)] = (frame, groups)
            rows.append({"variant": name, "seed": seed, "base": v.base, "overrides": repr(v.overrides),
                         **{k: metrics[k] for k in METRIC_KEYS}, "n_frames": metrics["n_frames"],
                         "epochs_trained": len(hist), "best_epoch": best_epoch(hist),
                         "training_epoch_seconds": float(sum(h.get("seconds", 0.0) for h in hist)),
                         "wall_s": time.perf_counter() - t0})
            if progress:
                print(f"ablation seed {seed} {name}: |Fc| MRE {metrics['mre_fc']:.2f} % "
                      f"({len(hist)} epochs, best {best_epoch(hist)})", flush=True)
    return rows, terms


def summarise(rows: list[dict], terms: dict, n_boot: int = 2000) -> list[dict]:
    """Rows of run_ablation -> one row per variant: |Fc| MRE mean and std over seeds, epochs, and the
    paired-bootstrap difference to its reference (over test sequences and seeds) with its 95 % interval."""
    from .intervals import paired_bootstrap
    out = []
    names = list(dict.fromkeys(r["variant"] for r in rows))
    for name in names:
        mine = [r for r in rows if r["variant"] == name]
        v = np.array([r["mre_fc"] for r in mine])
        row = {"variant": name, "base": mine[0]["base"], "overrides": mine[0]["overrides"],
               "tests": VARIANTS[name].tests, "n_seeds": len(mine), "mre_fc_mean": float(v.mean()),
               "mre_fc_std": float(v.std(ddof=1)) if len(v) > 1 else float("nan"),
               "epochs_trained_mean": float(np.mean([r["epochs_trained"] for r in mine])),
               "reference": VARIANTS[name].reference, "delta": float("nan"), "delta_lo": float("nan"),
               "delta_hi": float("nan"), "significant": False}
        ref = VARIANTS[name].reference
        seeds = [r["seed"] for r in mine if (ref, r["seed"]) in terms]
        if ref in names and seeds:
            a = np.stack([terms[(name, s)][0] for s in seeds])
            b = np.stack([terms[(ref, s)][0] for s in seeds])
            d = paired_bootstrap(a, b, terms[(name, seeds[0])][1], n_boot)
            row.update(delta=d["diff"], delta_lo=d["lo"], delta_hi=d["hi"],
                       significant=bool(d["significant"]))
        out.append(row)
    return out


def _write(rows: list[dict], summary: list[dict], out: Path, label: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, data in (("variants.csv", rows), ("variants_summary.csv", summary)):
        with open(out / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(data[0]))
            w.writeheader()
            w.writerows(data)
    lines = [f"**Ablation on {label}: |Fc| MRE (%) mean ± std over seeds; Δ = variant − reference with its 95 % "
             "paired-bootstrap interval over test sequences and seeds (* : the interval excludes 0).**", "",
             "| variant | what it changes | \\|Fc\\| MRE | epochs | reference | Δ [95 % CI] |", "|---|---|---:|---:|---|---:|"]
    for r in summary:
        sd = "–" if not np.isfinite(r["mre_fc_std"]) else f"{r['mre_fc_std']:.2f}"
        ci = ("[–, –]" if not np.isfinite(r["delta_lo"]) else f"[{r['delta_lo']:+.2f}, {r['delta_hi']:+.2f}]"
              + (" *" if r["significant"] else ""))
        delta = "" if not np.isfinite(r["delta"]) else f"{r['delta']:+.2f} {ci}"
        lines.append(f"| {r['variant']} | {r['tests']} | {r['mre_fc_mean']:.2f} ± {sd} | {r['epochs_trained_mean']:.0f} "
                     f"| {r['reference'] or ''} | {delta} |")
    (out / "variants.md").write_text("\n".join(lines) + "\n")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m compare.ablation", description=__doc__.splitlines()[0])
    p.add_argument("--data", default=None, help="dataset folder (default: the embedded dataset of --profile)")
    p.add_argument("--profile", default=None, choices=("quick", "default", "paper"),
                   help="embedded testbed dataset when --data is not given (default: default)")
    p.add_argument("--variants", default="all", help=f"comma-separated variants or 'all' ({', '.join(VARIANTS)})")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated training seeds (default 0,1,2)")
    p.add_argument("--epochs", type=int, default=None, help="most epochs per network (small config's default)")
    p.add_argument("--patience", type=int, default=None, help="early-stopping patience (small config's default)")
    p.add_argument("--segmentation", default="auto", help="segmentation backend, as compare.run")
    p.add_argument("--depth", default="auto", help="depth backend, as compare.run")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples (default 2000)")
    p.add_argument("--out", required=True, help="output folder (checkpoints per seed and variant, tables)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars or lines")
    return p


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run the ablation, write and print its table; the exit status."""
    p = _parser()
    a = p.parse_args(argv)
    names = list(VARIANTS) if a.variants.strip() == "all" else [n.strip() for n in a.variants.split(",") if n.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        p.error(f"--variants: unknown {unknown}; variants are {', '.join(VARIANTS)}")
    try:
        seeds = list(dict.fromkeys(int(s) for s in a.seeds.split(",") if s.strip()))
    except ValueError:
        p.error(f"--seeds must be comma-separated integers, got {a.seeds!r}")
    if not seeds or min(seeds) < 0:
        p.error(f"--seeds must name integers >= 0, got {a.seeds!r}")
    for flag, value, lo in (("--epochs", a.epochs, 1), ("--patience", a.patience, 0), ("--threads", a.threads, 1),
                            ("--bootstrap", a.bootstrap, 100)):
        if value is not None and value < lo:
            p.error(f"{flag} must be >= {lo}, got {value}")
    if a.data is not None and a.profile is not None:
        p.error("--profile chooses the embedded dataset: give it or --data, not both")
    import torch

    import rigdata
    torch.set_num_threads(a.threads)
    data = Path(a.data) if a.data else rigdata.default_dataset(profile=a.profile or "default",
                                                               progress=not a.no_progress)
    try:
        ds = rigdata.load_dataset(data)
    except (ValueError, OSError) as e:
        p.error(f"--data {data}: {e}")
    try:
        rows, terms = run_ablation(ds, a.out, names, seeds, a.segmentation, a.depth, a.epochs, a.patience,
                                   progress=not a.no_progress)
    except ValueError as e:
        p.error(str(e))
    summary = summarise(rows, terms, a.bootstrap)
    label = f"{data.resolve().name} ({len(ds.split('test'))} test seq.), seeds {','.join(map(str, seeds))}"
    _write(rows, summary, Path(a.out), label)
    print((Path(a.out) / "variants.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
