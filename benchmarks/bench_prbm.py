"""Benchmark the pseudo-rigid-body model beside the Cosserat rod (and PCC) in one run, on the CPU.

Prints
1. forward and inverse milliseconds per frame over a smooth synthetic sequence (tensions and tip force
   varying frame to frame), cold (from the straight rod) and warm (from the previous frame), with the
   inverse force RMSE against the Cosserat ground truth that made the observed points;
2. the PRB-vs-Cosserat centreline error against the number of joints n (max over 41 arc lengths), for the
   default robot and a slender one, beside the Cosserat rod's extension and shear L((Σ τ + |F_z|)/EA + |F_xy|/GA)
   that the rigid links cannot follow (the scale of the error floor).
Figures are CPU milliseconds (process time, one BLAS thread), the median per frame of the best of several
passes: wall-clock times on the shared machine swing with the other jobs.
Usage: ``python benchmarks/bench_prbm.py [--frames 30] [--repeats 3]``.
"""
from __future__ import annotations

import os

# One BLAS thread: on a shared 2-core machine OpenBLAS threads turn a 120x120 solve from 0.4 ms into 100 ms.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import cosserat  # noqa: E402
from cosserat import TendonRobot, pcc, prbm  # noqa: E402

N_POINTS = 30


def _sequence(frames: int, seed: int = 0):
    """Smooth tensions (T, 4) N and tip forces (T, 3) N."""
    t = np.linspace(0.0, 1.0, frames)[:, None]
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, (1, 7))
    tau = 1.0 + 0.8 * np.sin(2 * np.pi * t + phase[:, :4])
    tau[:, 2:] *= 0.3
    force = 0.06 * np.sin(2 * np.pi * t + phase[:, 4:]) * np.array([1.0, 1.0, 0.5])
    return np.clip(tau, 0.0, None), force


def _time_pass(fun, frames, warm: bool):
    """Per-frame seconds of fun(i, previous) over the frames; previous is None when cold."""
    out, times, prev = [], [], None
    for i in range(frames):
        t0 = time.process_time()
        prev = fun(i, prev if warm else None)
        times.append(time.process_time() - t0)
        out.append(prev)
    return np.array(times), out


def _best_median_ms(fun, frames, warm, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        times, out = _time_pass(fun, frames, warm)
        best = min(best, float(np.median(times)))
    return 1e3 * best, out


def _methods(robot):
    return {
        "cosserat": (lambda tau, F, w: cosserat.solve_forward(robot, tau, tip_force=F, warm_start=w),
                     lambda tau, P, w: cosserat.estimate_tip_force(robot, tau, P, warm_start=w)),
        "pcc (4 seg)": (lambda tau, F, w: pcc.solve_forward(robot, tau, tip_force=F, warm_start=w),
                        lambda tau, P, w: pcc.estimate_tip_force(robot, tau, P, warm_start=w)),
        **{f"prbm (n={n})": (
            lambda tau, F, w, n=n: prbm.solve_forward(robot, tau, tip_force=F, warm_start=w, n_joints=n),
            lambda tau, P, w, n=n: prbm.estimate_tip_force(robot, tau, P, warm_start=w, n_joints=n))
           for n in (6, 10, 20)},
    }


def bench_speed(frames: int, repeats: int) -> None:
    robot = TendonRobot()
    tau, force = _sequence(frames)
    truth = [cosserat.solve_forward(robot, tau[i], tip_force=force[i]) for i in range(frames)]
    s = np.linspace(0.0, robot.length, N_POINTS)
    points = [sh.at(s) for sh in truth]
    print(f"Speed: default robot, {frames} frames, {N_POINTS} observed points (Cosserat ground truth), "
          f"median CPU ms per frame, best of {repeats}")
    print(f"{'method':<14} {'fwd cold':>9} {'fwd warm':>9} {'inv cold':>9} {'inv warm':>9} "
          f"{'RMSE x,y,z (N)':>22} {'converged':>10}")
    for name, (fwd, inv) in _methods(robot).items():
        fwd(tau[0], force[0], None), inv(tau[0], points[0], None)      # build / cache outside the timing
        fc, _ = _best_median_ms(lambda i, w: fwd(tau[i], force[i], w), frames, False, repeats)
        fw, _ = _best_median_ms(lambda i, w: fwd(tau[i], force[i], w), frames, True, repeats)
        ic, _ = _best_median_ms(lambda i, w: inv(tau[i], points[i], w), frames, False, repeats)
        iw, est = _best_median_ms(lambda i, w: inv(tau[i], points[i], w), frames, True, repeats)
        err = np.array([e.force for e in est]) - force
        ok = sum(bool(e.converged) for e in est)
        rmse = np.sqrt(np.mean(err ** 2, axis=0))
        print(f"{name:<14} {fc:9.2f} {fw:9.2f} {ic:9.2f} {iw:9.2f} {rmse[0]:7.4f},{rmse[1]:6.4f},{rmse[2]:6.4f} "
              f"{ok:>7}/{frames}")


def bench_convergence() -> None:
    robots = {"default": TendonRobot(),
              "slender (r 3 mm, E 100 MPa)": TendonRobot(radius=0.003, youngs_modulus=1e8, tendon_offset=0.0025)}
    loads = {"tendon 0": ([1.5, 0, 0, 0], (0, 0, 0)), "tendons + 3D force": ([1.0, 0.4, 0, 0.2], (0.03, -0.04, -0.1)),
             "tip force only": ([0, 0, 0, 0], (0.03, -0.04, -0.1))}
    ns = (1, 2, 4, 8, 16, 32, 64)
    print("\nPRB vs Cosserat (40 RK4 steps): max centreline error (mm) against the number of joints n")
    print(f"{'robot':<28} {'load':<19} {'deflect':>8} {'floor':>6} " + " ".join(f"{'n=' + str(n):>7}" for n in ns))
    for rname, robot in robots.items():
        s = np.linspace(0.0, robot.length, 41)
        for lname, (tau, F) in loads.items():
            ref = cosserat.solve_forward(robot, tau, tip_force=F, n_steps=40)
            P = ref.at(s)
            defl = np.linalg.norm(ref.tip_position - (0, 0, robot.length))
            F = np.asarray(F, float)
            floor = robot.length * ((sum(tau) + abs(F[2])) / robot.EA + np.hypot(F[0], F[1]) / robot.GA)
            errs = []
            for n in ns:
                sh = prbm.solve_forward(robot, tau, tip_force=F, n_joints=n)
                e = np.max(np.linalg.norm(sh.at(s) - P, axis=1)) * 1e3
                errs.append(f"{e:7.3f}" + ("" if sh.converged else "!"))
            print(f"{rname:<28} {lname:<19} {defl * 1e3:8.2f} {floor * 1e3:6.3f} " + " ".join(errs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    bench_speed(args.frames, args.repeats)
    bench_convergence()


if __name__ == "__main__":
    main()
