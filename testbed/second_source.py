"""Second-source rigs: recorded-layout datasets simulated by the project's physics but drawn by the
independent splatting renderer (testbed.splat), with rig layouts, cameras, tip caps and actuation that
differ from the testbed's, and a true robot off its declared values by manufacturing tolerance.

::

    python -m testbed.second_source --out DIR --rig NAME [--sequences N --frames T --seed S]
                                    [--depth metric|metric-png|relative8|relative16|relative-npy]
    write_rig(out, rig_name, n_sequences, n_frames, seed) -> summary dict

Rigs (``RIGS``): "flat320" (flat tip, 320x240, camera low on the -y side looking up, plate on +x),
"flat640" (flat tip, 640x480, diagonal camera from +x+y, plate on -y), "round480" (round tip, 480x360, a
smaller and stiffer robot, plate on -x), "free400" (flat tip, 400x300, no plate: random tensions and a
random tip force of up to 0.5 N applied directly). The output folder is read by ``rigdata.load_dataset``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import zlib
from dataclasses import dataclass, field, replace

import numpy as np

from cosserat.robot import TendonRobot
from rigdata.encodings import DEPTH_ENCODINGS, depth_kind_of
from rigdata.geometry import TIP_CAPS, as_tip_cap
from rigdata.recorded_writer import write_folder

from .camera import Camera, look_at
from .monodepth import MonocularDepthModel
from .motors import ActuationModel
from .rig import DEFAULT_ROBOT, Rig
from .simulate import N_CENTRELINE, SequenceFailed, simulate_sequence
from .splat import SplatRenderer, SplatScene, box_faces
from .trajectory import TrajectoryConfig

__all__ = ["RigSpec", "RIGS", "write_rig", "true_robot", "build_camera", "build_scene", "main"]

#: relative spread of the true Young's modulus about the declared one, and of the tendon offset (m)
E_TOLERANCE = 0.10
D_TOLERANCE = 0.5e-3


@dataclass(frozen=True)
class RigSpec:
    """One second-source rig layout (SI units, frame B; the rod hangs along +z from the clamp at the origin).

    width/height pixels; eye/target (m) and hfov (rad) of the camera (image down ~ +z); tip_cap; robot: the
    DECLARED TendonRobot keywords; plate: None (free space) or {point, normal (plate -> robot), friction,
    half (2,) m, thickness m}; actuation and trajectory of the PWM drive; wall: background plane (point,
    normal, up); light (m); rod/plate albedo; free_force_max (N): the largest random tip force of a
    free-space rig; free_pwm_high: PWM fractions of pwm_max drawn per motor in free space.
    """

    name: str
    width: int
    height: int
    eye: tuple
    target: tuple
    hfov: float
    tip_cap: str
    robot: dict
    plate: dict | None
    actuation: ActuationModel
    trajectory: TrajectoryConfig
    wall: dict
    light: tuple
    rod_albedo: tuple
    plate_albedo: tuple = (0.22, 0.23, 0.26)
    fps: float = 5.0
    free_force_max: float = 0.5
    free_pwm_high: float = 0.7
    extra: dict = field(default_factory=dict)


_ACT_A = ActuationModel(pwm_max=4095.0, deadband=0.05, saturation=0.95, pretension=0.2, tension_max=12.0,
                        exponent=1.3, lag=0.08, capstan_mu=0.09, wrap_angle=2.2, gains=(0.97, 1.03, 1.0, 0.95))
_ACT_B = ActuationModel(pwm_max=1000.0, deadband=0.1, saturation=0.9, pretension=0.3, tension_max=11.0,
                        exponent=1.0, lag=0.15, capstan_mu=0.15, wrap_angle=1.2, gains=(1.02, 0.98, 0.95, 1.05))
_ROBOT_SMALL = dict(DEFAULT_ROBOT, length=0.12, radius=0.008, youngs_modulus=1.4e6, poisson_ratio=0.48,
                    density=1150.0, tendon_offset=0.0055)

RIGS: dict[str, RigSpec] = {
    "flat320": RigSpec(
        name="flat320", width=320, height=240, eye=(0.07, -0.30, 0.19), target=(0.015, 0.0, 0.085), hfov=0.8,
        tip_cap="flat", robot=dict(DEFAULT_ROBOT),
        plate=dict(point=(0.02, 0.0, 0.13), normal=(-0.6, -0.45, -0.66), friction=0.4, half=(0.04, 0.035),
                   thickness=0.005),
        actuation=_ACT_A, trajectory=TrajectoryConfig(low=(0.1, 0.0, 0.0, 0.0), high=(1.0, 0.5, 0.3, 0.5)),
        wall=dict(point=(0.0, 0.22, 0.0), normal=(0.0, -1.0, 0.12), up=(0.0, 0.0, -1.0)),
        light=(-0.12, -0.28, 0.02), rod_albedo=(0.50, 0.70, 0.84)),
    "flat640": RigSpec(
        name="flat640", width=640, height=480, eye=(0.22, 0.22, 0.12), target=(0.0, -0.01, 0.08), hfov=0.7,
        tip_cap="flat", robot=dict(DEFAULT_ROBOT),
        plate=dict(point=(0.0, -0.024, 0.13), normal=(0.15, 0.70, -0.70), friction=0.45, half=(0.045, 0.04),
                   thickness=0.006),
        actuation=_ACT_B, trajectory=TrajectoryConfig(low=(0.0, 0.0, 0.0, 0.1), high=(0.5, 0.5, 0.3, 0.85)),
        wall=dict(point=(-0.2, -0.2, 0.0), normal=(1.0, 1.0, -0.1), up=(0.0, 0.0, -1.0)),
        light=(0.25, 0.05, 0.0), rod_albedo=(0.86, 0.84, 0.74), plate_albedo=(0.70, 0.72, 0.74)),
    "round480": RigSpec(
        name="round480", width=480, height=360, eye=(0.02, 0.28, 0.10), target=(-0.01, 0.0, 0.065), hfov=0.75,
        tip_cap="round", robot=dict(_ROBOT_SMALL),
        plate=dict(point=(-0.02, 0.0, 0.105), normal=(0.70, 0.30, -0.65), friction=0.35, half=(0.035, 0.035),
                   thickness=0.004),
        actuation=_ACT_A, trajectory=TrajectoryConfig(low=(0.0, 0.0, 0.1, 0.0), high=(0.4, 0.6, 1.0, 0.6)),
        wall=dict(point=(0.0, -0.18, 0.0), normal=(0.1, 1.0, 0.0), up=(0.0, 0.0, -1.0)),
        light=(0.15, 0.30, -0.05), rod_albedo=(0.85, 0.45, 0.40), plate_albedo=(0.30, 0.35, 0.30)),
    "free400": RigSpec(
        name="free400", width=400, height=300, eye=(-0.20, 0.25, 0.11), target=(0.0, 0.0, 0.08), hfov=0.8,
        tip_cap="flat", robot=dict(DEFAULT_ROBOT), plate=None,
        actuation=_ACT_B, trajectory=TrajectoryConfig(),
        wall=dict(point=(0.15, -0.15, 0.0), normal=(-1.0, 1.2, 0.0), up=(0.0, 0.0, -1.0)),
        light=(-0.05, 0.30, -0.1), rod_albedo=(0.55, 0.80, 0.60)),
}


def _stable_seed(*parts) -> list[int]:
    """Integers for np.random.default_rng from strings/ints, independent of Python's hash salt."""
    return [zlib.crc32(p.encode()) if isinstance(p, str) else int(p) for p in parts]


