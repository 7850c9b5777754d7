"""Running a study's cells: every unfinished cell (compare.cells) computed in a process pool (default), on Ray
(``backend="ray"``, a local instance unless one is running) or one after the other (``"serial"``), each into a
temporary folder renamed when complete, with a progress bar over cells."""
from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

from rigdata.json_values import json_values

from .cells import CELL_VERSION, cell_dir, cell_key, compute_cell, is_done

__all__ = ["BACKENDS", "run_cells", "cell_threads", "init_worker", "worker_context"]

BACKENDS = ("process", "ray", "serial")


def cell_threads(threads: int, workers: int, backend: str) -> int:
    """Torch threads of each cell when a study may use ``threads`` in all: shared by ``workers`` parallel cells
    (at least 1 each), all of them for the serial backend (one cell at a time).

    >>> cell_threads(2, 2, "process"), cell_threads(2, 1, "process"), cell_threads(4, 2, "ray"), cell_threads(2, 2, "serial")
    (1, 2, 2, 2)
    """
    return int(threads) if backend == "serial" else max(1, int(threads) // int(workers))


def _execute(job) -> dict:
    """Worker: compute one cell into a temporary folder and rename it to its final name; returns its record."""
    spec, data, digest, root, key = job
    final = cell_dir(root, key)
    tmp = Path(root) / f".tmp-{key[:16]}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    summary = compute_cell(spec, data, digest, tmp)
    (tmp / "cell.json").write_text(json.dumps(json_values({"key": key, "spec": spec, "dataset_sha256": digest,
                                                         "version": CELL_VERSION, **summary}), indent=1) + "\n")
    if final.exists():                          # a stale folder of an older key prefix clash or a redo
        shutil.rmtree(final)
    os.replace(tmp, final)
    return {"key": key, "status": "computed", "seconds": summary["seconds"]}


def worker_context():
    """The multiprocessing context of this package's worker processes: forkserver where the platform has it,
    else spawn (never fork: the parent holds torch's and OpenCV's threads)."""
    import multiprocessing as mp
    return mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")


def init_worker(threads: int) -> None:
    """A worker process's set-up: ``threads`` torch threads, one BLAS and one OpenCV thread, and an exit when the
    process that started it ends (killed, it cannot shut its pool down: its workers would train on, unseen)."""
    _exit_with_parent()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import torch
    torch.set_num_threads(max(1, int(threads)))
    try:
        import cv2
        cv2.setNumThreads(1)
    except ImportError:
        pass


def _exit_with_parent() -> None:
    """In a worker process: a daemon thread that ends the process (exit status 1) once its parent has exited."""
    import multiprocessing as mp
    import threading
    parent = mp.parent_process()
    if parent is None:                          # not a multiprocessing worker (the serial backend)
        return

    def watch():
        parent.join()                           # returns when the parent's sentinel closes: it has exited
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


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
            init_worker(threads)
            for job in todo:
                try:
                    done(job, _execute(job))
                except Exception as e:       # a failed cell is reported; the others still run
                    done(job, failed(job, e))
        elif todo and backend == "process":
            from concurrent.futures import ProcessPoolExecutor, as_completed
            with ProcessPoolExecutor(min(workers, len(todo)), mp_context=worker_context(), initializer=init_worker,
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
    init_worker(threads)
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
    sys.exit("compare.cell_runner is a library; run python -m compare.study")
