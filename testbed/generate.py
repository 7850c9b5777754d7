"""Generate a synthetic testbed dataset: ``python -m testbed.generate --out DIR --sequences N --frames T --seed S``.

Every sequence depends only on (seed, sequence index, rig, frames), so generation is deterministic,
parallel (multiprocessing by default, ``--backend ray`` for a Ray cluster, ``--backend serial``) and
resumable: rerunning the same command on the same folder skips finished sequence files, removes stale
temporary files and regenerates any corrupt file. Options that change the data (seed, frames, size, ...)
must match the existing ``meta.json``, otherwise the run is refused.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from . import storage
from .dataset import default_split
from .degrade import NoisyMask, RelativeDepth
from .render import Renderer
from .rig import DEFAULT_SIZE, FULL_SIZE, Rig, default_rig
from .simulate import SequenceFailed, simulate_sequence

__all__ = ["GENERATOR_VERSION", "generate_dataset", "make_sequence", "sequence_name", "main"]

from .version import GENERATOR_VERSION
_MAX_ATTEMPTS = 6
_SPLIT_KEY = 1 << 30          # seed-sequence key of the train/test split (sequence keys are (index, attempt))
_TEXTURE_KEY = (1 << 30) + 1  # seed-sequence key of the rig's wall texture (the same for all sequences)
_ROBOT_KEY = (1 << 30) + 2    # seed-sequence key of the manufactured (true) robot, drawn once per dataset
_renderers: dict = {}


def sequence_name(index: int) -> str:
    """File/sequence name of sequence index (e.g. 'seq_00007')."""
    return f"seq_{index:05d}"


def _renderer(rig: Rig, seed: int) -> Renderer:
    key = (json.dumps(rig.as_dict(), sort_keys=True), seed)
    if key not in _renderers:
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_TEXTURE_KEY,)))
        _renderers.clear()
        _renderers[key] = Renderer(rig.camera, rig.scene(), rig.robot["radius"], rng)
    return _renderers[key]


def true_robot(rig: Rig, seed: int) -> dict:
    """The dataset's manufactured robot (TendonRobot keyword arguments): the declared one within tolerance."""
    return rig.true_robot(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_ROBOT_KEY,))))


def make_sequence(rig: Rig, index: int, seed: int, n_frames: int, degraded: bool = True, robot=None):
    """Simulate and render sequence ``index``; returns (arrays dict, attrs dict), deterministic in the seed.

    The physics uses the dataset's true robot (:func:`true_robot`) unless ``robot`` (a TendonRobot) is given.
    A sequence whose physics cannot be solved is redrawn with the next attempt number (counted in
    attrs["attempt"] and attrs["failures"]).
    """
    robot = rig.tendon_robot(true_robot(rig, seed)) if robot is None else robot
    failures = []
    for attempt in range(_MAX_ATTEMPTS):
        ss = np.random.SeedSequence(seed, spawn_key=(index, attempt))
        phys_ss, render_ss, degrade_ss = ss.spawn(3)
        try:
            phys = simulate_sequence(rig, n_frames, np.random.default_rng(phys_ss), robot)
        except SequenceFailed as e:
            failures.append(str(e))
            continue
        break
    else:
        raise RuntimeError(f"sequence {index}: physics failed in {_MAX_ATTEMPTS} attempts: {failures[-1]}")
    arrays = dict(phys.arrays)
    renderer = _renderer(rig, seed)
    rng = np.random.default_rng(render_ss)
    H, W = rig.camera.height, rig.camera.width
    rgb = np.empty((n_frames, H, W, 3), np.uint8)
    depth = np.empty((n_frames, H, W), np.float32)
    mask = np.empty((n_frames, H, W), bool)
    for k in range(n_frames):
        rgb[k], depth[k], mask[k] = renderer.render(arrays["centreline"][k], rng)
    arrays.update(rgb=rgb, depth=depth, mask=mask)
    if degraded:
        drng = np.random.default_rng(degrade_ss)
        rel, noisy = RelativeDepth(drng, H, W), NoisyMask(drng, H, W)
        arrays["depth_relative"] = np.stack([rel(d) for d in depth]).astype(np.float16)
        arrays["mask_noisy"] = np.stack([noisy(m) for m in mask])
    attrs = {"name": sequence_name(index), "index": int(index), "seed": int(seed), "attempt": attempt,
             "failures": failures, "generator_version": GENERATOR_VERSION, "n_frames": int(n_frames),
             **{k: int(v) for k, v in phys.stats.items()}}
    return arrays, attrs


def _work(job):
    """Worker: generate one sequence and write it atomically; returns (index, frames, attrs)."""
    rig, index, seed, n_frames, degraded, out = job
    arrays, attrs = make_sequence(rig, index, seed, n_frames, degraded)
    storage.write_sequence(Path(out) / f"{sequence_name(index)}.h5", arrays, attrs)
    return index, n_frames, attrs


