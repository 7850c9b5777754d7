"""Benchmark what the hybrid estimators add per frame over the physics pipeline (small config, CPU).

The physics estimate (reconstruction + calibrated Cosserat MAP, about 15 ms per frame here) is the
`cosserat` method's and is computed once; the hybrid adds its network on the sequence (the three views
resized from 160x120 to 96x96 through the shared encoder, the cross-attention with the physics token, the
windowed LSTM) and, for hybrid-fusion, the per-frame inverse-covariance fusion. Prints, per design, the
added milliseconds per frame over a 35-frame sequence (best of repeats: wall clock; and per CPU-second of
this process), next to the target of 1 ms. Nothing is asserted. Untrained weights cost what trained ones do.
Usage: ``python benchmarks/bench_hybrid.py [--threads 2] [--repeats 7]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import learned
from compare import fusion
from learned.predict import Predictor
from learned.tiny import tiny_dataset

TARGET_MS = 1.0


def _physics(seq, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A physics-like estimate of a sequence: force (T,3) N, full covariance (T,3,3) N^2, valid (T,)."""
    T = len(seq)
    A = rng.normal(size=(T, 3, 3)) * 0.05
    return (np.asarray(seq["force"], float), A @ np.swapaxes(A, 1, 2) + np.diag([1e-3, 1e-3, 4e-2]),
            np.arange(T) % 17 != 5)


def _added_ms(design: str, pred: Predictor, seq, phys, repeats: int) -> tuple[float, float]:
    """-> (best wall ms per frame, CPU ms per frame) of the network (+ fusion) on one sequence."""
    force, cov, valid = phys
    packed = learned.pack_physics(force, cov, valid)

    def once():
        if design == "token":
            return pred.predict_gaussian(seq, packed)
        mean, var = pred.predict_gaussian(seq)
        return fusion.fuse_gaussian(force, cov, valid, mean, var)

    once()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        once()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * min(wall) / len(seq), 1e3 * min(cpu) / len(seq)


def _fusion_us(phys, repeats: int) -> float:
    """Microseconds per frame of fuse_gaussian alone."""
    force, cov, valid = phys
    mean, var = force + 0.01, np.full_like(force, 0.01)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fusion.fuse_gaussian(force, cov, valid, mean, var)
        times.append(time.perf_counter() - t0)
    return 1e6 * min(times) / len(force)


def main() -> None:
    """Run the benchmark and print a table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    seq = tiny_dataset(2, frames=35, height=120, width=160, seed=0).split("train")[0]
    phys = _physics(seq, np.random.default_rng(0))
    print(f"hybrid: added cost per frame over the physics pipeline (35-frame sequence at 160x120, small config, "
          f"{args.threads} threads, best of {args.repeats}; target {TARGET_MS:.1f} ms)")
    print(f"{'design':<16}{'network':<22}{'wall ms/frame':>15}{'CPU ms/frame':>14}")
    for design, name in (("token", "tmcalexpwmnet-token"), ("fusion", "tmcalexpwmnet-gauss")):
        torch.manual_seed(0)
        pred = Predictor(learned.build_model(name, "small"))
        wall, cpu = _added_ms(design, pred, seq, phys, args.repeats)
        print(f"{'hybrid-' + design:<16}{name:<22}{wall:>15.2f}{cpu:>14.2f}")
    print(f"fuse_gaussian alone: {_fusion_us(phys, args.repeats):.1f} us per frame")


if __name__ == "__main__":
    main()
