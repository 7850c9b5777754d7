"""Code generation of the compiled rod library and its on-disk cache: what ``python -m cosserat.compiled`` builds.

The library holds small CasADi functions generated from :mod:`cosserat.rod`'s expressions with the robot's
constants as an *input* vector c (:func:`parameter_vector`), so one library serves every robot with the
same number of tendons and every ``n_steps``:

- the rod's right-hand side y' = f(y; τ) and its forward sensitivities (f, f_y S) and (f, f_y S + f_τ)
  (:func:`cosserat.rod.derivative_sensitivity`: implicit differentiation that reuses the LDLᵀ factors of
  the section stiffness);
- one RK4 step of the state and of its sensitivity (the variational equation, which is exactly the
  derivative of the discrete RK4 map), an MX function calling those pieces;
- the base strain recovery (guess + Newton steps, with derivatives), the tip residual and the node
  tangents.

The SX pieces go through CasADi's common-subexpression elimination, then ``casadi.CodeGenerator`` writes
them as C, built once with ``gcc -O1 -shared -fPIC`` (~10 s) and cached under ``$SOFTFORCE_CACHE/casadi``
(else ``~/.cache/softforce/casadi``). The file name carries a hash of the generated expressions (the
serialised functions), the CasADi version and the compiler command: a change to the rod law gives a new
name, so it is built again instead of a stale library being loaded. Concurrent builders wait on a lock
file; the library is renamed into place atomically. The runtime side (loading, NumPy calls, backend
choice) is :mod:`cosserat.compiled`.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from . import rod
from .robot import TendonRobot

CFLAGS = ("-O1", "-shared", "-fPIC")
BUILD_TIMEOUT_S = 180.0
PREFIX = "sfc"
N_FIXED = 11  # Kse diag (3), Kbt diag (3), weight per length (3), length, step
PIECES = ("d0", "dx", "dt", "sg0", "sg_x", "sg_t", "ns0", "ns_x", "ns_t", "gap", "init0", "init_x", "init_t",
          "tip", "tip_jac", "tan0", "tan_x", "tan_t", "rk4_0", "rk4_x", "rk4_t", "rk4_xt")  # library_functions
STEP_INDEX = 10  # where the RK4 step h sits in the parameter vector


# --- robot constants as an input vector ----------------------------------------------------------------
def parameter_vector(robot: TendonRobot, n_steps: int) -> np.ndarray:
    """Constants of ``robot`` at ``n_steps`` RK4 steps as the library's input c (11 + 2n,), SI units.

    Layout: diag(Kse) (N), diag(Kbt) (N m²), weight per length (N/m, B), length L (m), step h = L/n_steps (m),
    then the tendon offsets (x, y) (m) of tendons 0…n-1 (their z is 0 by convention).
    """
    off = robot.tendon_offsets
    if np.any(off[:, 2] != 0.0):
        raise ValueError("tendon offsets must lie in the section plane (z = 0)")
    return np.concatenate([np.diag(robot.Kse), np.diag(robot.Kbt), robot.weight_per_length,
                           [robot.length, robot.length / int(n_steps)], off[:, :2].ravel()])


def symbolic_parameters(c, n: int) -> rod.RodParameters:
    """The rod-law view of a parameter vector c (SX, laid out as :func:`parameter_vector`) for n tendons."""
    offsets = tuple(ca.vertcat(c[N_FIXED + 2 * i], c[N_FIXED + 2 * i + 1], 0) for i in range(n))
    return rod.RodParameters(kse=c[0:3], kbt=c[3:6], weight=c[6:9], length=c[9], offsets=offsets)


# --- the library's functions ----------------------------------------------------------------------------
def _sx(name: str, inputs: list, outputs: list) -> ca.Function:
    """SX casadi.Function of the outputs after common-subexpression elimination."""
    return ca.Function(name, inputs, list(ca.cse(list(outputs))))


def library_functions(n: int) -> list:
    """The casadi.Functions compiled into the library for n tendons (SX pieces and MX RK4 steps)."""
    pre = f"{PREFIX}{n}_"
    c = ca.SX.sym("c", N_FIXED + 2 * n)
    p = symbolic_parameters(c, n)
    ns = rod.STATE_SIZE
    y, tau, x = ca.SX.sym("y", ns), ca.SX.sym("tau", n), ca.SX.sym("x", 6)
    F, M = ca.SX.sym("F", 3), ca.SX.sym("M", 3)
    Sx, St = ca.SX.sym("Sx", ns, 6), ca.SX.sym("St", ns, n)
    eye_t = ca.SX.eye(n)

    d0 = _sx(pre + "d0", [y, tau, c], [rod.derivative(p, y, tau)])
    dx = _sx(pre + "dx", [y, Sx, tau, c], rod.derivative_sensitivity(p, y, tau, Sx))
    dt = _sx(pre + "dt", [y, St, tau, c], rod.derivative_sensitivity(p, y, tau, St, eye_t))

    # base strains w = (v, u) from the unknowns x = (n_b(0), m_b(0)/L)
    n_b, m_b = x[0:3], x[3:6] * p.length
    w, Sw_x, Sw_t = ca.SX.sym("w", 6), ca.SX.sym("Sw", 6, 6), ca.SX.sym("Sw", 6, n)
    w0 = ca.vertcat(*rod.strain_guess(p, n_b, m_b, tau))
    w1 = ca.vertcat(*rod.strain_newton(p, w[0:3], w[3:6], n_b, m_b, tau))
    strain = [
        _sx(pre + "sg0", [x, tau, c], [w0]),
        _sx(pre + "sg_x", [x, tau, c], [w0, ca.jacobian(w0, x)]),
        _sx(pre + "sg_t", [x, tau, c], [w0, ca.jacobian(w0, tau)]),
        _sx(pre + "ns0", [w, x, tau, c], [w1]),
        _sx(pre + "ns_x", [w, Sw_x, x, tau, c],
            [w1, ca.jtimes(w1, ca.vertcat(w, x), ca.vertcat(Sw_x, ca.SX.eye(6)))]),
        _sx(pre + "ns_t", [w, Sw_t, x, tau, c],
            [w1, ca.jtimes(w1, ca.vertcat(w, tau), ca.vertcat(Sw_t, eye_t))]),
        _sx(pre + "gap", [w, x, tau, c], [rod.load_mismatch(p, w[0:3], w[3:6], n_b, m_b, tau)]),
    ]
    init0, init_x, init_t = (_init(pre + "init" + k, n, strain, k) for k in ("0", "_x", "_t"))

    r = rod.tip_residual(p, y, tau, F, M)
    tip = _sx(pre + "tip", [y, tau, F, M, c], [r])
    tip_jac = _sx(pre + "tip_jac", [y, tau, F, M, c],
                  [r, ca.jacobian(r, y), ca.jacobian(r, tau), ca.jacobian(r, F), ca.jacobian(r, M)])

    _, R, v, _ = rod.unpack(y)
    T = R @ v
    tan0 = _sx(pre + "tan0", [y], [T])
    tan_x = _sx(pre + "tan_x", [y, Sx], [T, ca.jtimes(T, y, Sx)])
    tan_t = _sx(pre + "tan_t", [y, St], [T, ca.jtimes(T, y, St)])

    rk4_0 = _rk4(pre + "rk4_0", n, [], d0, [])
    rk4_x = _rk4(pre + "rk4_x", n, [6], None, [dx])
    rk4_t = _rk4(pre + "rk4_t", n, [n], None, [dt])
    rk4_xt = _rk4(pre + "rk4_xt", n, [6, n], None, [dx, dt])
    return [d0, dx, dt, *strain, init0, init_x, init_t, tip, tip_jac, tan0, tan_x, tan_t,
            rk4_0, rk4_x, rk4_t, rk4_xt]


def _init(name: str, n: int, strain: list, mode: str) -> ca.Function:
    """MX function (x, τ, c) -> (y(0), gap[, dy(0)/dx or dy(0)/dτ]): the base strain recovery of
    rod.strains_from_loads (guess, then Newton steps) and, for mode "_x"/"_t", its derivative."""
    sg0, sg_x, sg_t, ns0, ns_x, ns_t, gap = strain
    x, tau, c = ca.MX.sym("x", 6), ca.MX.sym("tau", n), ca.MX.sym("c", N_FIXED + 2 * n)
    frame = ca.DM(rod.pack(ca.DM.zeros(3), ca.DM.eye(3), ca.DM.zeros(3), ca.DM.zeros(3)))[0:12]  # p(0), R(0)
    if mode == "0":
        w = sg0(x, tau, c)
        for _ in range(rod.STRAIN_ITERATIONS):
            w = ns0(w, x, tau, c)
        return ca.Function(name, [x, tau, c], [ca.vertcat(frame, w), gap(w, x, tau, c)])
    guess, step = (sg_x, ns_x) if mode == "_x" else (sg_t, ns_t)
    w, Sw = guess(x, tau, c)
    for _ in range(rod.STRAIN_ITERATIONS):
        w, Sw = step(w, Sw, x, tau, c)
    S0 = ca.vertcat(ca.MX.zeros(12, Sw.shape[1]), Sw)
    return ca.Function(name, [x, tau, c], [ca.vertcat(frame, w), gap(w, x, tau, c), S0])


def _rk4(name: str, n: int, widths: list, plain, sens: list) -> ca.Function:
    """MX function (y, S_1…S_k, τ, c) -> (y+, S_1+…S_k+): one RK4 step of the state and its sensitivities."""
    ns = rod.STATE_SIZE
    y, tau, c = ca.MX.sym("y", ns), ca.MX.sym("tau", n), ca.MX.sym("c", N_FIXED + 2 * n)
    S = [ca.MX.sym(f"S{j}", ns, w) for j, w in enumerate(widths)]
    h = c[STEP_INDEX]

    def rhs(y_, S_):
        if plain is not None:
            return plain(y_, tau, c), []
        outs = [fn(y_, s_, tau, c) for fn, s_ in zip(sens, S_)]
        return outs[0][0], [o[1] for o in outs]

    k1, K1 = rhs(y, S)
    k2, K2 = rhs(y + 0.5 * h * k1, [s + 0.5 * h * k for s, k in zip(S, K1)])
    k3, K3 = rhs(y + 0.5 * h * k2, [s + 0.5 * h * k for s, k in zip(S, K2)])
    k4, K4 = rhs(y + h * k3, [s + h * k for s, k in zip(S, K3)])
    y_next = y + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    S_next = [s + (h / 6.0) * (a + 2 * b + 2 * cc + d) for s, a, b, cc, d in zip(S, K1, K2, K3, K4)]
    return ca.Function(name, [y, *S, tau, c], [y_next, *S_next])


# --- the cache key: a hash of the generated expressions -----------------------------------------------------
def cache_dir() -> Path:
    """Folder of the compiled libraries: $SOFTFORCE_CACHE/casadi, else ~/.cache/softforce/casadi."""
    root = os.environ.get("SOFTFORCE_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "softforce") / "casadi"


def _compiler() -> list:
    return [os.environ.get("CC", "gcc"), *CFLAGS]


@lru_cache(maxsize=8)
def expression_digest(n: int) -> str:
    """SHA-256 (hex) of the library's functions for n tendons, serialised by CasADi (~0.2 s, once per process)."""
    h = hashlib.sha256()
    for fn in library_functions(int(n)):
        h.update(fn.serialize().encode())
    return h.hexdigest()