def true_robot(declared: dict, rng: np.random.Generator) -> dict:
    """The true robot of a rig: declared TendonRobot keywords with E scaled by U(1 - 10 %, 1 + 10 %) and the
    tendon offset shifted by U(-0.5, 0.5) mm.

    Example
    -------
    >>> t = true_robot(dict(DEFAULT_ROBOT), np.random.default_rng(0))
    >>> 0.9e6 <= t["youngs_modulus"] <= 1.1e6 and abs(t["tendon_offset"] - 0.007) <= 0.5e-3
    True
    """
    out = dict(declared)
    out["youngs_modulus"] = float(declared["youngs_modulus"]) * (1.0 + rng.uniform(-E_TOLERANCE, E_TOLERANCE))
    out["tendon_offset"] = float(declared["tendon_offset"]) + rng.uniform(-D_TOLERANCE, D_TOLERANCE)
    return out


def build_camera(spec: RigSpec) -> Camera:
    """The rig's Camera (OpenCV pinhole) from its eye, target, hfov and size."""
    return look_at(spec.eye, spec.target, width=spec.width, height=spec.height, hfov=spec.hfov)


def _plate_axes(n: np.ndarray) -> np.ndarray:
    """Rows: two in-plane unit axes of a plate with unit normal n (the first closest to +z) and n."""
    ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    e1 = ref - (ref @ n) * n
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1), n])


