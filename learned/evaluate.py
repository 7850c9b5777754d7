"""Evaluate trained networks on a dataset split, and the five Table I networks trained and measured as one command.

    python -m learned.evaluate --data DIR --config small --epochs 20 --out runs/ablation
trains (or resumes) the five models in --out and writes their metrics to ablation.csv there (the PWM
pre-training stage runs once and is shared by mcalexpwmnet and tmcalexpwmnet). The Table I layout itself (with
the inputs, coverage and the paper's cited rows) is compare.tables', written by ``python -m compare.run``.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from rigdata.metrics import force_metrics
from .model import MODEL_NAMES

__all__ = ["evaluate_predictor", "ablation"]

_COLUMNS = ("rmse_fx", "rmse_fy", "rmse_fz", "rmse_fc", "mre_fx", "mre_fy", "mre_fz", "mre_fc")


def evaluate_predictor(predictor: Any, sequences: Iterable[Any]) -> dict[str, float]:
    """Predictor and sequences -> force_metrics over all their frames, plus inference fps."""
    true, pred, seconds = [], [], 0.0
    for seq in sequences:
        t0 = time.perf_counter()
        pred.append(predictor.predict_sequence(seq))
        seconds += time.perf_counter() - t0
        true.append(np.asarray(seq["force"], dtype=np.float64))
    if not true:
        raise ValueError("sequences is empty")
    true_all, pred_all = np.concatenate(true), np.concatenate(pred)
    out = force_metrics(true_all, pred_all)
    out["fps"] = float(len(true_all) / max(seconds, 1e-12))
    return out


def ablation(dataset: Any, out_dir: str | Path, config: str = "small", epochs: int | None = None,
             pretrain_epochs: int | None = None, seed: int = 0, names: Iterable[str] = MODEL_NAMES,
             progress: bool = True) -> list[dict[str, Any]]:
    """Train (or resume) each model in ``out_dir/<name>`` and evaluate on the test split -> rows."""
    from .predict import load_predictor
    from .training import train_model

    out_dir = Path(out_dir)
    rows = []
    test = dataset.split("test")
    pwm_ckpt = None                       # stage 1 is the same for both PWM models: train it once
    for name in names:
        t0 = time.perf_counter()
        path = train_model(name, dataset, config=config, epochs=epochs, out_dir=out_dir / name,
                           seed=seed, progress=progress, pretrain_epochs=pretrain_epochs,
                           pwm_checkpoint=pwm_ckpt)
        if pwm_ckpt is None and (out_dir / name / "pwmnet.pt").exists():
            pwm_ckpt = out_dir / name / "pwmnet.pt"
        predictor = load_predictor(path)
        metrics = evaluate_predictor(predictor, test)
        hist = predictor.history
        metrics.update(method=name, epochs=len(hist), train_wall_s=time.perf_counter() - t0,
                       s_per_epoch=float(np.mean([h["seconds"] for h in hist])) if hist else 0.0)
        rows.append(metrics)
        if progress:
            print(f"{name}: " + ", ".join(f"{k}={metrics[k]:.4g}" for k in _COLUMNS), flush=True)
    _write(rows, out_dir)
    return rows


def _write(rows: list[dict[str, Any]], out_dir: Path) -> None:
    """The rows' metrics (N, % of Fmax, frames per second, epochs) to out_dir/ablation.csv."""
    out_dir.mkdir(parents=True, exist_ok=True)
    keys = ["method", *_COLUMNS, "fmax", "n_frames", "fps", "epochs", "s_per_epoch"]
    with open(out_dir / "ablation.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def main(argv: list[str] | None = None) -> int:
    """Command line for ``ablation``; prints ablation.csv."""
    p = argparse.ArgumentParser(prog="python -m learned.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--data", default=None, help="dataset folder (default: rigdata.default_dataset())")
    p.add_argument("--config", default="small", choices=("small", "paper"))
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--pretrain-epochs", type=int, default=None)
    p.add_argument("--models", default=",".join(MODEL_NAMES), help="comma-separated names")
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if not 1 <= args.threads <= 256:
        p.error(f"--threads must be between 1 and 256, got {args.threads}")
    import torch

    import rigdata

    torch.set_num_threads(args.threads)
    data = args.data if args.data is not None else rigdata.default_dataset()
    names = [n.strip() for n in args.models.split(",") if n.strip()]
    unknown = [n for n in names if n not in MODEL_NAMES]
    if unknown:
        p.error(f"unknown models {unknown}; names are {', '.join(MODEL_NAMES)}")
    ablation(rigdata.load_dataset(data), args.out, args.config, args.epochs, args.pretrain_epochs,
             args.seed, names, progress=not args.no_progress)
    print((Path(args.out) / "ablation.csv").read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
