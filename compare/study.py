"""Command line: ``python -m compare.study KIND [--data DIR] [--methods ...] [--quick] [--out DIR] [--backend B]``.

KIND is ``robustness`` (every method rerun with one perturbation of what it is told about the rig, or of
its test inputs, at a time), ``seeds`` (every method over several seeds: mean ± std, bootstrap intervals
over test sequences, a paired-bootstrap ranking) or ``data-size`` (|Fc| MRE against the number of training
sequences and of calibration frames). Each study is a set of independent cells (compare/cells.py) run in
parallel and cached by the hash of their inputs (an interrupted study resumes), and writes into --out a CSV,
Markdown + LaTeX tables, PNG + PDF figures and manifest.json (docs/studies.md).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from . import perturb, studies, study_outputs
from .cell_runner import BACKENDS, cell_threads, run_cells
from .manifest import build_manifest, dataset_hash, write_manifest
from .registry import parse_method_list
from .run import _OutLock, add_training_and_view_options, open_dataset

ROBUSTNESS_COLUMNS = ["perturbation", "magnitude", "unit", "method", "family", "mre_fc", "delta_mre_fc", "delta_lo",
                      "delta_hi", "delta_significant", "rmse_fc",
                      "mre_fx", "mre_fy", "mre_fz", "rmse_fx", "rmse_fy", "rmse_fz", "coverage_2sigma",
                      "coverage_2sigma_contact", "coverage_2sigma_free", "uncertainty_note", "n_frames", "n_test_frames",
                      "calibrated_modulus_Pa", "calibrated_gain_mean"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m compare.study", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=studies.STUDIES, help="which study")
    p.add_argument("--data", default=None, help="dataset folder (default: the embedded testbed dataset of "
                   "--profile, generated and cached on first use)")
    p.add_argument("--profile", default=None, choices=("quick", "default", "paper"),
                   help="embedded dataset profile when --data is not given (default: quick with --quick, else "
                        "default; paper: 250 sequences, hours)")
    p.add_argument("--methods", default=None, help="comma-separated method names (default depends on the study)")
    p.add_argument("--quick", action="store_true", help="quick mode: quick dataset, few epochs, fewer calibration "
                   "frames, fewer perturbation magnitudes (each study about 10 minutes or less on 2 cores; "
                   "default: the full study)")
    p.add_argument("--out", default=None, help="output folder (default results/study-KIND[-quick])")
    p.add_argument("--backend", default="process", choices=BACKENDS, help="how cells run: a process pool "
                   "(default), Ray (a local instance with --workers CPUs unless one is running), or serial")
    p.add_argument("--workers", type=int, default=None, help="parallel cells (default min(2, CPUs))")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads of the whole study (default 2, as "
                   "compare.run): each of the --workers parallel cells gets THREADS // workers, at least 1; serial: all")
    p.add_argument("--seed", type=int, default=0, help="seed of the robustness and data-size studies' cells: "
                   "training and subsampling (default 0; the seeds study takes --seeds)")
    p.add_argument("--seeds", default="0,1,2", help="seeds study: comma-separated seeds (default 0,1,2)")
    p.add_argument("--sizes", default=None, help="data-size study: training-sequence counts, 'all' for the whole "
                   "split (default 5,10,20,40,all; quick 2,4,all)")
    p.add_argument("--calibration-frames", default=None, help="data-size study: physics calibration frame counts "
                   "(free + contact; default 10,20,50,100; quick 16,48)")
    p.add_argument("--perturbations", default="all", help="robustness study: comma-separated perturbation names "
                   f"or 'all' ({', '.join(p.name for p in perturb.PERTURBATIONS)}; default all)")
    p.add_argument("--max-test-frames", type=int, default=None, help="evaluate on the first test sequences up to "
                   "about this many frames (default: the whole test split)")
    add_training_and_view_options(p)
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples (default 2000)")
    p.add_argument("--report-only", action="store_true", help="compute nothing: write the outputs from the cells "
                   "already finished (e.g. of an interrupted study) and list the missing ones in the manifest "
                   "(default: compute the missing cells)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (default: bars on)")
    return p


def _int_list(text: str, option: str, allow_all: bool = False) -> list:
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        if allow_all and part == "all":
            out.append("all")
            continue
        try:
            v = int(part)
        except ValueError:
            raise ValueError(f"{option} must be comma-separated integers{' or all' if allow_all else ''}, "
                             f"got {part!r}") from None
        if v < (0 if option == "--seeds" else 1):
            raise ValueError(f"{option} values must be >= {0 if option == '--seeds' else 1}, got {v}")
        out.append(v)
    if not out:
        raise ValueError(f"{option} must name at least one value")
    return list(dict.fromkeys(out))


def _perturbations(text: str) -> list:
    if text.strip() == "all":
        return list(perturb.PERTURBATIONS)
    return [perturb.perturbation(n.strip()) for n in text.split(",") if n.strip()]


def main(argv=None) -> int:
    """Parse arguments, run the study's cells (resuming finished ones), write its outputs; the exit status."""
    t_start = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    parser = _parser()
    a = parser.parse_args(argv)
    try:
        names = parse_method_list(a.methods or studies.DEFAULT_METHODS[a.kind])
        workers = a.workers if a.workers is not None else max(1, min(2, os.cpu_count() or 1))
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        if not 1 <= a.threads <= 256:
            raise ValueError(f"--threads must be between 1 and 256, got {a.threads}")
        if a.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {a.seed}")
        if a.epochs is not None and not 1 <= a.epochs <= 100_000:
            raise ValueError(f"--epochs must be between 1 and 100000, got {a.epochs}")
        if a.patience is not None and not 0 <= a.patience <= 100_000:
            raise ValueError(f"--patience must be between 0 and 100000, got {a.patience}")
        if a.max_test_frames is not None and a.max_test_frames < 1:
            raise ValueError(f"--max-test-frames must be >= 1, got {a.max_test_frames}")
        if a.bootstrap < 100:
            raise ValueError(f"--bootstrap must be >= 100 resamples, got {a.bootstrap}")
        seeds = _int_list(a.seeds, "--seeds")
        sizes = _int_list(a.sizes or studies.DEFAULT_SIZES[a.quick], "--sizes", allow_all=True)
        cal = _int_list(a.calibration_frames or studies.DEFAULT_CALIBRATION[a.quick], "--calibration-frames")
        perts = _perturbations(a.perturbations)
        if a.data is not None and a.profile is not None:
            raise ValueError("--profile chooses the embedded dataset: give it or --data, not both")
    except ValueError as e:
        parser.error(str(e))
    out = Path(a.out) if a.out else Path("results") / f"study-{a.kind}{'-quick' if a.quick else ''}"
    if a.data and (out.resolve() == Path(a.data).resolve() or Path(a.data).resolve() in out.resolve().parents):
        parser.error(f"--out {out} lies inside --data {a.data}: results never go into the dataset folder")
    try:
        lock = _OutLock(out)            # a folder, writable, not in use by another run
    except ValueError as e:
        parser.error(str(e))
    try:
        return _run(a, parser, out, names, workers, seeds, sizes, cal, perts, t_start, started)
    finally:
        lock.release()