def build_scene(spec: RigSpec, robot: dict) -> SplatScene:
    """SplatScene of the rig: clamp and mount bar at the base, plate (front face = contact plane) on a
    sensor block, background wall, light; robot (TendonRobot keywords) gives the drawn rod's geometry."""
    rod = TendonRobot(**robot)
    r = rod.radius
    rects = []
    # clamp: a block above the base (z < 0) whose lower face holds the rod at z = 0, on a horizontal bar
    rects += box_faces((0.0, 0.0, -0.014), np.eye(3), (2.4 * r, 2.4 * r, 0.014), (0.56, 0.57, 0.60), 0.6, 60.0,
                       "brushed")
    rects += box_faces((-0.07, 0.0, -0.036), np.eye(3), (0.11, 0.016, 0.008), (0.16, 0.16, 0.18), 0.3, 30.0)
    if spec.plate is not None:
        n = np.asarray(spec.plate["normal"], float)
        n /= np.linalg.norm(n)
        p = np.asarray(spec.plate["point"], float)
        th = float(spec.plate["thickness"])
        axes = _plate_axes(n)
        hu, hv = spec.plate["half"]
        rects += box_faces(p - 0.5 * th * n, axes, (hu, hv, 0.5 * th), spec.plate_albedo, 0.45, 50.0, "brushed")
        rects += box_faces(p - (th + 0.01) * n, axes, (0.018, 0.018, 0.01), (0.10, 0.10, 0.11), 0.2, 20.0)
    w = spec.wall
    return SplatScene.for_robot(rod, tip_cap=spec.tip_cap, rod_albedo=spec.rod_albedo, rects=tuple(rects),
                                wall_point=w["point"], wall_normal=w["normal"], wall_up=w["up"], light_B=spec.light,
                                texture_seed=zlib.crc32(spec.name.encode()) % 1000)


def _sim_rig(spec: RigSpec, camera: Camera) -> Rig:
    """testbed.rig.Rig carrying the physics parameters (plate, friction, actuation, trajectory, fps)."""
    pl = spec.plate
    return Rig(robot=dict(spec.robot), plane_point=tuple(pl["point"]), plane_normal=tuple(pl["normal"]),
               friction=float(pl["friction"]), plate_half=float(max(pl["half"])),
               plate_thickness=float(pl["thickness"]), camera=camera, actuation=spec.actuation,
               trajectory=spec.trajectory, fps=spec.fps)


def _contact_sequence(spec, rig, robot, n_frames, seed, name_i) -> dict:
    """Physics of one contact sequence (redrawn on SequenceFailed)."""
    for attempt in range(10):
        rng = np.random.default_rng(_stable_seed(seed, spec.name, name_i, attempt))
        try:
            a = simulate_sequence(rig, n_frames, rng, robot=robot).arrays
        except SequenceFailed:
            continue
        return {k: a[k] for k in ("time", "pwm", "tension", "force", "contact", "centreline")}
    raise RuntimeError(f"rig {spec.name!r}: sequence {name_i} failed 10 times")


