"""Command line: ``python -m compare.run --methods cosserat,pcc,tmcalexpwmnet [--data DIR] [--quick] [--out DIR]``.

Runs every named method on the same train/test split and writes into --out: metrics.csv, predictions.csv,
runtime.csv, table_ablation.md/.tex, table_related_work.md/.tex, fig_*.png/.pdf, figure_data.npz (what
``python -m compare.figures OUT`` redraws them from) and manifest.json.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

from softforce import views

from . import figures, tables
from .harness import run_comparison
from .manifest import build_manifest, dataset_hash, write_manifest
from .method import RunConfig
from .metrics import write_metrics_csv, write_rows
from .registry import available_methods, method_class, parse_method_list

MAX_THREADS = 256
RUNTIME_COLUMNS = ["method", "family", "fit_s", "predict_s", "ms_per_frame", "ms_per_frame_median",
                   "n_frames_total", "n_valid", "n_failed"]


def add_training_and_view_options(p: argparse.ArgumentParser) -> None:
    """Add the options compare.run and compare.study share: the networks' --epochs and --patience, and the
    --segmentation and --depth backends every method is fed."""
    p.add_argument("--epochs", type=int, default=None, help="override the networks' training epochs (default: "
                   "each network's configured epochs; with --patience: the most they train)")
    p.add_argument("--patience", type=int, default=None, help="networks' early stopping: epochs without a lower "
                   "validation loss before training stops, keeping the best epoch (0: off; default: the config's)")
    p.add_argument("--precision", default=None, choices=("fp32", "bf16", "auto"),
                   help="networks' training-step arithmetic (learned.NetConfig.precision; default: the config's, fp32)")
    p.add_argument("--segmentation", default="auto", choices=views.SEGMENTATION,
                   help="segmentation backend every method is fed (default auto: the dataset's estimated masks "
                        "- the testbed's FCN-like mask_noisy, a recorded folder's mask/ - else classical)")
    p.add_argument("--depth", default="auto", choices=views.DEPTH,
                   help="depth backend every method is fed (default auto: testbed DPT-like relative depth "
                        "aligned on the plate and base; recorded: the folder's depth/, else dpt)")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m compare.run", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="methods: " + ", ".join(available_methods()))
    p.add_argument("--methods", default="all",
                   help="comma-separated method names, or 'all' (default: all registered methods)")
    p.add_argument("--data", default=None, help="testbed or recorded-layout dataset folder "
                   "(default: the embedded testbed dataset, generated and cached on first use)")
    p.add_argument("--quick", action="store_true", help="small default dataset, few epochs, fewer "
                   "calibration frames: finishes in about 5 minutes on 2 cores (default: the full run)")
    p.add_argument("--out", default=None, help="output folder (default results/compare or results/compare-quick)")
    p.add_argument("--seed", type=int, default=0, help="seed of training and subsampling (default 0)")
    p.add_argument("--checkpoint", action="append", default=[], metavar="[NAME=]PATH",
                   help="use a trained network checkpoint instead of training (NAME=PATH; a bare PATH applies "
                        "to the only network named in --methods); repeatable (default: train every network)")
    add_training_and_view_options(p)
    p.add_argument("--fcn-weights", default=None, metavar="FILE", help="trained shape.fcn weights for "
                   "--segmentation fcn (default: train it on the training split's masks)")
    p.add_argument("--dpt-weights", default=None, metavar="DIR", help="local DPT folder (save_pretrained) for "
                   "--depth dpt (default: none; --depth dpt then refuses to run)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads of the whole run (default 2)")
    p.add_argument("--train-workers", type=int, default=None, metavar="N", help="background processes that train "
                   "the networks while the physics methods run, sharing --threads (default: one per thread when "
                   "--threads is 2 or more, else 0: the networks train in this process)")
    p.add_argument("--fresh", action="store_true", help="discard trained networks cached in OUT/work first "
                   "(default: reuse them)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (default: bars on)")
    p.add_argument("--figure-methods", default=None, help="comma-separated methods the figures draw (default: "
                   "the best of each family, at most 8; redraw later with python -m compare.figures OUT)")
    p.add_argument("--list", action="store_true", help="list the known methods and exit (default: run them)")
    return p


def _checkpoints(items: list, names: list) -> dict:
    nets = [n for n in names if getattr(method_class(n), "family", "") == "learned"]
    out = {}
    for item in items:
        if "=" in item:
            name, path = item.split("=", 1)
            name = name.strip().lower()
            if name not in nets:
                raise ValueError(f"--checkpoint names {name!r}, which is not a network in --methods ({nets})")
        else:
            if len(nets) != 1:
                raise ValueError(f"a bare --checkpoint PATH needs exactly one network in --methods, got {nets}; "
                                 "use NAME=PATH")
            name, path = nets[0], item
        if not Path(path).is_file():
            raise ValueError(f"--checkpoint file not found: {path}")
        from learned import load_checkpoint     # verified now (digest, finite weights, name, spec), before any compute
        try:
            load_checkpoint(path, expected_name=getattr(method_class(name), "model_name", "") or name)
        except ValueError as e:
            raise ValueError(f"--checkpoint {name}={path}: {e}") from None
        out[name] = str(Path(path).resolve())
    return out


class _OutLock:
    """``--out`` claimed for one run: a folder (created), writable, and not in use by another compare.run."""

    NAME = ".compare.lock"

    def __init__(self, out: Path):
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} exists and is not a folder")
        try:
            out.mkdir(parents=True, exist_ok=True)
            self.file = open(out / self.NAME, "a+")
        except OSError as e:
            raise ValueError(f"--out {out} cannot be written ({e.strerror or e}); choose another folder") from None
        try:
            import fcntl
        except ImportError:                # no advisory locks on this platform: writable is all we check
            return
        try:
            fcntl.flock(self.file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.file.seek(0)
            holder = self.file.read().strip() or "another process"
            self.file.close()
            raise ValueError(f"--out {out} is in use by another compare.run ({holder}); wait for it to finish "
                             "or choose another --out") from None
        self.file.seek(0)
        self.file.truncate()
        self.file.write(f"pid {os.getpid()}, started {time.strftime('%Y-%m-%dT%H:%M:%S')}\n")
        self.file.flush()

    def release(self) -> None:
        if not self.file.closed:
            self.file.truncate(0)
            self.file.close()        # closing drops the lock


def open_dataset(a, parser, progress: bool, timings: dict, **default_kw):
    """(path, dataset) of the CLI's --data, else of the default dataset (``default_kw`` to
    rigdata.default_dataset; generated on first use, its time in timings["dataset_s"]); an unreadable folder is
    a usage error."""
    import rigdata
    t0 = time.perf_counter()
    data = Path(a.data) if a.data else rigdata.default_dataset(quick=a.quick, progress=progress, **default_kw)
    timings["dataset_s"] = time.perf_counter() - t0
    try:
        return data, rigdata.load_dataset(data)
    except (ValueError, OSError) as e:
        parser.error(f"--data {data}: {e}")


def _method_descriptions(result) -> dict:
    out = {}
    for name, m in result.methods.items():
        out[name] = {"label": m.label, "family": m.family, "description": m.description}
    for name, why in result.skipped.items():
        out[name] = {"skipped": why}
    for r in result.runtime:
        out[r["method"]].update({k: r[k] for k in RUNTIME_COLUMNS[2:]}, stage_ms_per_frame=r["stage_ms"],
                                per_sequence=r["info"])
    return out


def main(argv=None) -> int:
    """Parse arguments, run the comparison, write every output; returns the exit status."""
    locks: list = []
    try:
        return _main(argv, locks)
    finally:
        for lock in locks:
            lock.release()


def _main(argv, locks: list) -> int:
    t_start = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    parser = _parser()
    a = parser.parse_args(argv)
    if a.list:
        for name in available_methods():
            cls = method_class(name)
            print(f"{name:16s} {cls.description}")
        return 0
    try:
        names = parse_method_list(a.methods)
        checkpoints = _checkpoints(a.checkpoint, names)
        fig_methods = parse_method_list(a.figure_methods) if a.figure_methods else None
        if fig_methods and set(fig_methods) - set(names):
            raise ValueError(f"--figure-methods {sorted(set(fig_methods) - set(names))} not in --methods")
        if a.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {a.seed}")
        if not 1 <= a.threads <= MAX_THREADS:
            raise ValueError(f"--threads must be between 1 and {MAX_THREADS}, got {a.threads}")
        if a.train_workers is not None and not 0 <= a.train_workers <= a.threads:
            raise ValueError(f"--train-workers must be between 0 and --threads ({a.threads}), got {a.train_workers}")
        if a.epochs is not None and not 1 <= a.epochs <= 100_000:
            raise ValueError(f"--epochs must be between 1 and 100000, got {a.epochs}")
        if a.patience is not None and not 0 <= a.patience <= 100_000:
            raise ValueError(f"--patience must be between 0 and 100000, got {a.patience}")
        out = Path(a.out) if a.out else Path("results") / ("compare-quick" if a.quick else "compare")
        if a.data and (out.resolve() == Path(a.data).resolve() or Path(a.data).resolve() in out.resolve().parents):
            raise ValueError(f"--out {out} lies inside --data {a.data}: results never go into the dataset folder")
        locks.append(_OutLock(out))       # before any compute: a folder, writable, not in use
    except ValueError as e:               # UnknownMethodError included
        parser.error(str(e))
    import torch
    torch.set_num_threads(a.threads)
    progress = not a.no_progress
    timings = {"started": started}
    data, ds = open_dataset(a, parser, progress, timings)
    t0 = time.perf_counter()
    digest = dataset_hash(data, progress=progress)
    timings["hash_s"] = time.perf_counter() - t0
    spec = views.ViewSpec(a.segmentation, a.depth)
    work = out / "work" / (f"{digest[:12]}-{'quick' if a.quick else 'default'}-e{a.epochs or 'cfg'}-s{a.seed}"
                           f"-{a.segmentation}-{a.depth}{'' if a.patience is None else f'-p{a.patience}'}"
                           f"{'' if a.precision is None else f'-{a.precision}'}")
    if a.fresh and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    test = list(ds.split("test"))
    n_test_frames = sum(len(s) for s in test)
    label = f"{Path(data).resolve().name} ({len(test)} test seq., {n_test_frames} frames)"
    for flag, value in (("--fcn-weights", a.fcn_weights), ("--dpt-weights", a.dpt_weights)):
        if value is not None and not Path(value).exists():
            parser.error(f"{flag} {value}: not found")
    config = RunConfig(quick=a.quick, seed=a.seed, checkpoints=checkpoints, progress=progress, workdir=work,
                       epochs=a.epochs, patience=a.patience, precision=a.precision, views=spec,
                       fcn_weights=a.fcn_weights,
                       dpt_weights=a.dpt_weights)
    t0 = time.perf_counter()
    workers = (a.threads if a.threads >= 2 else 0) if a.train_workers is None else a.train_workers
    result = run_comparison(ds, names, config, progress=progress, train_workers=workers,
                            train_threads=max(1, a.threads // max(workers, 1)))
    timings["methods_s"] = time.perf_counter() - t0
    if not result.runtime:
        print("compare: no method could run on this dataset: " + "; ".join(f"{k}: {v}" for k, v in
                                                                           result.skipped.items()), file=sys.stderr)
        return 1
    for r in result.runtime:             # never silent: a method without one trusted frame has NaN metrics
        if r["n_valid"] == 0:
            print(f"compare: warning: {r['method']} gave no trusted estimate on any of its {r['n_frames_total']} "
                  "test frames; its metrics are NaN", file=sys.stderr)
    for name, note in result.predictions.notes.items():   # never only in the manifest
        print(f"compare: warning: {name}: its uncertainty cannot be promised: {note}", file=sys.stderr)
    metrics = result.predictions.metrics()
    result.predictions.write_csv(out / "predictions.csv")
    write_metrics_csv(metrics, out / "metrics.csv")
    write_rows(result.runtime, out / "runtime.csv", RUNTIME_COLUMNS)
    tables.write_tables(out, metrics, result.runtime, result.methods, label)
    t0 = time.perf_counter()
    figures.write_figures(out, result, test, ds.meta, config, fig_methods)
    timings["figures_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    args = {k: v for k, v in vars(a).items()}
    args["methods"] = names
    dataset = {"path": str(Path(data).resolve()), "sha256": digest, "label": label, "n_sequences": len(ds),
               "train": list(ds.meta.get("split", {}).get("train", [])), "test": [s.name for s in test],
               "n_test_frames": n_test_frames, "fmax_N": result.predictions.fmax()}
    manifest = build_manifest(args, dataset, _method_descriptions(result), timings, config.records, a.seed)
    write_manifest(out / "manifest.json", manifest)
    print(tables.table_ablation(metrics, result.methods, label)[0])
    print(f"compare: wrote {out} in {timings['total_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
