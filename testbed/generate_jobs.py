"""Running the generator's sequences: in this process, in a local process pool (the CasADi rod problem built
once and inherited where fork is safe) or as Ray tasks; each sequence file written atomically, its SHA-256
returned."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from rigdata import storage

from .rig import Rig
from .sequence_gen import make_sequence, sequence_name

__all__ = ["BACKENDS", "run_jobs"]

#: how sequences run: a local process pool, Ray tasks, or one after the other in this process
BACKENDS = ("process", "ray", "serial")


def _work(job):
    """Worker: generate one sequence and write it atomically; returns (index, frames, SHA-256 of the file)."""
    rig, index, seed, n_frames, degraded, out = job
    arrays, attrs = make_sequence(rig, index, seed, n_frames, degraded)
    path = Path(out) / f"{sequence_name(index)}.h5"
    storage.write_sequence(path, arrays, attrs)
    return index, n_frames, storage.file_sha256(path)


def _init_worker():
    import cv2
    cv2.setNumThreads(1)


def run_jobs(jobs, backend: str, workers: int, progress: bool, ray_address: str | None) -> dict:
    """Generate and write every job (rig, index, seed, n_frames, degraded, out folder) with ``backend``;
    returns {sequence name: SHA-256 of its file}."""
    from tqdm import tqdm

    def bar():
        return tqdm(total=sum(j[3] for j in jobs), unit="frame", desc="testbed", disable=not progress,
                    dynamic_ncols=True)

    checksums = {}
    if backend == "serial" or (backend == "process" and workers == 1):
        with bar() as b:
            for job in jobs:
                index, n, digest = _work(job)
                checksums[sequence_name(index)] = digest
                b.update(n)
    elif backend == "process":
        with _pool(jobs[0][0], workers) as pool, bar() as b:     # fork before tqdm starts its thread
            for index, n, digest in pool.imap_unordered(_work, jobs, chunksize=1):
                checksums[sequence_name(index)] = digest
                b.update(n)
    elif backend == "ray":
        with bar() as b:
            checksums.update(_run_ray(jobs, workers, b, ray_address))
    else:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    return checksums


def _warm(rig: Rig) -> None:
    """Build (and cache in this process) the CasADi rod problems of a free and a contact solve."""
    from cosserat import solve_plane_contact
    robot = rig.tendon_robot()
    tau = np.zeros(robot.n_tendons)
    tau[0] = 0.8 * rig.actuation.tension_max
    solve_plane_contact(robot, tau, rig.plane_point, rig.plane_normal, rig.friction)


def _pool(rig: Rig, workers: int):
    """A process pool. Where fork is safe (Linux, no torch/ray threads in this process) the CasADi rod
    problem is built here first and inherited by the workers; otherwise forkserver/spawn workers build it."""
    import multiprocessing as mp
    methods = mp.get_all_start_methods()
    risky = any(m in sys.modules for m in ("torch", "ray"))
    if "fork" in methods and not risky:
        _warm(rig)
        # OpenCV's worker threads must not exist while forking: a child inherits the thread pool's state without
        # its threads, and resizing that pool (the initializer's setNumThreads) then waits forever on them
        import cv2
        n_threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            return mp.get_context("fork").Pool(workers, initializer=_init_worker)
        finally:
            cv2.setNumThreads(n_threads)
    ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
    return ctx.Pool(workers, initializer=_init_worker)


def _run_ray(jobs, workers: int, bar, ray_address: str | None) -> dict:
    """Fan the sequences out as Ray tasks; the driver writes the files (no shared file system needed)."""
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs the ray package (pip install 'softforce[ray]')") from None
    started, checksums = False, {}
    if not ray.is_initialized():
        if ray_address:
            ray.init(address=ray_address, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_ray_task)
        pending = {remote.remote(j[:5]): j for j in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(done[0])
            arrays, attrs = ray.get(done[0])
            path = Path(job[5]) / f"{sequence_name(job[1])}.h5"
            storage.write_sequence(path, arrays, attrs)
            checksums[sequence_name(job[1])] = storage.file_sha256(path)
            bar.update(job[3])
    finally:
        if started:
            ray.shutdown()
    return checksums


def _ray_task(job):
    _init_worker()
    rig, index, seed, n_frames, degraded = job
    return make_sequence(rig, index, seed, n_frames, degraded)