def _free_sequence(spec, robot, n_frames, seed, name_i) -> dict:
    """Free-space sequence: per frame random PWM (-> steady-state body tensions) and a random tip force."""
    import cosserat
    rng = np.random.default_rng(_stable_seed(seed, spec.name, name_i))
    act = spec.actuation
    s = np.linspace(0.0, robot.length, N_CENTRELINE)
    out = {k: [] for k in ("pwm", "tension", "force", "centreline")}
    for _ in range(n_frames):
        for _try in range(20):
            pwm = rng.uniform(0.0, spec.free_pwm_high, robot.n_tendons) * act.pwm_max
            tau = act.steady_state(pwm).body
            d = rng.standard_normal(3)
            F = d / np.linalg.norm(d) * spec.free_force_max * rng.uniform(0.0, 1.0) ** (1 / 3)
            sh = cosserat.solve_forward(robot, tau, tip_force=F)
            if sh.converged:
                break
        else:
            raise RuntimeError(f"rig {spec.name!r}: no converged free frame in 20 draws")
        out["pwm"].append(pwm)
        out["tension"].append(tau)
        out["force"].append(F)
        out["centreline"].append(sh.at(s))
    a = {k: np.asarray(v, float) for k, v in out.items()}
    a["time"] = np.arange(n_frames) / spec.fps
    a["contact"] = np.zeros(n_frames, bool)
    return a