def _run(a, parser, out: Path, names: list, workers: int, seeds: list, sizes: list, cal: list, perts: list,
         t_start: float, started: str) -> int:
    """The study proper, with --out claimed: dataset, cells, outputs, manifest; returns the exit status."""
    progress = not a.no_progress
    timings = {"started": started}
    data, ds = open_dataset(a, parser, progress, timings, profile=a.profile)
    digest = dataset_hash(data)
    root, root_train = out / "cells", out / "train"
    base = studies.base_spec(a.kind, a)
    n_train = len(ds.split("train"))
    test = ds.split("test")
    label = f"{Path(data).resolve().name} ({len(test)} test seq.)"
    if a.kind == "robustness":
        phases = list(studies.plan_robustness(names, base, perts, root_train, digest, root))
    elif a.kind == "seeds":
        phases = [studies.plan_seeds(names, base, seeds, root_train, digest)]
    else:
        sizes = sorted({n_train if s == "all" else min(s, n_train) for s in sizes})
        phases = [studies.plan_data_size(names, base, sizes, cal, n_train, root_train, digest)]
    records, specs = [], []
    t0 = time.perf_counter()
    for phase in phases:
        if phase:
            records += run_cells(phase, data, digest, root, a.backend, workers,
                                 cell_threads(a.threads, workers, a.backend), progress,
                                 compute=not a.report_only)
            specs += phase
    timings["cells_s"] = time.perf_counter() - t0
    failed = [r for r in records if r["status"] == "failed"]
    missing = [r for r in records if r["status"] == "missing"]
    ok_specs = [s for s, r in zip(specs, records) if r["status"] in ("cached", "computed")]
    if missing:
        print(f"compare.study: --report-only: {len(missing)} of {len(records)} cells not finished; the outputs "
              "hold the finished ones", file=sys.stderr)
    for r in failed:
        print(f"compare.study: cell {r['key'][:16]} failed: {r['error']}", file=sys.stderr)
    results = _write_outputs(a.kind, ok_specs, digest, root, out, label, a, seeds)
    timings["total_s"] = time.perf_counter() - t_start
    args = dict(vars(a), methods=names, workers=workers)
    dataset = {"path": str(Path(data).resolve()), "sha256": digest, "label": label, "n_sequences": len(ds),
               "n_train": n_train, "test": [s.name for s in test], "n_test_frames": sum(len(s) for s in test)}
    cells = [{"key": r["key"], "status": r["status"], "seconds": r["seconds"], "error": r.get("error"),
              "spec": {k: v for k, v in s.items() if k != "runtime"}} for s, r in zip(specs, records)]
    manifest = build_manifest(args, dataset, {}, timings, {"cells": cells, "results": results}, 0,
                              prog="compare.study")
    write_manifest(out / "manifest.json", manifest)
    n_new = sum(r["status"] == "computed" for r in records)
    n_cached = sum(r["status"] == "cached" for r in records)
    print(f"compare.study {a.kind}: {len(records)} cells ({n_new} computed, {n_cached} cached, {len(failed)} "
          f"failed{f', {len(missing)} missing' if missing else ''}); wrote {out} in {timings['total_s']:.0f} s")
    return 1 if failed else 0


