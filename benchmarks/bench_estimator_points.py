"""Benchmark the tip-force estimator's cost against the number of observed points.

For each point count M (default 40, 5 000, 20 000) and each noise model (``iid``: the default, scale
estimated from the residual; ``correlated``: a measured-style PointNoise with correlated depth and lateral
errors), one child process solves a warm-up frame (CasADi functions built, not counted), then estimates the
tip force from M noisy points of a bent rod (0.3 mm noise). Printed per case: wall time of the estimate (s),
its extra Python-heap peak (tracemalloc, MB: NumPy's arrays included) and the child's peak resident set
(ru_maxrss, MB, whole process including the libraries), the force and its std.

Usage: ``python benchmarks/bench_estimator_points.py [--points 40,5000,20000] [--noise iid,correlated]``.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

NOISE_STD = 3e-4       # m, iid noise added to the observed points
TENSIONS = [2.0, 0.0, 0.5, 0.0]
FORCE = (0.1, -0.05, 0.02)


def _noise_model(kind: str):
    from cosserat import PointNoise
    if kind == "iid":
        return None
    return PointNoise(lateral_std=2e-4, lateral_corr=0.03, lateral_white=3e-4, depth_std=1e-3, depth_corr=0.05,
                      depth_white=3e-4, end_std=1e-3, camera_B=(0.0, -0.4, 0.1))


def _child(m: int, kind: str) -> dict:
    import cosserat
    robot = cosserat.TendonRobot()
    truth = cosserat.solve_forward(robot, TENSIONS, tip_force=FORCE)
    rng = np.random.default_rng(0)
    warm_pts = truth.at(np.linspace(0, robot.length, 30))
    cosserat.estimate_tip_force(robot, TENSIONS, warm_pts, noise=_noise_model(kind))
    pts = truth.at(np.linspace(0, robot.length, m)) + rng.normal(0, NOISE_STD, (m, 3))
    pts[0] = 0.0
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        est = cosserat.estimate_tip_force(robot, TENSIONS, pts, noise=_noise_model(kind))
        out = {"force": est.force.round(4).tolist(), "std": est.std.round(4).tolist(),
               "converged": bool(est.converged)}
    except MemoryError as exc:
        out = {"error": f"MemoryError {exc}"}
    out["seconds"] = time.perf_counter() - t0
    out["heap_peak_mb"] = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    out["rss_before_mb"] = rss0
    out["rss_peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="40,5000,20000")
    ap.add_argument("--noise", default="iid,correlated")
    ap.add_argument("--child", nargs=2, metavar=("M", "KIND"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(_child(int(args.child[0]), args.child[1])))
        return
    print(f"{'M':>7} {'noise':>10} {'time s':>8} {'heap MB':>8} {'RSS MB':>8} {'RSS+ MB':>8}  result")
    for kind in args.noise.split(","):
        for m in (int(v) for v in args.points.split(",")):
            proc = subprocess.run([sys.executable, __file__, "--child", str(m), kind], capture_output=True,
                                  text=True)
            if proc.returncode != 0:
                print(f"{m:>7} {kind:>10}  failed: {proc.stderr.strip().splitlines()[-1:]}")
                continue
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            what = r.get("error") or f"F={r['force']} std={r['std']} converged={r['converged']}"
            print(f"{m:>7} {kind:>10} {r['seconds']:8.3f} {r['heap_peak_mb']:8.1f} {r['rss_peak_mb']:8.0f} "
                  f"{r['rss_peak_mb'] - r['rss_before_mb']:8.0f}  {what}", flush=True)


if __name__ == "__main__":
    main()
