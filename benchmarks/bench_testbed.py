"""Benchmark the synthetic testbed generator on the CPU.

Prints
1. the per-frame CPU time of each stage in one process at the default size (160x120): physics (actuation
   + contact solve), rendering, degradations (DPT-like depth, FCN-like mask) and HDF5 writing;
2. end-to-end throughput in frames per second of `python -m testbed.generate` in a fresh process with 1
   and 2 workers (imports, pool start-up and per-process CasADi set-up included), the figure the issue
   targets (>= 20 frames/s on 2 cores at the default size);
3. rendering cost at the full size (640x480);
4. the contact fraction and force ranges of the generated frames.
Usage: ``python benchmarks/bench_testbed.py [--sequences 8] [--frames 35]``.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rigdata import storage
from testbed.degrade import NoisyMask, RelativeDepth
from testbed.generate import make_sequence, _renderer
from testbed.rig import FULL_SIZE, default_rig
from testbed.simulate import simulate_sequence


def _stages(frames: int, seeds) -> None:
    rig = default_rig()
    robot = rig.tendon_robot()
    simulate_sequence(rig, 2, np.random.default_rng(0), robot)            # CasADi set-up outside the timing
    t_phys = t_render = t_degrade = t_write = 0.0
    n = 0
    for seed in seeds:
        t0 = time.process_time()
        phys = simulate_sequence(rig, frames, np.random.default_rng(seed), robot)
        t1 = time.process_time()
        r = _renderer(rig, 0)
        rng = np.random.default_rng(seed)
        imgs = [r.render(c, rng) for c in phys.arrays["centreline"]]
        t2 = time.process_time()
        rel, noisy = RelativeDepth(rng, 120, 160), NoisyMask(rng, 120, 160)
        for _, d, m in imgs:
            rel(d), noisy(m)
        t3 = time.process_time()
        arrays, attrs = make_sequence(rig, seed, 0, frames)
        with tempfile.TemporaryDirectory() as tmp:
            t4 = time.process_time()
            storage.write_sequence(Path(tmp) / "s.h5", arrays, attrs)
            t5 = time.process_time()
            size = (Path(tmp) / "s.h5").stat().st_size
        t_phys += t1 - t0
        t_render += t2 - t1
        t_degrade += t3 - t2
        t_write += t5 - t4
        n += frames
    print(f"CPU time per frame, one process, 160x120 ({n} frames):")
    for name, t in (("physics (actuation + rod/contact)", t_phys), ("render", t_render),
                    ("degradations", t_degrade), ("HDF5 write", t_write)):
        print(f"  {name:36s} {1e3 * t / n:7.2f} ms")
    print(f"  file size per frame                  {size / frames / 1024:7.1f} KiB")


def _throughput(sequences: int, frames: int, workers: int) -> tuple[float, float, dict]:
    """(wall frames/s, CPU ms/frame, summary) of `python -m testbed.generate` in a fresh process (imports
    and set-up included). CPU time counts the generator and its worker processes."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "d"
        cmd = [sys.executable, "-m", "testbed.generate", "--out", str(out), "--sequences", str(sequences),
               "--frames", str(frames), "--seed", "1", "--workers", str(workers), "--no-progress"]
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        dt = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        summary = storage.read_json(out / "meta.json")["summary"]
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    n = sequences * frames
    return n / dt, 1e3 * cpu / n, summary


def _full_size_render(frames: int = 10) -> float:
    rig = default_rig(*FULL_SIZE)
    r = _renderer(rig, 0)
    s = np.linspace(0, 0.15, 41)
    c = np.stack([0.2 * s**2 / 0.15, 0 * s, s], axis=1)
    rng = np.random.default_rng(0)
    r.render(c, rng)
    t0 = time.process_time()
    for _ in range(frames):
        r.render(c, rng)
    return 1e3 * (time.process_time() - t0) / frames


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sequences", type=int, default=8)
    p.add_argument("--frames", type=int, default=35)
    a = p.parse_args()
    _stages(a.frames, seeds=range(3))
    print("end-to-end `python -m testbed.generate` in a fresh process (start-up included):")
    summary = None
    print(f"  (load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; wall figures suffer "
          "when the machine is shared, CPU figures much less)")
    for workers in (1, 2):
        fps, cpu_ms, summary = _throughput(a.sequences, a.frames, workers)
        print(f"  {workers} worker(s): {fps:6.1f} frames/s wall, {cpu_ms:5.1f} CPU ms/frame "
              f"(= {2000.0 / cpu_ms:5.1f} frames/s on 2 free cores)  [{a.sequences} x {a.frames} frames]")
    print(f"full size {FULL_SIZE[0]}x{FULL_SIZE[1]}: render {_full_size_render():.1f} CPU ms/frame")
    print(f"contact fraction {summary['contact_fraction']:.2f}; force min {np.round(summary['force_min'], 2)} N, "
          f"max {np.round(summary['force_max'], 2)} N, |F| max {summary['force_norm_max']:.2f} N; "
          f"redrawn sequences {summary['redrawn_sequences']}, frame retries {summary['frame_retries']}")


if __name__ == "__main__":
    main()
