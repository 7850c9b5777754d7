"""Compiled backend of the shooting problem at run time: the library's functions chained per robot, NumPy in and out.

The library (generated and cached by :mod:`cosserat.codegen` from :mod:`cosserat.rod`'s expressions) holds
the RK4 step of the state and of its sensitivities, the base strain recovery, the tip residual and the node
tangents, with the robot's constants as an input vector. Per (robot, n_steps) the steps are chained with
``mapaccum`` into the same three callables as the VM backend (``evaluate``, ``residual_jacobian``,
``jacobian(wrt)``), with the same outputs up to rounding (~1e-16 relative).

The callables take NumPy arrays and return NumPy arrays with the 2-D shapes of the VM's DM outputs, through
CasADi's buffer interface (a NumPy -> DM conversion costs ~20 µs per argument, more than the compiled
evaluation of a residual). Symbolic (CasADi) arguments are passed on to the underlying ``casadi.Function``
(its ``.function``).

Backend choice (``SOFTFORCE_BACKEND``, read when a robot's problem is first built): ``vm`` — always the
VM; ``compiled`` — this backend, built if missing, errors raised; ``auto`` (default) — this backend when
the library is cached, or else built on first use (once per machine and tendon count) unless running under
pytest (tests never compile); any failure falls back to the VM with a warning. Build ahead with
``python -m cosserat.compiled``. See docs/performance.md.
"""
from __future__ import annotations

import os
import sys
import threading
import warnings
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from . import rod
from .codegen import PIECES, PREFIX, build_library, library_functions, library_path, main, parameter_vector
from .problem import BLOCKS, ShootingProblemBase
from .robot import TendonRobot

__all__ = ["NumpyFunction", "CompiledShootingProblem", "library_pieces", "check_against_rod", "backend_name",
           "compiled_problem", "main"]

CHECK_TOL = 1e-9  # relative: the library's pieces against cosserat.rod's expressions at random states