def _write_outputs(kind: str, specs: list, digest: str, root, out: Path, label: str, a, seeds: list) -> dict:
    """Aggregate the finished cells and write the study's CSV, tables and figures; returns the headline."""
    if kind == "robustness":
        rows = studies.robustness_rows(specs, digest, root, n_boot=a.bootstrap)
        study_outputs.write_rows(rows, out / "robustness.csv", ROBUSTNESS_COLUMNS)
        study_outputs.robustness_table(rows, out, label)
        study_outputs.robustness_figures(rows, out)
        head = studies.robustness_headline(rows)
        for h in head:
            sig = ("significant" if h["significant"] else "not significant") if np.isfinite(h["delta_lo"]) else \
                "untested"
            print(f"  {h['method']}: worst {h['perturbation']} {h['magnitude']} {h['unit']}: |Fc| MRE "
                  f"{h['delta_mre_fc']:+.2f} points (to {h['mre_fc']:.2f} %; {sig})")
        return {"worst_per_method": head}
    if kind == "seeds":
        res = studies.seed_summary(specs, digest, root, n_boot=a.bootstrap)
        study_outputs.write_rows(res["per_seed"], out / "seeds_per_seed.csv")
        study_outputs.write_rows(res["summary"], out / "seeds.csv")
        study_outputs.write_rows(res["ranking"], out / "ranking.csv")
        study_outputs.seeds_table(res["summary"], out, label, len(seeds), res["n_test_sequences"])
        study_outputs.ranking_table(res["ranking"], out)
        study_outputs.seeds_figure(res["summary"], res["per_seed"], out)
        print((out / "table_seeds.md").read_text())
        return {"order": res["order"], "significant_pairs": [[r["better"], r["worse"]] for r in res["ranking"]
                                                             if r["significant"]]}
    rows = studies.data_size_rows(specs, digest, root)
    crossing = studies.crossing_point(rows)
    study_outputs.write_rows(rows, out / "data_size.csv")
    study_outputs.data_size_table(rows, out, label)
    study_outputs.data_size_figure(rows, out, crossing)
    print(f"  crossing point: {crossing}")
    return {"crossing": crossing}


if __name__ == "__main__":
    sys.exit(main())
