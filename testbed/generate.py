"""Generate a synthetic testbed dataset: ``python -m testbed.generate --out DIR --sequences N --frames T --seed S``.

Every sequence depends only on (seed, sequence index, rig, frames), so generation is deterministic,
parallel (a local process pool by default, ``--backend ray`` for a Ray cluster, ``--backend serial``) and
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

from .generate_jobs import BACKENDS, run_jobs
from .rig import DEFAULT_SIZE, FULL_SIZE, Rig, default_rig
from .sequence_gen import _renderer, make_sequence, sequence_name, true_robot  # noqa: F401 - benchmarks use _renderer

__all__ = ["GENERATOR_VERSION", "BACKENDS", "generate_dataset", "make_sequence", "sequence_name", "main"]

from .version import GENERATOR_VERSION
_SPLIT_KEY = 1 << 30          # seed-sequence key of the train/test split (sequence keys are (index, attempt))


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
                     workers: int | None = None, backend: str = "process", progress: bool = True,
                     ray_address: str | None = None, stop_after: int | None = None) -> Path:
    """Generate (or resume) a dataset of n_sequences x n_frames frames at 5 Hz into folder out; returns out.

    ``width``/``height`` (pixels, 8 … 8192) re-size the rig's camera (same field of view); ``stop_after`` stops
    after that many newly written sequences (for tests of interrupted runs); ``backend`` is one of BACKENDS
    ("process": a pool of ``workers`` local processes, "multiprocessing" accepted as its older name). Sizes whose estimated memory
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
    if backend == "multiprocessing":            # the older name of the process pool
        backend = "process"
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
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
        checksums.update(run_jobs(jobs, backend, workers, progress, ray_address))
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


def _parser() -> argparse.ArgumentParser:
    """The command line's argument parser."""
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
    p.add_argument("--backend", choices=BACKENDS, default="process",
                   help="how sequences run: process (a local process pool; default), ray (a Ray cluster), serial")
    p.add_argument("--ray-address", default=None, help="address of a running Ray cluster (backend ray; default: "
                   "a local instance)")
    p.add_argument("--no-degraded", action="store_true", default=None, help="skip depth_relative and mask_noisy "
                   "(default: write them, or as stored in the folder)")
    p.add_argument("--no-progress", "--quiet", dest="no_progress", action="store_true",
                   help="no progress bar (default: a bar; --quiet is the older name of --no-progress)")
    return p


def main(argv=None) -> int:
    """Command line entry point; returns the exit status."""
    p = _parser()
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
                               degraded=degraded, workers=a.workers, backend=a.backend,
                               progress=not a.no_progress, ray_address=a.ray_address)
    except ValueError as e:
        p.error(str(e))
    meta = storage.read_json(out / "meta.json")
    s = meta["summary"]
    print(f"{out}: {n_sequences} sequences x {n_frames} frames, contact {100 * s['contact_fraction']:.0f} %, "
          f"|F| max {s['force_norm_max']:.2f} N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