def _init_worker():
    import cv2
    cv2.setNumThreads(1)


def _config(rig: Rig, n_sequences: int, n_frames: int, seed: int, degraded: bool) -> dict:
    return json.loads(json.dumps({"rig": rig.as_dict(), "n_sequences": n_sequences, "n_frames": n_frames,
                                  "seed": seed, "degraded": degraded, "generator_version": GENERATOR_VERSION},
                                 sort_keys=True))


def _diff_keys(a, b, prefix=""):
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff_keys(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def _pending(out: Path, names: list[str]) -> list[int]:
    for tmp in out.glob(".*.tmp"):                 # interrupted writes
        tmp.unlink(missing_ok=True)
    todo = []
    for i, name in enumerate(names):
        path = out / f"{name}.h5"
        if path.exists():
            try:
                storage.open_sequence(path).close()
                continue
            except storage.DatasetError as e:
                print(f"testbed.generate: regenerating {path.name}: {e}", file=sys.stderr)
                path.unlink()
        todo.append(i)
    return todo


def _summary(out: Path, names: list[str]) -> dict:
    forces, contact, attempts, retries = [], [], 0, 0
    for n in names:
        with storage.open_sequence(out / f"{n}.h5") as f:
            forces.append(f["force"][...])
            contact.append(f["contact"][...])
            a = json.loads(f.attrs["attrs_json"])
            attempts += int(a.get("attempt", 0))
            retries += int(a.get("retries", 0))
    F = np.concatenate(forces)
    c = np.concatenate(contact)
    return {"frames": int(c.size), "contact_fraction": float(c.mean()),
            "force_min": F.min(axis=0).tolist(), "force_max": F.max(axis=0).tolist(),
            "force_norm_max": float(np.linalg.norm(F, axis=1).max()),
            "redrawn_sequences": attempts, "frame_retries": retries}


def _run_jobs(jobs, backend: str, workers: int, progress: bool, ray_address: str | None):
    from tqdm import tqdm

    def bar():
        return tqdm(total=sum(j[3] for j in jobs), unit="frame", desc="testbed", disable=not progress,
                    dynamic_ncols=True)

    if backend == "serial" or (backend == "multiprocessing" and workers == 1):
        with bar() as b:
            for job in jobs:
                b.update(_work(job)[1])
    elif backend == "multiprocessing":
        with _pool(jobs[0][0], workers) as pool, bar() as b:     # fork before tqdm starts its thread
            for _, n, _ in pool.imap_unordered(_work, jobs, chunksize=1):
                b.update(n)
    elif backend == "ray":
        with bar() as b:
            _run_ray(jobs, workers, b, ray_address)
    else:
        raise ValueError(f"backend must be 'multiprocessing', 'ray' or 'serial', got {backend!r}")


def _warm(rig: Rig) -> None:
    """Build (and cache in this process) the CasADi rod problems of a free and a contact solve."""
    from .simulate import _contact_solver
    robot = rig.tendon_robot()
    tau = np.zeros(robot.n_tendons)
    tau[0] = 0.8 * rig.actuation.tension_max
    _contact_solver()(robot, tau, rig.plane_point, rig.plane_normal, rig.friction)


def _pool(rig: Rig, workers: int):
    """A process pool. Where fork is safe (Linux, no torch/ray threads in this process) the CasADi rod
    problem is built here first and inherited by the workers; otherwise forkserver/spawn workers build it."""
    import multiprocessing as mp
    methods = mp.get_all_start_methods()
    risky = any(m in sys.modules for m in ("torch", "ray"))
    if "fork" in methods and not risky:
        _warm(rig)
        return mp.get_context("fork").Pool(workers, initializer=_init_worker)
    ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
    return ctx.Pool(workers, initializer=_init_worker)


def _run_ray(jobs, workers: int, bar, ray_address: str | None) -> None:
    """Fan the sequences out as Ray tasks; the driver writes the files (no shared file system needed)."""
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs the ray package (pip install 'softforce[ray]')") from None
    started = False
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
            storage.write_sequence(Path(job[5]) / f"{sequence_name(job[1])}.h5", arrays, attrs)
            bar.update(job[3])
    finally:
        if started:
            ray.shutdown()


def _ray_task(job):
    _init_worker()
    rig, index, seed, n_frames, degraded = job
    return make_sequence(rig, index, seed, n_frames, degraded)


def generate_dataset(out, n_sequences: int = 50, n_frames: int = 35, seed: int = 0, rig: Rig | None = None,
                     width: int | None = None, height: int | None = None, degraded: bool = True,
                     workers: int | None = None, backend: str = "multiprocessing", progress: bool = True,
                     ray_address: str | None = None, stop_after: int | None = None) -> Path:
    """Generate (or resume) a dataset of n_sequences x n_frames frames at 5 Hz into folder out; returns out.

    ``width``/``height`` (pixels) re-size the rig's camera (same field of view); ``stop_after`` stops after
    that many newly written sequences (for tests of interrupted runs).

    Example
    -------
    >>> path = generate_dataset("/tmp/tb", n_sequences=2, n_frames=5, seed=1, progress=False)  # doctest: +SKIP
    """
    for name, v, lo in (("n_sequences", n_sequences, 1), ("n_frames", n_frames, 1)):
        if isinstance(v, bool) or int(v) != v or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    n_sequences, n_frames, seed = int(n_sequences), int(n_frames), int(seed)
    rig = rig or default_rig()
    if width is not None or height is not None:
        rig = rig.with_size(int(width or rig.camera.width), int(height or rig.camera.height))
    workers = max(1, min(os.cpu_count() or 1, 2) if workers is None else int(workers))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = _config(rig, n_sequences, n_frames, seed, degraded)
    meta_path = out / "meta.json"
    if meta_path.exists():
        old = storage.read_json(meta_path)
        if old.get("config") != config:
            diff = _diff_keys(old.get("config", {}), config)
            raise ValueError(f"{out} holds a dataset generated with other parameters (differs in {diff[:6]}); "
                             "use another --out folder or delete it")
    names = [sequence_name(i) for i in range(n_sequences)]
    split = default_split(names, np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_SPLIT_KEY,))))
    meta = {"format": storage.FORMAT, "generator_version": GENERATOR_VERSION, "config": config,
            "robot": rig.robot, "true_robot": true_robot(rig, seed), "tip_cap": "round", "plane": rig.plane(), "camera": rig.camera.as_dict(),
            "pwm_max": rig.actuation.pwm_max, "actuation": rig.actuation.as_dict(),
            "trajectory": rig.trajectory.as_dict(), "fps": rig.fps, "seed": seed, "n_sequences": n_sequences,
            "n_frames": n_frames, "width": rig.camera.width, "height": rig.camera.height,
            "plate": {"half_size": rig.plate_half, "thickness": rig.plate_thickness},
            "centreline_samples": "41, uniform in reference arc length from 0 to length inclusive",
            "names": names, "split": split, "complete": False}
    if not meta_path.exists():
        storage.write_json(meta_path, meta)
    todo = _pending(out, names)
    if stop_after is not None:
        todo = todo[: int(stop_after)]
    jobs = [(rig, i, seed, n_frames, degraded, str(out)) for i in todo]
    t0 = time.perf_counter()
    if jobs:
        _run_jobs(jobs, backend, workers, progress, ray_address)
    if stop_after is None or not _pending(out, names):
        meta["complete"] = True
        meta["summary"] = _summary(out, names)
        meta["summary"]["last_run_seconds"] = time.perf_counter() - t0
        storage.write_json(meta_path, meta)
    return out