def write_rig(out, rig_name: str, n_sequences: int = 5, n_frames: int = 20, seed: int = 0,
              tip_cap: str | None = None, depth: str = "metric", *, low: tuple | None = None,
              modulus_factor: float | None = None, offset_shift: float | None = None) -> dict:
    """Generate rig `rig_name` (a key of RIGS) into folder `out` in the recorded layout; deterministic in
    (rig, seed, sizes, options). tip_cap "flat" | "round" overrides the rig's own end geometry (None: keep).
    depth: an encoding of rigdata.encodings.DEPTH_ENCODINGS; the relative ones store what
    testbed.monodepth.MonocularDepthModel (seeded by seed and the sequence's name) makes of the rendered depth,
    and no metric depth (as a monocular rig records it). ``low`` (one fraction of pwm_max per motor) raises the
    trajectory's lowest sample points (e.g. to keep the tip on the plate most of the time); ``modulus_factor``
    and ``offset_shift`` (m) set the true robot's modulus and tendon offset against the declared ones instead
    of the random tolerance.
    Returns a summary: contact fraction, |F| max (N), true/declared robot, seconds per rendered frame.

    Example
    -------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     s = write_rig(d, "flat320", n_sequences=1, n_frames=1, seed=0)
    >>> s["rig"], s["frames"], s["size"]
    ('flat320', 1, (320, 240))
    """
    if rig_name not in RIGS:
        raise ValueError(f"rig_name must be one of {sorted(RIGS)}, got {rig_name!r}")
    for k, v in (("n_sequences", n_sequences), ("n_frames", n_frames)):
        if int(v) != v or v < 1:
            raise ValueError(f"{k} must be a positive integer, got {v!r}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if tip_cap is not None:
        as_tip_cap(tip_cap, "tip_cap (or None: the rig's own)")
    kind = depth_kind_of(depth)
    import cosserat
    spec = RIGS[rig_name]
    if tip_cap is not None:
        spec = replace(spec, tip_cap=tip_cap)
    if low is not None:
        spec = replace(spec, trajectory=replace(spec.trajectory, low=tuple(
            max(float(a), float(b)) for a, b in zip(low, spec.trajectory.low))))
    declared = dict(spec.robot)
    truth = true_robot(declared, np.random.default_rng(_stable_seed(seed, spec.name, "robot")))
    if modulus_factor is not None:
        truth["youngs_modulus"] = float(declared["youngs_modulus"]) * float(modulus_factor)
    if offset_shift is not None:
        truth["tendon_offset"] = float(declared["tendon_offset"]) + float(offset_shift)
    robot = cosserat.TendonRobot.from_dict(truth)
    camera = build_camera(spec)
    # the renderer draws the true rod (radius and tendon holes of the real one)
    renderer = SplatRenderer(camera, build_scene(spec, truth))
    rig = _sim_rig(spec, camera) if spec.plate is not None else None
    names = [f"seq{i:03d}" for i in range(int(n_sequences))]
    contact, fmax, render_s, n_rendered, gap_err = [], 0.0, 0.0, 0, 0.0

    def sequences():
        nonlocal fmax, render_s, n_rendered, gap_err
        for i, name in enumerate(names):
            if rig is not None:
                a = _contact_sequence(spec, rig, robot, int(n_frames), seed, i)
                n = np.asarray(rig.plane_normal)
                gaps = (a["centreline"][:, -1] - np.asarray(rig.plane_point)) @ n
                if a["contact"].any():
                    gap_err = max(gap_err, float(np.abs(gaps[a["contact"]]).max()))
            else:
                a = _free_sequence(spec, robot, int(n_frames), seed, i)
            noise = np.random.default_rng(_stable_seed(seed, spec.name, i, "noise"))
            frames = []
            for k in range(int(n_frames)):
                t0 = time.perf_counter()
                frames.append(renderer.render(a["centreline"][k], noise))
                render_s += time.perf_counter() - t0
                n_rendered += 1
            z = np.stack([fr["depth"] for fr in frames])
            m = np.stack([fr["mask"] for fr in frames])
            if kind == "relative_inverse":
                model = MonocularDepthModel.for_sequence(seed, name, spec.height, spec.width)
                z = np.stack([model(zk, mk) for zk, mk in zip(z, m)])
            contact.append(a["contact"])
            fmax = max(fmax, float(np.linalg.norm(a["force"], axis=1).max()))
            yield name, a, np.stack([fr["rgb"] for fr in frames]), z, m, None

    n_test = max(1, round(0.2 * len(names))) if len(names) > 1 else 0
    split = {"train": names[:len(names) - n_test], "test": names[len(names) - n_test:]}
    calib = {"K": camera.K.tolist(), "R_CB": camera.R_CB.tolist(), "t_CB": camera.t_CB.tolist(),
             "robot": declared, "true_robot": truth, "pwm_max": spec.actuation.pwm_max, "tip_cap": spec.tip_cap,
             "depth_kind": kind,
             "second_source": {"rig": spec.name, "seed": int(seed), "renderer": "testbed.splat",
                               "n_sequences": int(n_sequences), "n_frames": int(n_frames),
                               "depth": depth}}
    if spec.plate is not None:
        calib["plane"] = {"point": list(rig.plane_point), "normal": list(rig.plane_normal),
                          "friction": float(rig.friction)}
    write_folder(out, calib, split, sequences(), depth_encoding=depth)
    c = np.concatenate(contact)
    return {"rig": spec.name, "out": str(out), "sequences": len(names), "frames": int(c.size),
            "contact_fraction": float(c.mean()), "force_max": fmax, "contact_gap_max": gap_err,
            "declared": {k: declared[k] for k in ("youngs_modulus", "tendon_offset")},
            "true": {k: truth[k] for k in ("youngs_modulus", "tendon_offset")},
            "render_seconds_per_frame": render_s / max(n_rendered, 1),
            "size": (spec.width, spec.height)}


def main(argv=None) -> int:
    """Command line: python -m testbed.second_source --out DIR --rig NAME [--sequences N --frames T --seed S]."""
    ap = argparse.ArgumentParser(prog="python -m testbed.second_source", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output folder (recorded layout)")
    ap.add_argument("--rig", required=True, choices=sorted(RIGS), help="rig layout")
    ap.add_argument("--sequences", type=int, default=5)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tip-cap", choices=TIP_CAPS, default=None, help="override the rig's tip geometry")
    ap.add_argument("--depth", choices=DEPTH_ENCODINGS, default="metric",
                    help="depth encoding (default metric float .npy); relative8/relative16/relative-npy store a "
                         "depth network's relative inverse depth (testbed.monodepth) instead of metres")
    ap.add_argument("--low", default=None, help="lowest trajectory sample point per motor, comma-separated "
                    "fractions of pwm_max (raises the rig's own)")
    ap.add_argument("--modulus-factor", type=float, default=None, help="true modulus / declared (default: random "
                    "tolerance)")
    ap.add_argument("--offset-shift", type=float, default=None, help="true tendon offset - declared, m")
    args = ap.parse_args(argv)
    try:
        low = None if args.low is None else tuple(float(v) for v in args.low.split(","))
        s = write_rig(args.out, args.rig, args.sequences, args.frames, args.seed, args.tip_cap, args.depth,
                      low=low, modulus_factor=args.modulus_factor, offset_shift=args.offset_shift)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(s, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