# --- NumPy-in, NumPy-out calls through CasADi's buffer interface -----------------------------------------
class NumpyFunction:
    """A casadi.Function called with NumPy arrays: returns NumPy arrays shaped like its (dense) DM outputs.

    Arguments are copied into one preallocated block (column-major); the outputs are written into another
    that is copied once per call, so every call returns fresh arrays (views into that call's copy). A call
    with exactly the arguments of the previous one returns the previous outputs without evaluating (the
    solvers ask for the residual at the same point twice in a row ~40 % of the time). Any symbolic argument
    (SX/MX) goes to the wrapped ``function``; other attributes are the function's.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._buf, self._eval = function.buffer()
        n_in, n_out = function.n_in(), function.n_out()
        sizes_in = [function.numel_in(i) for i in range(n_in)]
        self._in_all = np.zeros(sum(sizes_in))
        self._in_flat = []
        start = 0
        for i, size in enumerate(sizes_in):
            view = self._in_all[start:start + size]
            self._buf.set_arg(i, memoryview(view))
            self._in_flat.append(view)
            start += size
        self._last_in = None   # bytes of the arguments of the outputs now in self._out
        for i in range(n_out):
            if function.nnz_out(i) != function.numel_out(i):
                raise ValueError(f"output {i} of {function.name()} must be dense")
        sizes = [function.numel_out(i) for i in range(n_out)]
        self._out = np.zeros(sum(sizes))
        self._slices = []
        start = 0
        for i, size in enumerate(sizes):
            self._buf.set_res(i, memoryview(self._out[start:start + size]))
            rows, cols = function.size_out(i)
            self._slices.append((start, start + size, cols, rows))
            start += size
        self._lock = threading.Lock()

    def __call__(self, *args):
        if len(args) != len(self._in_flat):
            return self.function(*args)
        with self._lock:
            for flat, a in zip(self._in_flat, args):
                if type(a) is np.ndarray and a.ndim == 1 and a.size == flat.size:
                    flat[:] = a
                    continue
                if isinstance(a, (ca.SX, ca.MX)):
                    return self.function(*args)
                a = np.asarray(a, dtype=float)
                if a.size != flat.size or a.ndim > 2:
                    return self.function(*args)  # let CasADi raise its own dimension error
                flat[:] = a.T.reshape(-1)        # column-major
            key = self._in_all.tobytes()
            if key != self._last_in:
                self._eval()
                self._last_in = key
            out = self._out.copy()
        res = tuple(out[i:j].reshape(cols, rows).T for i, j, cols, rows in self._slices)
        return res[0] if len(res) == 1 else res

    def __getattr__(self, name):
        return getattr(self.function, name)


# --- the shooting problem on the compiled library --------------------------------------------------------
@lru_cache(maxsize=8)
def library_pieces(n: int, path: str | None = None) -> dict:
    """The library's functions by short name ("d0", "rk4_x", …, see PIECES): loaded from the .so at
    ``path``, or the uncompiled casadi.Functions (VM, for tests and checks) when ``path`` is None."""
    pre = f"{PREFIX}{n}_"
    if path is None:
        return {fn.name()[len(pre):]: fn for fn in library_functions(n)}
    return {name: ca.external(pre + name, str(path)) for name in PIECES}


def _node_stack(M, width: int):
    """(3, width*K) node blocks side by side -> (3K, width) stacked node-major."""
    return ca.vertcat(*ca.horzsplit(M, width))


class CompiledShootingProblem(ShootingProblemBase):
    """The shooting problem of one robot at one discretisation on the compiled library (cf. ShootingProblem).

    Same attributes and callables as :class:`cosserat.shooting.ShootingProblem`: ``robot``, ``n_steps``,
    ``s`` (K,), ``evaluate``, ``residual_jacobian``, ``jacobian(wrt)``, with NumPy in and out. ``library``
    is the path of the compiled library, or None to chain the uncompiled pieces (same results, VM speed).
    """

    backend = "compiled"

    def __init__(self, robot: TendonRobot, n_steps: int, library: Path | None):
        super().__init__(robot, n_steps)
        self.library = None if library is None else Path(library)
        n = robot.n_tendons
        self._ext = library_pieces(n, None if library is None else str(self.library))
        self._c = ca.DM(parameter_vector(robot, self.n_steps))
        self._sym = {"x": ca.MX.sym("x", 6), "tensions": ca.MX.sym("tau", n),
                     "force": ca.MX.sym("F", 3), "moment": ca.MX.sym("M", 3)}
        self._args = [self._sym[b] for b in BLOCKS]
        self.evaluate = NumpyFunction(self._build_evaluate())
        self.residual_jacobian = NumpyFunction(self._build_residual_jacobian())

    def _build_evaluate(self) -> ca.Function:
        e, c, N = self._ext, self._c, self.n_steps
        x, tau, F, M = self._args
        y0, gap = e["init0"](x, tau, c)
        Y = ca.horzcat(y0, e["rk4_0"].mapaccum(N)(y0, tau, c))
        r = e["tip"](Y[:, N], tau, F, M, c)
        T = e["tan0"].map(N + 1)(Y)
        outs = [r, gap, Y[0:3, :], T, Y[3:12, :], Y[12:rod.STATE_SIZE, :]]
        return ca.Function("rod_eval", self._args, [ca.densify(o) for o in outs],
                           list(BLOCKS), ["r", "gap", "P", "T", "R", "W"])

    def _build_residual_jacobian(self) -> ca.Function:
        e, c, N = self._ext, self._c, self.n_steps
        x, tau, F, M = self._args
        y0, _, S0 = e["init_x"](x, tau, c)
        Y, S = e["rk4_x"].mapaccum("acc_x", N, 2, {})(y0, S0, tau, c)
        r, dr_dy, *_ = e["tip_jac"](Y[:, N - 1], tau, F, M, c)
        SN = S[:, 6 * (N - 1):]
        return ca.Function("rod_residual_jac", self._args, [ca.densify(r), ca.densify(dr_dy @ SN)],
                           list(BLOCKS), ["r", "dr_dx"])

    def _build_jacobian(self, wrt: tuple) -> NumpyFunction:
        """(x, τ, F, M) -> (r, dr/dz, P, dP/dz, T, dT/dz) with z the blocks ``wrt`` stacked, NumPy in and out."""
        e, c, N, n = self._ext, self._c, self.n_steps, self.robot.n_tendons
        K = N + 1
        x, tau, F, M = self._args
        need = [b for b in ("x", "tensions") if b in wrt]
        tag = {(): "0", ("x",): "x", ("tensions",): "t", ("x", "tensions"): "xt"}[tuple(need)]
        widths = {"x": 6, "tensions": n}
        if tag == "0":
            y0, _ = e["init0"](x, tau, c)
            S0 = []
        else:
            inits = {b: e["init_" + b[0]](x, tau, c) for b in need}
            y0 = inits[need[0]][0]
            S0 = [inits[b][2] for b in need]
        hist = e["rk4_" + tag].mapaccum("acc_" + tag, N, 1 + len(S0), {})(y0, *S0, tau, c)
        hist = [hist] if tag == "0" else hist
        Y = ca.horzcat(y0, hist[0])
        S_all = {b: ca.horzcat(s0, h) for b, s0, h in zip(need, S0, hist[1:])}
        r, dr_dy, dr_dt, dr_dF, dr_dM = e["tip_jac"](Y[:, N], tau, F, M, c)
        T = e["tan0"].map(K)(Y)
        zeros = {"force": ca.MX.zeros(3 * K, 3), "moment": ca.MX.zeros(3 * K, 3)}
        Jr = {"force": dr_dF, "moment": dr_dM}
        JP, JT = dict(zeros), dict(zeros)
        for b in need:
            w = widths[b]
            SN = S_all[b][:, N * w:]
            Jr[b] = dr_dy @ SN + (dr_dt if b == "tensions" else 0)
            JP[b] = _node_stack(S_all[b][0:3, :], w)
            JT[b] = _node_stack(e["tan_" + b[0]].map(K)(Y, S_all[b])[1], w)
        outs = [r, ca.horzcat(*[Jr[b] for b in wrt]), ca.vec(Y[0:3, :]), ca.horzcat(*[JP[b] for b in wrt]),
                ca.vec(T), ca.horzcat(*[JT[b] for b in wrt])]
        return NumpyFunction(ca.Function("rod_jac_" + "_".join(wrt), self._args, [ca.densify(o) for o in outs]))


# --- self-check against cosserat.rod and backend selection ----------------------------------------------
def check_against_rod(problem: CompiledShootingProblem, seed: int = 0) -> float:
    """Largest relative difference between the library's pieces and cosserat.rod at random states (float).

    Evaluates y' (rod.derivative), the base strains and mismatch (rod.strains_from_loads) and the tip
    residual (rod.tip_residual) with ``problem.robot``'s constants as numbers, against the library called
    with its parameter vector: guards the loaded file and the parameter layout.
    """
    robot, e, c = problem.robot, problem._ext, problem._c
    n, p = robot.n_tendons, rod.RodParameters.of(robot)
    y, tau, x = ca.SX.sym("y", rod.STATE_SIZE), ca.SX.sym("tau", n), ca.SX.sym("x", 6)
    F, M = ca.SX.sym("F", 3), ca.SX.sym("M", 3)
    v_r, u_r, gap_r = rod.strains_from_loads(p, x[0:3], x[3:6] * robot.length, tau)
    ref = ca.Function("ref", [y, tau, x, F, M],
                      [rod.derivative(p, y, tau), ca.vertcat(v_r, u_r), gap_r, rod.tip_residual(p, y, tau, F, M)])
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(3):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        R *= np.sign(np.linalg.det(R))
        v = np.array([0.0, 0.0, 1.0]) + 0.01 * rng.normal(size=3)
        u = 10.0 * rng.normal(size=3)
        yv = np.concatenate([rng.normal(size=3) * 0.05, R.ravel(), v, u])
        tv = rng.uniform(0.0, 3.0, n)
        xv = rng.normal(size=6) * 0.5
        Fv, Mv = rng.normal(size=3), rng.normal(size=3) * 0.01
        d_ref, w_ref, g_ref, r_ref = (np.asarray(a).ravel() for a in ref(yv, tv, xv, Fv, Mv))
        y0, g = (np.asarray(a).ravel() for a in e["init0"](xv, tv, c))
        load = 1.0 + float(np.max(np.abs(xv)))  # the mismatch is a load error: compare it to the loads
        pairs = [(np.asarray(e["d0"](yv, tv, c)).ravel(), d_ref, 0.0), (y0[12:rod.STATE_SIZE], w_ref, 0.0),
                 (g, g_ref, load), (np.asarray(e["tip"](yv, tv, Fv, Mv, c)).ravel(), r_ref, 0.0)]
        for got, want, scale in pairs:
            worst = max(worst, float(np.max(np.abs(got - want)) / (1e-12 + scale + np.max(np.abs(want)))))
    return worst


def backend_name() -> str:
    """The requested backend: SOFTFORCE_BACKEND in {"auto", "compiled", "vm"} (default "auto")."""
    name = os.environ.get("SOFTFORCE_BACKEND", "auto").strip().lower() or "auto"
    if name not in ("auto", "compiled", "vm"):
        raise ValueError(f"SOFTFORCE_BACKEND must be 'auto', 'compiled' or 'vm', got {name!r}")
    return name


def _in_test() -> bool:
    return "PYTEST_CURRENT_TEST" in os.environ or "pytest" in sys.modules


# the self-check guards the loaded file and the parameter layout, which do not depend on the constants' values:
# it runs once per library file (path, size, modification time) and pattern of zero constants in a process
_CHECKED: set = set()


def _check_key(path: Path, robot: TendonRobot, n_steps: int) -> tuple:
    st = path.stat()
    return (str(path), st.st_size, st.st_mtime_ns, tuple(parameter_vector(robot, n_steps) == 0.0))


def compiled_problem(robot: TendonRobot, n_steps: int):
    """A CompiledShootingProblem when the backend is selected and available, else None (use the VM)."""
    mode = backend_name()
    if mode == "vm":
        return None
    try:
        path = library_path(robot.n_tendons)
        if not path.exists():
            if mode == "auto" and _in_test():
                return None
            if mode == "auto":
                print(f"cosserat: compiling the rod library for {robot.n_tendons} tendons once "
                      f"(cached in {path.parent}) ...", file=sys.stderr, flush=True)
            build_library(robot.n_tendons)
        problem = CompiledShootingProblem(robot, n_steps, path)
        key = _check_key(path, robot, n_steps)
        if key not in _CHECKED:
            err = check_against_rod(problem)
            if not err <= CHECK_TOL:
                raise RuntimeError(f"compiled model differs from cosserat.rod (relative {err:.1e})")
            _CHECKED.add(key)
        return problem
    except Exception as exc:  # noqa: BLE001 - any failure of the optional backend falls back to the VM
        if mode == "compiled":
            raise
        warnings.warn(f"cosserat compiled backend unavailable, using the CasADi VM: {exc}", RuntimeWarning)
        return None


if __name__ == "__main__":
    sys.exit(main())