def _size(text: str) -> tuple[int, int]:
    if text == "full":
        return FULL_SIZE
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT or 'full', got {text!r}") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"size must be at least 8x8 pixels, got {text!r}")
    return w, h


def main(argv=None) -> int:
    """Command line entry point; returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m testbed.generate", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="dataset folder (created; resumed if it exists)")
    p.add_argument("--sequences", type=int, default=50, help="number of sequences (default 50)")
    p.add_argument("--frames", type=int, default=35, help="frames per sequence at 5 Hz (default 35)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--size", type=_size, default=DEFAULT_SIZE,
                   help=f"image size WIDTHxHEIGHT or 'full' ({FULL_SIZE[0]}x{FULL_SIZE[1]}); default "
                        f"{DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]}")
    p.add_argument("--workers", type=int, default=None, help="parallel workers (default: min(2, CPUs))")
    p.add_argument("--backend", choices=("multiprocessing", "ray", "serial"), default="multiprocessing")
    p.add_argument("--ray-address", default=None, help="address of a running Ray cluster (backend ray)")
    p.add_argument("--no-degraded", action="store_true", help="skip depth_relative and mask_noisy")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        out = generate_dataset(a.out, a.sequences, a.frames, a.seed, width=a.size[0], height=a.size[1],
                               degraded=not a.no_degraded, workers=a.workers, backend=a.backend,
                               progress=not a.quiet, ray_address=a.ray_address)
    except ValueError as e:
        p.error(str(e))
    s = storage.read_json(out / "meta.json")["summary"]
    print(f"{out}: {a.sequences} sequences x {a.frames} frames, contact {100 * s['contact_fraction']:.0f} %, "
          f"|F| max {s['force_norm_max']:.2f} N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