def library_path(n: int) -> Path:
    """Where the library for n tendons is (or would be) cached: its name hashes the expressions, the
    CasADi version and the compiler command."""
    n = int(n)
    key = hashlib.sha256("\n".join([expression_digest(n), ca.__version__, " ".join(_compiler())]).encode())
    return cache_dir() / f"softforce_rod{n}_{key.hexdigest()[:16]}.so"


@lru_cache(maxsize=8)
def _source(n: int) -> str:
    """C source text of the library for n tendons (generated when it is compiled, ~0.5 s)."""
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{PREFIX}{n}.c", {"with_header": False})
        for fn in library_functions(n):
            cg.add(fn)
        cg.generate(tmp + os.sep)
        return (Path(tmp) / f"{PREFIX}{n}.c").read_text()


# --- building ---------------------------------------------------------------------------------------------
def build_library(n: int, timeout: float = BUILD_TIMEOUT_S) -> Path:
    """Compile (if not cached) the library for n tendons; returns its path. Raises RuntimeError on failure.

    Concurrent builders of the same library wait for each other (a lock file), then find it cached.
    """
    path = library_path(n)
    if path.exists():
        return path
    cc = _compiler()
    if shutil.which(cc[0]) is None:
        raise RuntimeError(f"C compiler {cc[0]!r} not found (set CC)")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        _lock(lock)
        if not path.exists():
            _compile(int(n), cc, path, timeout)
    return path


