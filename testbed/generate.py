"""Generate a synthetic testbed dataset: ``python -m testbed.generate --out DIR --sequences N --frames T --seed S``.

Every sequence depends only on (seed, sequence index, rig, frames), so generation is deterministic,
parallel (multiprocessing by default, ``--backend ray`` for a Ray cluster, ``--backend serial``) and
resumable: rerunning the command on the same folder (``--out DIR`` alone is enough: the arguments are
stored in its meta.json) skips finished sequence files whose checksum verifies, removes stale temporary
files and regenerates any corrupt file. Options that change the data (seed, frames, size, ...) must match
the existing ``meta.json``, otherwise the run is refused.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from rigdata import storage
from rigdata.dataset import default_split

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
    """Worker: generate one sequence and write it atomically; returns (index, frames, SHA-256 of the file)."""
    rig, index, seed, n_frames, degraded, out = job
    arrays, attrs = make_sequence(rig, index, seed, n_frames, degraded)
    path = Path(out) / f"{sequence_name(index)}.h5"
    storage.write_sequence(path, arrays, attrs)
    return index, n_frames, storage.file_sha256(path)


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


def _pending(out: Path, names: list[str], checksums: dict, n_frames: int, size: tuple[int, int]) -> list[int]:
    """Indices of the sequences still to write; every existing file is verified, a failing one removed.

    A file whose SHA-256 is recorded in ``checksums`` must match it; one without (written by an interrupted
    run) is read in full (every array's Fletcher-32 checksum) and its shapes checked, then its SHA-256 is
    recorded. ``checksums`` is updated in place.
    """
    for tmp in out.glob(".*.tmp"):                 # interrupted writes
        tmp.unlink(missing_ok=True)
    todo = []
    for i, name in enumerate(names):
        path = out / f"{name}.h5"
        if path.exists():
            try:
                digest = storage.file_sha256(path)
                if checksums.get(name) not in (None, digest):
                    raise storage.DatasetError(f"{path}: SHA-256 differs from the one recorded in meta.json "
                                               "(the file changed or is damaged)")
                if name not in checksums:
                    storage.verify_sequence(path, n_frames, size)
                checksums[name] = digest
                continue
            except (storage.DatasetError, OSError) as e:
                print(f"testbed.generate: regenerating {path.name}: {e}", file=sys.stderr)
                checksums.pop(name, None)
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

    checksums = {}
    if backend == "serial" or (backend == "multiprocessing" and workers == 1):
        with bar() as b:
            for job in jobs:
                index, n, digest = _work(job)
                checksums[sequence_name(index)] = digest
                b.update(n)
    elif backend == "multiprocessing":
        with _pool(jobs[0][0], workers) as pool, bar() as b:     # fork before tqdm starts its thread
            for index, n, digest in pool.imap_unordered(_work, jobs, chunksize=1):
                checksums[sequence_name(index)] = digest
                b.update(n)
    elif backend == "ray":
        with bar() as b:
            checksums.update(_run_ray(jobs, workers, b, ray_address))
    else:
        raise ValueError(f"backend must be 'multiprocessing', 'ray' or 'serial', got {backend!r}")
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
        return mp.get_context("fork").Pool(workers, initializer=_init_worker)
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


MAX_SIDE = 8192              # pixels per image side
MAX_WORKERS = 256
MAX_SEQUENCES = 1_000_000
MAX_FRAMES = 100_000


def sequence_bytes(width: int, height: int, n_frames: int) -> int:
    """Estimated peak memory (bytes) of one worker generating one sequence at width x height.

    Measured: the renderer's working set is ~400 B per pixel; the frames of a sequence (rgb, depth, mask, their
    degraded copies) ~12 B per pixel and frame, held twice while the file is written.
    """
    return int(width * height * (400 + 24 * n_frames))


def _physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


def _integer(name: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ValueError(f"{name} must be an integer from {lo} to {hi}, got {v!r}")
    return int(v)


def _check_size(width: int, height: int, n_frames: int, workers: int) -> None:
    for name, v in (("width", width), ("height", height)):
        _integer(name, v, 8, MAX_SIDE)
    need = sequence_bytes(width, height, n_frames)
    have = _physical_memory()
    if have is not None and need * workers > 0.8 * have:
        raise ValueError(f"{width}x{height} pixels with {n_frames} frames per sequence needs about "
                         f"{need / 1e9:.1f} GB per worker ({workers} worker(s)); this machine has "
                         f"{have / 1e9:.1f} GB: use a smaller size, fewer frames or fewer workers")


def generate_dataset(out, n_sequences: int = 50, n_frames: int = 35, seed: int = 0, rig: Rig | None = None,
                     width: int | None = None, height: int | None = None, degraded: bool = True,
                     workers: int | None = None, backend: str = "multiprocessing", progress: bool = True,
                     ray_address: str | None = None, stop_after: int | None = None) -> Path:
    """Generate (or resume) a dataset of n_sequences x n_frames frames at 5 Hz into folder out; returns out.

    ``width``/``height`` (pixels, 8 … 8192) re-size the rig's camera (same field of view); ``stop_after`` stops
    after that many newly written sequences (for tests of interrupted runs). Sizes whose estimated memory
    (:func:`sequence_bytes` per worker) exceeds 80 % of the machine's are refused. ``out`` must be new, empty or
    a dataset folder of this generator: the generation arguments are stored in its ``meta.json`` (so that
    ``python -m testbed.generate --out DIR`` alone resumes), and on resume every existing sequence file is
    verified (its recorded SHA-256, or a full read of every checksummed array) and regenerated if it fails.

    Example
    -------
    >>> path = generate_dataset("/tmp/tb", n_sequences=2, n_frames=5, seed=1, progress=False)  # doctest: +SKIP
    """
    n_sequences = _integer("n_sequences", n_sequences, 1, MAX_SEQUENCES)
    n_frames = _integer("n_frames", n_frames, 1, MAX_FRAMES)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    if not isinstance(degraded, (bool, np.bool_)):
        raise ValueError(f"degraded must be True or False, got {degraded!r}")
    if backend not in ("multiprocessing", "ray", "serial"):
        raise ValueError(f"backend must be 'multiprocessing', 'ray' or 'serial', got {backend!r}")
    if stop_after is not None:
        stop_after = _integer("stop_after", stop_after, 0, MAX_SEQUENCES)
    workers = max(1, min(os.cpu_count() or 1, 2)) if workers is None else _integer("workers", workers, 1,
                                                                                     MAX_WORKERS)
    rig = rig or default_rig()
    if not isinstance(rig, Rig):
        raise ValueError(f"rig must be a testbed Rig, got {type(rig).__name__}")
    if width is not None or height is not None:
        w = rig.camera.width if width is None else _integer("width", width, 8, MAX_SIDE)
        h = rig.camera.height if height is None else _integer("height", height, 8, MAX_SIDE)
        rig = rig.with_size(w, h)
    size = (rig.camera.width, rig.camera.height)
    _check_size(*size, n_frames, 1 if backend == "ray" else workers)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} exists and is not a folder")
    meta_path = out / "meta.json"
    if out.is_dir() and not meta_path.exists() and any(p for p in out.iterdir() if not p.name.startswith(".")):
        raise ValueError(f"{out} is a non-empty folder without a testbed meta.json: refusing to write a dataset "
                         "into it (use a new or empty folder)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{out}: cannot create the dataset folder ({e.strerror or e})") from None
    config = _config(rig, n_sequences, n_frames, seed, degraded)
    checksums: dict = {}
    if meta_path.exists():
        old = storage.read_json(meta_path)
        if old.get("config") != config:
            diff = _diff_keys(old.get("config", {}), config)
            raise ValueError(f"{out} holds a dataset generated with other parameters (differs in {diff[:6]}); "
                             "use another --out folder or delete it" + _resume_hint(out, old))
        checksums = {k: v for k, v in dict(old.get("checksums") or {}).items() if isinstance(v, str)}
    names = [sequence_name(i) for i in range(n_sequences)]
    split = default_split(names, np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_SPLIT_KEY,))))
    generation = {"n_sequences": n_sequences, "n_frames": n_frames, "seed": seed, "width": size[0],
                  "height": size[1], "degraded": bool(degraded),
                  "default_rig": rig.as_dict() == default_rig(*size).as_dict()}
    meta = {"format": storage.FORMAT, "generator_version": GENERATOR_VERSION, "config": config,
            "generation": generation,
            "robot": rig.robot, "true_robot": true_robot(rig, seed), "tip_cap": "round", "plane": rig.plane(),
            "camera": rig.camera.as_dict(),
            "pwm_max": rig.actuation.pwm_max, "actuation": rig.actuation.as_dict(),
            "trajectory": rig.trajectory.as_dict(), "fps": rig.fps, "seed": seed, "n_sequences": n_sequences,
            "n_frames": n_frames, "width": rig.camera.width, "height": rig.camera.height,
            "plate": {"half_size": rig.plate_half, "thickness": rig.plate_thickness},
            "centreline_samples": "41, uniform in reference arc length from 0 to length inclusive",
            "names": names, "split": split, "complete": False, "checksums": checksums}
    try:
        storage.write_json(meta_path, meta)
    except OSError as e:
        raise ValueError(f"{out}: cannot write meta.json ({e.strerror or e})") from None
    todo = _pending(out, names, checksums, n_frames, size)
    if stop_after is not None:
        todo = todo[:stop_after]
    jobs = [(rig, i, seed, n_frames, degraded, str(out)) for i in todo]
    t0 = time.perf_counter()
    if jobs:
        checksums.update(_run_jobs(jobs, backend, workers, progress, ray_address))
    meta["checksums"] = dict(sorted(checksums.items()))
    if all(n in checksums for n in names):
        meta["complete"] = True
        meta["summary"] = _summary(out, names)
        meta["summary"]["last_run_seconds"] = time.perf_counter() - t0
    storage.write_json(meta_path, meta)
    return out


def _resume_hint(out: Path, old: dict) -> str:
    g = old.get("generation")
    if not isinstance(g, dict):
        return ""
    if not g.get("default_rig", True):
        return "; it was made with a custom rig: resume it with generate_dataset(..., rig=...) from Python"
    return (f"; to resume it: python -m testbed.generate --out {out} (its arguments: --sequences "
            f"{g.get('n_sequences')} --frames {g.get('n_frames')} --seed {g.get('seed')} --size "
            f"{g.get('width')}x{g.get('height')}{' --no-degraded' if not g.get('degraded', True) else ''})")


def stored_arguments(out) -> dict | None:
    """The generation arguments stored in a dataset folder's meta.json (None if it has none).

    Keys n_sequences, n_frames, seed, width, height, degraded. Folders of older versions hold only ``config``;
    the arguments are read from it.
    """
    meta_path = Path(out) / "meta.json"
    if not meta_path.is_file():
        return None
    meta = storage.read_json(meta_path)
    g = meta.get("generation")
    if isinstance(g, dict):
        return {k: g[k] for k in ("n_sequences", "n_frames", "seed", "width", "height", "degraded") if k in g}
    cfg = meta.get("config")
    if isinstance(cfg, dict) and isinstance(cfg.get("rig"), dict):
        cam = cfg["rig"].get("camera", {})
        return {"n_sequences": cfg.get("n_sequences"), "n_frames": cfg.get("n_frames"), "seed": cfg.get("seed"),
                "width": cam.get("width"), "height": cam.get("height"), "degraded": cfg.get("degraded", True)}
    return None


def _size(text: str) -> tuple[int, int]:
    if text == "full":
        return FULL_SIZE
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT or 'full', got {text!r}") from None
    if not (8 <= w <= MAX_SIDE and 8 <= h <= MAX_SIDE):
        raise argparse.ArgumentTypeError(f"size must be from 8x8 to {MAX_SIDE}x{MAX_SIDE} pixels, got {text!r}")
    return w, h


def _count(name: str, lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be from {lo} to {hi}, got {v}")
        return v
    return parse


def main(argv=None) -> int:
    """Command line entry point; returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m testbed.generate", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="dataset folder (created; resumed if it exists, with the "
                   "arguments stored in it unless given)")
    p.add_argument("--sequences", type=_count("n_sequences (--sequences)", 1, MAX_SEQUENCES), default=None,
                   help="number of sequences (default 50)")
    p.add_argument("--frames", type=_count("n_frames (--frames)", 1, MAX_FRAMES), default=None,
                   help="frames per sequence at 5 Hz (default 35)")
    p.add_argument("--seed", type=_count("seed (--seed)", 0, 2**63 - 1), default=None, help="random seed (default 0)")
    p.add_argument("--size", type=_size, default=None,
                   help=f"image size WIDTHxHEIGHT or 'full' ({FULL_SIZE[0]}x{FULL_SIZE[1]}); default "
                        f"{DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]}")
    p.add_argument("--workers", type=_count("workers (--workers)", 1, MAX_WORKERS), default=None,
                   help="parallel workers (default: min(2, CPUs))")
    p.add_argument("--backend", choices=("process", "multiprocessing", "ray", "serial"), default="process",
                   help="process: a local process pool (default; 'multiprocessing' is the same), ray, or serial")
    p.add_argument("--ray-address", default=None, help="address of a running Ray cluster (backend ray)")
    p.add_argument("--no-degraded", action="store_true", default=None, help="skip depth_relative and mask_noisy")
    p.add_argument("--no-progress", "--quiet", dest="quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        stored = stored_arguments(a.out) if Path(a.out).is_dir() else None
    except storage.DatasetError as e:
        p.error(str(e))
    stored = stored or {}
    n_sequences = a.sequences if a.sequences is not None else stored.get("n_sequences", 50)
    n_frames = a.frames if a.frames is not None else stored.get("n_frames", 35)
    seed = a.seed if a.seed is not None else stored.get("seed", 0)
    size = a.size if a.size is not None else (stored.get("width", DEFAULT_SIZE[0]),
                                              stored.get("height", DEFAULT_SIZE[1]))
    degraded = not a.no_degraded if a.no_degraded is not None else stored.get("degraded", True)
    try:
        out = generate_dataset(a.out, n_sequences, n_frames, seed, width=size[0], height=size[1],
                               degraded=degraded, workers=a.workers,
                               backend="multiprocessing" if a.backend == "process" else a.backend,
                               progress=not a.quiet, ray_address=a.ray_address)
    except ValueError as e:
        p.error(str(e))
    meta = storage.read_json(out / "meta.json")
    s = meta["summary"]
    print(f"{out}: {n_sequences} sequences x {n_frames} frames, contact {100 * s['contact_fraction']:.0f} %, "
          f"|F| max {s['force_norm_max']:.2f} N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
