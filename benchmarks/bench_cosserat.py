"""Benchmark the Cosserat solver: forward and inverse per frame, both backends, beside a plain SciPy baseline.

One single-threaded process, pinned to one core (``--no-pin`` leaves it free). A smooth synthetic sequence
(tensions and tip force varying frame to frame, as a 60 Hz camera sees them) is solved

- forward: the equilibrium shape for the frame's tensions and tip force;
- inverse: the tip force from 30 observed centreline points (0.1 mm noise) and the tensions;

cold (every frame from the straight rod) and warm (each frame from the previous frame's solution), by

- ``compiled``: cosserat on the compiled backend (``SOFTFORCE_BACKEND=compiled``, cosserat/codegen.py builds
  the library, cosserat/compiled.py runs it);
- ``vm``: cosserat on CasADi's virtual machine (``SOFTFORCE_BACKEND=vm``);
- ``scipy``: a plain implementation of the same rod model written here in NumPy: ``solve_ivp`` (RK45) for
  the ODE, ``least_squares`` (finite-difference Jacobians) for the forward BVP, and for the inverse an
  outer ``least_squares`` on the tip force over forward solves, with point-to-polyline distances.

Figures are CPU milliseconds of this single-threaded process (``time.process_time``: what one core
spends, robust to other jobs on a shared machine): the median over frames of each frame's best of
``--repeats`` passes. Setup (problem construction; library compilation when not cached) is reported
separately.
Targets (issue #2): inverse <= 2 ms warm and <= 20 ms cold, forward <= 1 ms warm.
Usage: ``python benchmarks/bench_cosserat.py [--frames 12] [--scipy-frames 3] [--repeats 5] [--no-pin]``.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

import cosserat  # noqa: E402
from cosserat import TendonRobot, codegen  # noqa: E402
from cosserat.forward import straight_guess  # noqa: E402
from cosserat.shooting import shooting_problem  # noqa: E402

N_POINTS = 30
NOISE = 1e-4  # m
TARGETS_MS = {"forward warm": 1.0, "inverse cold": 20.0, "inverse warm": 2.0}


# --- the plain SciPy baseline (same model: Rucker–Webster tendon coupling, shear and extension) ---------
class ScipyRod:
    """The Cosserat tendon rod of ``robot`` in NumPy, solved with solve_ivp and least_squares."""

    def __init__(self, robot: TendonRobot, rtol: float = 1e-7, atol: float = 1e-10):
        self.robot = robot
        self.L = robot.length
        self.kse, self.kbt = np.diag(robot.Kse), np.diag(robot.Kbt)
        self.f = robot.weight_per_length
        self.r = robot.tendon_offsets
        self.rskew = np.array([_skew(r) for r in self.r])
        self.DDt = np.array([np.block([[np.eye(3), S.T], [S, S @ S.T]]) for S in self.rskew])
        self.rtol, self.atol = rtol, atol

    def section_loads(self, v, u, tau):
        """Composite body-frame force, moment and (6, 6) strain Jacobian."""
        q = v[None, :] + np.cross(u[None, :], self.r)
        qn = np.linalg.norm(q, axis=1)
        t = q / qn[:, None]
        rxt = np.cross(self.r, t)
        g = np.concatenate([t, rxt], axis=1)
        stiff = np.einsum("i,ijk->jk", tau / qn, self.DDt - g[:, :, None] * g[:, None, :])
        n_b = self.kse * (v - np.array([0.0, 0.0, 1.0])) + tau @ t
        m_b = self.kbt * u + tau @ rxt
        return n_b, m_b, np.diag(np.concatenate([self.kse, self.kbt])) + stiff

    def rhs(self, s, y, tau):
        """y' for y = (p, R row-major, v, u)."""
        R, v, u = y[3:12].reshape(3, 3), y[12:15], y[15:18]
        n_b, m_b, J = self.section_loads(v, u, tau)
        b = np.concatenate([-np.cross(u, n_b) - R.T @ self.f, -np.cross(u, m_b) - np.cross(v, n_b)])
        w = np.linalg.solve(J, b)
        return np.concatenate([R @ v, (R @ _skew(u)).ravel(), w])

    def base_state(self, x, tau):
        """y(0) from the base loads x = (n(0), m(0)/L) by Newton on the section law."""
        n_b, m_b = x[:3], x[3:] * self.L
        e3 = np.array([0.0, 0.0, 1.0])
        v = e3 + (n_b - tau.sum() * e3) / self.kse
        u = (m_b - tau @ np.cross(self.r, e3)) / self.kbt
        for _ in range(6):
            nb, mb, J = self.section_loads(v, u, tau)
            step = np.linalg.solve(J, np.concatenate([nb - n_b, mb - m_b]))
            v, u = v - step[:3], u - step[3:]
        return np.concatenate([np.zeros(3), np.eye(3).ravel(), v, u])

    def integrate(self, x, tau, dense=False):
        """solve_ivp from the base to the tip."""
        return solve_ivp(self.rhs, (0.0, self.L), self.base_state(x, tau), args=(tau,), method="RK45",
                         rtol=self.rtol, atol=self.atol, dense_output=dense)

    def tip_residual(self, y, tau, F):
        R, v, u = y[3:12].reshape(3, 3), y[12:15], y[15:18]
        n_b, m_b, _ = self.section_loads(v, u, tau)
        return np.concatenate([R @ n_b - F, R @ m_b / self.L])

    def forward(self, tau, F, x0=None):
        """Base loads x (6,) of the equilibrium (least_squares on the tip residual)."""
        if x0 is None:
            x0 = straight_guess(self.robot, F, np.zeros(3))
        res = least_squares(lambda x: self.tip_residual(self.integrate(x, tau).y[:, -1], tau, F), x0,
                            method="lm", xtol=1e-10, ftol=1e-10, gtol=1e-10)
        return res.x

    def centreline(self, x, tau, n: int = 161):
        return self.integrate(x, tau, dense=True).sol(np.linspace(0.0, self.L, n))[:3].T

    def inverse(self, tau, points, guess=None):
        """(F (3,), x (6,)) matching the points: least_squares on F, each residual a forward solve."""
        state = {"x": None if guess is None else guess[1]}

        def residual(F):
            state["x"] = self.forward(tau, F, state["x"])
            curve = self.centreline(state["x"], tau)
            return (points - _project_polyline(points, curve)).ravel() / 1e-3

        F0 = np.zeros(3) if guess is None else guess[0]
        res = least_squares(residual, F0, method="trf", diff_step=1e-6, xtol=1e-10, ftol=1e-10)
        return res.x, self.forward(tau, res.x, state["x"])


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _project_polyline(points, curve):
    """Closest points (M, 3) on the polyline through curve (N, 3)."""
    a, d = curve[:-1], np.diff(curve, axis=0)
    t = np.einsum("mnk,nk->mn", points[:, None, :] - a[None], d) / np.einsum("nk,nk->n", d, d)
    proj = a[None] + np.clip(t, 0.0, 1.0)[:, :, None] * d[None]
    i = np.argmin(((proj - points[:, None, :]) ** 2).sum(axis=2), axis=1)
    return proj[np.arange(len(points)), i]


