"""Study cells: one harness run (compare.harness.run_comparison) on one variant of a dataset, cached on disk.

A cell is a JSON-serialisable ``spec`` {study, methods, seed, perturbation, magnitude, n_train,
calibration_frames, quick, epochs, segmentation, depth, ...}; its key is the SHA-256 of the spec, the
dataset's hash and :data:`CELL_VERSION` (``spec["runtime"]`` — checkpoint paths, the training folder — is
left out of the key: it says where things are, not what is computed). A finished cell is the folder
``ROOT/<key[:16]>/`` holding ``cell.json`` (spec, key, timings, calibration summary), ``predictions.csv`` and
``metrics.csv``; it is written under a temporary name and renamed when complete, so an interrupted cell
leaves only a ``.tmp-*`` folder, removed and redone on the next run.

Cells are independent: :func:`run_cells` runs the unfinished ones in a process pool (default), on Ray
(``backend="ray"``, a local instance unless one is running) or one after the other (``"serial"``), with a
progress bar over cells. Cells that only change the **test** inputs (``spec["input"]``: depth noise, an
image shift) reuse the rig and error-model calibration of their unperturbed cell
(``runtime["calibration_from"]``), which saved it (``spec["share_calibration"]``) with its SHA-256 in
cell.json: the training split they calibrate on is the same, so the calibration is too. Within one worker
process, cells whose reconstruction inputs are identical (same camera, rod length and radius, tip cap,
plate, views, test inputs and training subset: e.g. cells that only change the declared modulus, tendon
offset or PWM gain) share the views (segmentation, aligned depth) and the test split's reconstructions; other
calibrations are never shared.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
import zlib
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .manifest import _jsonable

__all__ = ["CELL_VERSION", "cell_key", "cell_dir", "is_done", "run_cells", "compute_cell", "load_cell",
           "BACKENDS"]

CELL_VERSION = 1          # bump when a change of the code changes what a cell computes
BACKENDS = ("process", "ray", "serial")
_SHARED: "OrderedDict[str, object]" = OrderedDict()    # per worker process: share key -> RunCache parts
_SHARED_MAX = 2
#: what a network cell's cell.json keeps of its training (compare/methods/networks.py records them)
TRAINING_RECORDS = ("epochs_trained", "best_epoch", "stopped_early", "pretrain_epochs_trained", "pretrain_best_epoch",
                    "training_epoch_seconds", "seconds_this_run", "reused_finished_checkpoint")


def _digest(obj) -> str:
    """SHA-256 hex of obj as canonical JSON (manifest._jsonable's conversion, sorted keys)."""
    return hashlib.sha256(json.dumps(_jsonable(obj), sort_keys=True).encode()).hexdigest()


def cell_key(spec: dict, dataset_digest: str) -> str:
    """SHA-256 hex key of a cell: its spec (without "runtime"), the dataset's hash and CELL_VERSION."""
    body = {k: v for k, v in spec.items() if k != "runtime"}
    return _digest({"spec": body, "dataset": dataset_digest, "version": CELL_VERSION})


def cell_dir(root, key: str) -> Path:
    """The folder of the cell with this key under the study's cell root."""
    return Path(root) / key[:16]


def is_done(root, key: str) -> bool:
    """True when the cell's folder is complete (its cell.json names this key)."""
    f = cell_dir(root, key) / "cell.json"
    if not f.is_file():
        return False
    try:
        return json.loads(f.read_text()).get("key") == key
    except (OSError, ValueError):
        return False


def load_cell(root, key: str) -> tuple:
    """(Predictions, cell.json dict) of a finished cell."""
    from .metrics import Predictions
    d = cell_dir(root, key)
    return Predictions.read_csv(d / "predictions.csv"), json.loads((d / "cell.json").read_text())


# --- what one cell computes -------------------------------------------------------------------------------
class _Split:
    """A dataset as the harness reads it: ``meta`` and ``split(which)`` over given train/test sequences."""

    def __init__(self, meta: dict, train: list, test: list):
        self.meta, self._parts = meta, {"train": list(train), "test": list(test)}

    def split(self, which: str) -> list:
        return list(self._parts[which])


def _input_sequence_class():
    from testbed.dataset import Sequence

    class InputPerturbed(Sequence):
        """A test sequence whose arrays pass through an input perturbation (e.g. every image shifted)."""

        def __init__(self, base, apply, magnitude, seed: int):
            super().__init__(base.name, len(base), base.keys(), getattr(base, "attrs", {}))
            self.base, self.apply, self.magnitude = base, apply, magnitude
            self.rng_seed = seed
            self._full: dict = {}

        def _load(self, key, frames=slice(None)):
            if key not in self._full:
                rng = np.random.default_rng([self.rng_seed, zlib.crc32(f"{self.name}/{key}".encode())])
                self._full[key] = self.apply(np.asarray(self.base[key]), self.magnitude, key, rng)
            return self._full[key][frames]

    return InputPerturbed


def _noisy_views_class():
    from .views import Views

    class NoisyDepthViews(Views):
        """Views whose test sequences' depth (after alignment, m) passes through the depth perturbation."""

        def __init__(self, spec, meta, train, *, apply, magnitude, targets, noise_seed: int, **kw):
            super().__init__(spec, meta, train, **kw)
            self.apply, self.magnitude, self.targets, self.noise_seed = apply, magnitude, set(targets), noise_seed
            self._noisy: dict = {}

        def arrays(self, seq):
            masks, depths = super().arrays(seq)
            name = getattr(seq, "name", None)
            if name not in self.targets:
                return masks, depths
            if name not in self._noisy:
                rng = np.random.default_rng([self.noise_seed, zlib.crc32(str(name).encode())])
                self._noisy[name] = self.apply(depths, self.magnitude, "depth", rng)
            return masks, self._noisy[name]

    return NoisyDepthViews


def _share_key(spec: dict, meta: dict, digest: str) -> str:
    """What the views and the test reconstructions depend on (never the robot's stiffness or the map)."""
    cam = meta["camera"]
    robot = meta["robot"]
    return _digest({"dataset": digest, "K": cam["K"], "R": cam["R_CB"], "t": cam["t_CB"],
                    "radius": robot["radius"], "length": robot["length"], "tip_cap": meta.get("tip_cap", "flat"),
                    "plane": meta.get("plane"), "views": [spec["segmentation"], spec["depth"]],
                    "input": [spec["perturbation"], spec["magnitude"]] if spec.get("input") else None,
                    "n_train": spec.get("n_train"), "seed": spec["seed"], "quick": spec["quick"]})


def _run_cache(share: str):
    from .method import RunCache
    if share not in _SHARED:
        _SHARED[share] = RunCache()
        while len(_SHARED) > _SHARED_MAX:
            _SHARED.popitem(last=False)
    _SHARED.move_to_end(share)
    base = _SHARED[share]
    return RunCache(views=base.views, reconstruction=base.reconstruction)


def train_subset(train: list, n: int | None, seed: int) -> list:
    """The first n of a seeded permutation of the training sequences (nested in n; None: all), in split order."""
    if n is None or n >= len(train):
        return list(train)
    if n < 1:
        raise ValueError(f"n_train must be >= 1, got {n}")
    pick = np.sort(np.random.default_rng([seed, 7919]).permutation(len(train))[:n])
    return [train[i] for i in pick]


def _summary(records: dict) -> dict:
    cal = {}
    for label, r in (records.get("calibration") or {}).items():
        cal[label] = {k: r.get(k) for k in ("youngs_modulus_Pa", "tendon_offset_m", "gain", "exponent",
                                             "converged", "frames_used", "seconds")}
    infl = {m: {k: (r.get("error_model") or {}).get(k) for k in ("inflation", "prior_inflation",
                                                                 "check_coverage_2sigma")}
            for m, r in records.items() if isinstance(r, dict) and "error_model" in r}
    train = {m: {k: r[k] for k in TRAINING_RECORDS if k in r}
             for m, r in records.items() if isinstance(r, dict) and "epochs_trained" in r}
    return {"calibration": cal, "error_model": infl, "training": train}


def compute_cell(spec: dict, data: str, digest: str, out: Path) -> dict:
    """Run one cell's methods on its dataset variant into folder ``out`` (predictions.csv, metrics.csv);
    returns the cell's summary (timings, calibration, runtime rows)."""
    import testbed
    from . import perturb
    from .harness import run_comparison
    from .method import RunConfig
    from .metrics import write_metrics_csv
    from .registry import method_class
    from .views import ViewSpec

    t0 = time.perf_counter()
    ds = testbed.load_dataset(data, validate=False)          # the study validated it once
    meta = perturb.apply_declared(ds.meta, spec["perturbation"], spec["magnitude"])
    train = train_subset(ds.split("train"), spec.get("n_train"), spec["seed"])
    test = list(ds.split("test"))
    if spec.get("max_test_frames"):
        test = _cap_frames(test, int(spec["max_test_frames"]))
    runtime = spec.get("runtime", {})
    spec_views = ViewSpec(spec["segmentation"], spec["depth"])
    config = RunConfig(quick=spec["quick"], seed=spec["seed"], checkpoints=dict(runtime.get("checkpoints", {})),
                       progress=False, workdir=Path(runtime.get("workdir", out / "work")), epochs=spec.get("epochs"),
                       patience=spec.get("patience"), views=spec_views, calibration_frames=spec.get("calibration_frames"))
    config.cache = _run_cache(_share_key(spec, meta, digest))
    if spec.get("input"):
        p = perturb.perturbation(spec["perturbation"])
        if p.name == "depth_noise":
            cls = _noisy_views_class()
            for name in spec["methods"]:
                vs = method_class(name).views or spec_views
                if vs not in config.cache.views or not isinstance(config.cache.views[vs], cls):
                    config.cache.views[vs] = cls(vs, meta, train, apply=p.apply, magnitude=spec["magnitude"],
                                                 targets=[s.name for s in test], noise_seed=spec["seed"],
                                                 seed=spec["seed"])
        else:
            wrap = _input_sequence_class()
            test = [wrap(s, p.apply, spec["magnitude"], spec["seed"]) for s in test]
    if runtime.get("calibration_from"):
        _load_calibration(config.cache, runtime["calibration_from"])
    result = run_comparison(_Split(meta, train, test), list(spec["methods"]), config, progress=False)
    out.mkdir(parents=True, exist_ok=True)
    calibration_sha = _save_calibration(config.cache, out) if spec.get("share_calibration") else None
    result.predictions.write_csv(out / "predictions.csv")
    write_metrics_csv(result.predictions.metrics() if result.predictions.rows else [], out / "metrics.csv")
    rows = [dict(r, info={seq: {k: v for k, v in i.items() if k != "messages"} | {
        "messages": dict(list((i.get("messages") or {}).items())[:3])} for seq, i in r["info"].items()})
        for r in result.runtime]
    return {"seconds": time.perf_counter() - t0, "skipped": result.skipped, "runtime": rows,
            "calibration_sha256": calibration_sha, "calibration_from": runtime.get("calibration_from"),
            "n_train": len(train), "n_test_frames": sum(len(s) for s in test), **_summary(config.records)}


CALIBRATION_FILE = "calibration.pkl"


def _save_calibration(cache, out: Path) -> str:
    """Write the run's rig and rod-model calibrations (RunCache.calibration, .model_calibration) to
    out/calibration.pkl -> its SHA-256 (kept in cell.json and checked before the file is read)."""
    import pickle
    data = pickle.dumps({"calibration": cache.calibration, "model_calibration": cache.model_calibration})
    (out / CALIBRATION_FILE).write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def _load_calibration(cache, cell_folder) -> None:
    """Put the calibrations a finished cell saved into ``cache``: only this study's own file, whose SHA-256
    matches the one its cell.json recorded (ValueError otherwise)."""
    import pickle
    folder = Path(cell_folder)
    want = json.loads((folder / "cell.json").read_text()).get("calibration_sha256")
    data = (folder / CALIBRATION_FILE).read_bytes()
    if not want or hashlib.sha256(data).hexdigest() != want:
        raise ValueError(f"{folder / CALIBRATION_FILE}: SHA-256 does not match its cell.json; delete the cell "
                         "folder to recompute it")
    saved = pickle.loads(data)           # noqa: S301 - written by this study, digest checked above
    cache.calibration.update(saved["calibration"])
    cache.model_calibration.update(saved["model_calibration"])


def _cap_frames(test: list, n: int) -> list:
    """Whole test sequences in split order until about n frames (at least one sequence)."""
    out, total = [], 0
    for s in test:
        if out and total + len(s) > n:
            break
        out.append(s)
        total += len(s)
    return out


def _execute(job) -> dict:
    """Worker: compute one cell into a temporary folder and rename it to its final name; returns its record."""
    spec, data, digest, root, key = job
    final = cell_dir(root, key)
    tmp = Path(root) / f".tmp-{key[:16]}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    summary = compute_cell(spec, data, digest, tmp)
    (tmp / "cell.json").write_text(json.dumps(_jsonable({"key": key, "spec": spec, "dataset_sha256": digest,
                                                         "version": CELL_VERSION, **summary}), indent=1) + "\n")
    if final.exists():                          # a stale folder of an older key prefix clash or a redo
        shutil.rmtree(final)
    os.replace(tmp, final)
    return {"key": key, "status": "computed", "seconds": summary["seconds"]}


def _init_worker(threads: int) -> None:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import torch
    torch.set_num_threads(max(1, int(threads)))
    try:
        import cv2
        cv2.setNumThreads(1)
    except ImportError:
        pass


def _label(spec: dict) -> str:
    parts = [spec["study"], "+".join(spec["methods"])]
    for k in ("perturbation", "magnitude", "seed", "n_train", "calibration_frames"):
        v = spec.get(k)
        if v is not None and not (k == "perturbation" and v == "baseline"):
            parts.append(f"{k}={v if k != 'calibration_frames' else sum(v.values()) - v['check']}")
    return " ".join(map(str, parts))


def run_cells(specs: list, data, digest: str, root, backend: str = "process", workers: int = 2,
              threads: int = 1, progress: bool = True, compute: bool = True) -> list:
    """Compute every unfinished cell of ``specs`` (finished ones are skipped: resume) -> one record per spec
    in order: {key, status "cached" | "computed" | "failed" | "missing" (compute=False), seconds, error?}."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    from tqdm.auto import tqdm
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(".tmp-*"):           # half-written cells of an interrupted run: redone
        shutil.rmtree(stale, ignore_errors=True)
    keys = [cell_key(s, digest) for s in specs]
    records = {k: {"key": k, "status": "cached", "seconds": 0.0} for k in keys if is_done(root, k)}
    todo, seen = [], set()
    for s, k in zip(specs, keys):
        if k not in records and k not in seen:
            seen.add(k)
            todo.append((s, str(data), digest, str(root), k))
    if not compute:
        for job in todo:
            records[job[4]] = {"key": job[4], "status": "missing", "seconds": 0.0, "error": "not computed"}
        todo = []
    bar = tqdm(total=len(todo), desc=f"{specs[0]['study'] if specs else 'study'}: cells", unit="cell",
               disable=not progress or not todo, dynamic_ncols=True)
    if progress and len(records):
        print(f"compare.study: {len(records)} of {len(set(keys))} cells already finished (cached)", flush=True)

    def done(job, rec):
        records[job[4]] = rec
        bar.update(1)
        if progress:
            what = f"{rec['seconds']:.0f} s" if rec["status"] == "computed" else f"FAILED: {rec['error']}"
            tqdm.write(f"cell {_label(job[0])}: {what}")

    def failed(job, e):
        return {"key": job[4], "status": "failed", "seconds": 0.0, "error": f"{type(e).__name__}: {e}"}

    try:
        if todo and (backend == "serial" or workers == 1):
            _init_worker(threads)
            for job in todo:
                try:
                    done(job, _execute(job))
                except Exception as e:       # a failed cell is reported; the others still run
                    done(job, failed(job, e))
        elif todo and backend == "process":
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed
            ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
            with ProcessPoolExecutor(min(workers, len(todo)), mp_context=ctx, initializer=_init_worker,
                                     initargs=(threads,)) as ex:
                futures = {ex.submit(_execute, job): job for job in todo}
                for f in as_completed(futures):
                    job = futures[f]
                    try:
                        done(job, f.result())
                    except Exception as e:
                        done(job, failed(job, e))
        elif todo:
            _run_ray(todo, workers, threads, done, failed)
    finally:
        bar.close()
    return [records[k] for k in keys]


def _ray_execute(job, threads):
    _init_worker(threads)
    return _execute(job)


def _run_ray(todo: list, workers: int, threads: int, done, failed) -> None:
    """The cells as Ray tasks (one CPU each) on a local instance started here, or the running one."""
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs the ray package (pip install 'softforce[ray]')") from None
    started = False
    if not ray.is_initialized():
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_ray_execute)
        pending = {remote.remote(job, threads): job for job in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ready[0])
            try:
                done(job, ray.get(ready[0]))
            except Exception as e:
                done(job, failed(job, e))
    finally:
        if started:
            ray.shutdown()


if __name__ == "__main__":      # pragma: no cover
    sys.exit("compare.cells is a library; run python -m compare.study")