def _lock(fh) -> None:
    try:
        import fcntl
    except ImportError:  # not POSIX: concurrent builds just both compile (the final rename is atomic)
        return
    fcntl.flock(fh.fileno(), fcntl.LOCK_EX)


def _compile(n: int, cc: list, path: Path, timeout: float) -> None:
    text = _source(n)
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
        src, out = Path(tmp) / f"{PREFIX}{n}.c", Path(tmp) / path.name
        src.write_text(text)
        try:
            proc = subprocess.run([*cc, "-o", str(out), str(src), "-lm"], capture_output=True, text=True,
                                  timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"compiling {src.name} took longer than {timeout:.0f} s") from exc
        if proc.returncode != 0:
            raise RuntimeError(f"compiling {src.name} failed: {proc.stderr.strip()[:2000]}")
        os.replace(out, path)  # atomic: readers never see a half-written library


def main(argv=None) -> int:
    """Command line: build (or find) the libraries for the given tendon counts (default 4); prints paths."""
    import argparse
    import time

    ap = argparse.ArgumentParser(prog="python -m cosserat.compiled", description=main.__doc__)
    ap.add_argument("n_tendons", nargs="*", type=int, default=[4])
    args = ap.parse_args(argv)
    for n in args.n_tendons:
        t0 = time.perf_counter()
        cached = library_path(n).exists()
        path = build_library(n)
        state = "cached" if cached else f"built in {time.perf_counter() - t0:.1f} s"
        print(f"n_tendons={n}: {path} ({state})")
    return 0