# --- timing -------------------------------------------------------------------------------------------
def _sequence(frames: int, seed: int = 0):
    """Smooth tensions (T, 4) N and tip forces (T, 3) N of consecutive 60 Hz frames."""
    t = np.arange(frames)[:, None] / 60.0
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, (1, 7))
    tau = np.clip(1.2 + 0.8 * np.sin(2 * np.pi * 0.5 * t + phase[:, :4]), 0.0, None) * [1, 1, 0.3, 0.3]
    force = 0.08 * np.sin(2 * np.pi * 0.5 * t + phase[:, 4:]) * np.array([1.0, 1.0, 0.5])
    return tau, force


def _observations(robot, tau, force, seed: int = 1):
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, robot.length, N_POINTS)
    pts = []
    for ta, F in zip(tau, force):
        shape = cosserat.solve_forward(robot, ta, tip_force=F)
        p = shape.at(s) + NOISE * rng.normal(size=(N_POINTS, 3))
        p[0] = 0.0
        pts.append(p)
    return pts


def _best_median_ms(fun, frames: int, warm: bool, repeats: int):
    """Median over frames of each frame's best CPU ms over the passes of fun(i, previous) (previous None
    when cold; passes repeat the same work), and the outputs. CPU time of this single-threaded process:
    what one core spends; the best of the passes drops the slowdowns that other jobs cause."""
    times, out = np.full((repeats, frames), np.inf), None
    for k in range(repeats):
        out, prev = [], None
        for i in range(frames):
            t0 = time.process_time()
            prev = fun(i, prev if warm else None)
            times[k, i] = time.process_time() - t0
            out.append(prev)
    best = times.min(axis=0)
    return 1e3 * float(np.median(best[1:] if warm else best)), out


def _use_backend(name: str, robot) -> float:
    """Select the backend and build the robot's problem; returns the setup seconds."""
    os.environ["SOFTFORCE_BACKEND"] = name
    shooting_problem.cache_clear()
    t0 = time.process_time()
    problem = shooting_problem(robot)
    problem.jacobian(("x", "force"))
    return time.process_time() - t0


def bench_backend(name, robot, tau, force, pts, frames, repeats):
    """Times and outputs of cosserat on one backend."""
    setup = _use_backend(name, robot)
    fwd = lambda i, w: cosserat.solve_forward(robot, tau[i], tip_force=force[i], warm_start=w)  # noqa: E731
    inv = lambda i, w: cosserat.estimate_tip_force(robot, tau[i], pts[i], warm_start=w)  # noqa: E731
    res = {"setup": setup}
    res["forward cold"], shapes = _best_median_ms(fwd, frames, False, repeats)
    res["forward warm"], _ = _best_median_ms(fwd, frames, True, repeats)
    res["inverse cold"], ests = _best_median_ms(inv, frames, False, repeats)
    res["inverse warm"], ests_w = _best_median_ms(inv, frames, True, repeats)
    res["tips"] = np.array([s.tip_position for s in shapes])
    res["forces"] = np.array([e.force for e in ests])
    res["forces warm"] = np.array([e.force for e in ests_w])
    res["ok"] = all(s.converged for s in shapes) and all(e.converged for e in ests + ests_w)
    res["iterations"] = (np.median([e.iterations for e in ests]), np.median([e.iterations for e in ests_w[1:]]))
    res["calls"] = _call_costs_us(shooting_problem(robot), shapes[len(shapes) // 2], tau[len(shapes) // 2],
                                  force[len(shapes) // 2], 20 if name == "vm" else 200)
    return res


def _call_costs_us(problem, shape, tau, F, n):
    """Best-of-5 CPU µs per call of the three shooting callables near a solved frame (alternating between
    two points, so that no call repeats the previous arguments)."""
    M = np.zeros(3)
    points = [(shape.base_loads, tau, F, M), (shape.base_loads * (1.0 + 1e-6), tau, F, M)]
    calls = {"evaluate": problem.evaluate, "residual_jacobian": problem.residual_jacobian,
             "jacobian(x, force)": problem.jacobian(("x", "force"))}
    out = {}
    for label, fn in calls.items():
        fn(*points[0])
        best = np.inf
        for _ in range(5):
            t0 = time.process_time()
            for k in range(n):
                fn(*points[k % 2])
            best = min(best, (time.process_time() - t0) / n)
        out[label] = 1e6 * best
    return out


def bench_scipy(robot, tau, force, pts, frames, repeats):
    """Times and outputs of the SciPy baseline."""
    rod = ScipyRod(robot)
    res = {"setup": 0.0}
    fwd = lambda i, w: rod.forward(tau[i], force[i], w)  # noqa: E731
    inv = lambda i, w: rod.inverse(tau[i], pts[i], w)  # noqa: E731
    res["forward cold"], xs = _best_median_ms(fwd, frames, False, repeats)
    res["forward warm"], _ = _best_median_ms(fwd, frames, True, repeats)
    res["inverse cold"], ests = _best_median_ms(inv, frames, False, repeats)
    res["inverse warm"], ests_w = _best_median_ms(inv, frames, True, repeats)
    res["tips"] = np.array([rod.integrate(x, tau[i]).y[:3, -1] for i, x in enumerate(xs)])
    res["forces"] = np.array([e[0] for e in ests])
    res["forces warm"] = np.array([e[0] for e in ests_w])
    return res


def main(argv=None) -> int:
    """Run the benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--scipy-frames", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-scipy", action="store_true", help="skip the (slow) SciPy baseline")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    args = ap.parse_args(argv)
    if not args.no_pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})   # one core for the whole run
    robot = TendonRobot()
    tau, force = _sequence(args.frames)

    path = codegen.library_path(robot.n_tendons)
    cached = path.exists()
    t0 = time.perf_counter()
    codegen.build_library(robot.n_tendons)
    compile_s = time.perf_counter() - t0
    os.environ["SOFTFORCE_BACKEND"] = "vm"
    pts = _observations(robot, tau, force)

    results = {"compiled": bench_backend("compiled", robot, tau, force, pts, args.frames, args.repeats),
               "vm": bench_backend("vm", robot, tau, force, pts, args.frames, args.repeats)}
    nf = min(args.scipy_frames, args.frames)
    if not args.no_scipy:
        results["scipy"] = bench_scipy(robot, tau, force, pts, nf, 1)

    c = results["compiled"]
    print(f"Cosserat solver, one core, default robot, {args.frames} frames (SciPy: {nf}), {N_POINTS} points "
          f"with {NOISE * 1e3:.1f} mm noise; median over frames of the best of {args.repeats} "
          f"passes, CPU ms per frame (one thread; SciPy 1 pass)")
    print(f"compiled library: {path.name} "
          + ("(cached)" if cached else f"(compiled now in {compile_s:.1f} s, gcc {' '.join(codegen.CFLAGS)})"))
    names = [n for n in ("scipy", "vm", "compiled") if n in results]
    head = f"{'':14s}" + "".join(f"{n:>11s}" for n in names) + "".join(
        f"{n + '/comp':>13s}" for n in names if n != "compiled") + f"{'target':>9s}"
    print(head)
    print("-" * len(head))
    for row in ("forward cold", "forward warm", "inverse cold", "inverse warm"):
        line = f"{row:14s}" + "".join(f"{results[n][row]:11.2f}" for n in names)
        line += "".join(f"{results[n][row] / c[row]:12.1f}x" for n in names if n != "compiled")
        tgt = TARGETS_MS.get(row)
        line += f"{'<= ' + format(tgt, 'g') if tgt else '':>9s}"
        print(line)
    print(f"{'setup s':14s}" + "".join(f"{results[n]['setup']:11.2f}" for n in names)
          + "   (problem construction per robot: graph build / library load; SciPy none)")
    v = results["vm"]
    print("shooting calls, CPU µs per call: " + "; ".join(
        f"{k} {v['calls'][k]:.0f} vm / {c['calls'][k]:.0f} compiled ({v['calls'][k] / c['calls'][k]:.0f}x)"
        for k in c["calls"]))
    print(f"\ninverse iterations (median): cold {c['iterations'][0]:.0f}, warm {c['iterations'][1]:.0f}; "
          f"all converged: compiled {c['ok']}, vm {v['ok']}")
    print(f"compiled vs vm: max |tip difference| {np.max(np.abs(c['tips'] - v['tips'])):.1e} m, "
          f"max |force difference| cold {np.max(np.abs(c['forces'] - v['forces'])):.1e} N, "
          f"warm {np.max(np.abs(c['forces warm'] - v['forces warm'])):.1e} N")
    rmse = 1e3 * np.sqrt(np.mean((c["forces"] - force) ** 2, axis=0))
    print(f"cosserat force RMSE vs truth per axis (x, y, z): {rmse[0]:.1f}, {rmse[1]:.1f}, {rmse[2]:.1f} mN "
          f"(point noise only; z runs along the backbone, the poorly observable component)")
    if "scipy" in results:
        s = results["scipy"]
        print(f"scipy vs cosserat (same model, RK45 vs RK4 x 20): max |tip difference| "
              f"{np.max(np.abs(s['tips'] - c['tips'][:nf])):.1e} m, max |force difference| "
              f"{np.max(np.abs(s['forces'] - c['forces'][:nf])):.1e} N")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
