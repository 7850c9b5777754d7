"""Benchmark of the shape module: speed of mask + depth -> centreline at 640x480, accuracy on testbed frames
(oracle depth, DPT-like relative depth + alignment, noisy and classical masks), and the end-to-end force
error of cosserat.estimate_tip_force on reconstructed centrelines.

    python benchmarks/bench_shape.py [--quick] [--frames N] [--force-frames N] [--data DIR]

Prints figures; asserts nothing. Errors: "curve" = mean distance of the reconstructed points to the true
centreline; "pointwise" = mean distance between points at equal normalised arc length; "base"/"tip" =
distance of the first/last point to the true base/tip centre. All in millimetres.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import torch
from scipy.interpolate import interp1d
from scipy.spatial import cKDTree

import shape


def errors_mm(points_B: np.ndarray, truth_B: np.ndarray) -> np.ndarray:
    """Return (curve, pointwise, base, tip) errors in mm of reconstructed points against a true centreline."""
    f = interp1d(np.linspace(0.0, 1.0, len(truth_B)), truth_B, axis=0)
    d, _ = cKDTree(f(np.linspace(0.0, 1.0, 4000))).query(points_B)
    pw = np.linalg.norm(points_B - f(np.linspace(0.0, 1.0, len(points_B))), axis=1)
    return 1e3 * np.array([d.mean(), pw.mean(), np.linalg.norm(points_B[0] - truth_B[0]),
                           np.linalg.norm(points_B[-1] - truth_B[-1])])


class Rig:
    """Calibration of a dataset in the forms the shape module takes."""

    def __init__(self, meta: dict):
        cam = meta["camera"]
        self.K = np.asarray(cam["K"], float)
        self.R = np.asarray(cam["R_CB"], float)
        self.t = np.asarray(cam["t_CB"], float)
        self.plane = shape.plane_to_camera(meta["plane"]["point"], meta["plane"]["normal"], self.R, self.t)
        self.base_uv = shape.base_pixel(self.K, self.R, self.t)
        self.radius = float(meta["robot"]["radius"])
        self.length = float(meta["robot"]["length"])

    def reconstruct(self, mask, depth, K=None, n_points=50):
        """Reconstruction (testbed conventions: round tip cap, plate plane known)."""
        return shape.reconstruct(mask, depth, self.K if K is None else K, self.base_uv, self.radius, n_points,
                                 rod_length=self.length, tip_cap="round", plane=self.plane)

    def align(self, rel, mask):
        """Metric depth from relative inverse depth with the plate-plane and base anchors."""
        return shape.align_relative_depth(rel, mask, self.K, plane=self.plane, R_CB=self.R, t_CB=self.t,
                                          rod_radius=self.radius)


def frames_of(ds, n_frames: int, seed: int = 0):
    """Yield (sequence, frame index) pairs: up to n_frames spread over the test split (then all)."""
    seqs = ds.split("test") or list(ds)
    per = max(1, int(np.ceil(n_frames / len(seqs))))
    out = []
    for seq in seqs:
        idx = np.linspace(0, len(seq) - 1, min(per, len(seq))).round().astype(int)
        out += [(seq, int(i)) for i in np.unique(idx)]
    return out[:n_frames]


def summarise(name: str, rows: list, fails: int) -> None:
    """Print mean and 95th percentile of the error columns."""
    if not rows:
        print(f"  {name:34s} no successful frames ({fails} failed)")
        return
    a = np.array(rows)
    mean, p95 = a.mean(0), np.percentile(a, 95, axis=0)
    print(f"  {name:34s} curve {mean[0]:5.2f} | pointwise {mean[1]:5.2f} | base {mean[2]:5.2f} (p95 {p95[2]:5.2f})"
          f" | tip {mean[3]:5.2f} (p95 {p95[3]:5.2f}) mm   n={len(a)} failed={fails}")


def accuracy(ds, rig: Rig, frames) -> dict:
    """Accuracy of four input combinations on dataset frames; returns the reconstructions of the oracle run."""
    modes = {
        "oracle mask + oracle depth": lambda s, i: (s["mask"][i], s["depth"][i]),
        "oracle mask + relative depth": lambda s, i: (s["mask"][i], rig.align(s["depth_relative"][i], s["mask"][i])),
        "noisy mask + oracle depth": lambda s, i: (s["mask_noisy"][i], s["depth"][i]),
        "classical mask + oracle depth": lambda s, i: (shape.segment(s["rgb"][i]), s["depth"][i]),
        "noisy mask + relative depth": lambda s, i: (s["mask_noisy"][i],
                                                     rig.align(s["depth_relative"][i], s["mask_noisy"][i])),
    }
    kept = {}
    for name, inputs in modes.items():
        rows, fails, contact_rows = [], 0, []
        for seq, i in frames:
            if name.split()[0] != "oracle" and name.endswith("relative depth") and "depth_relative" not in seq:
                continue
            try:
                mask, depth = inputs(seq, i)
                rec = rig.reconstruct(mask, depth)
            except ValueError:
                fails += 1
                continue
            e = errors_mm(rec.to_base(rig.R, rig.t), seq["centreline"][i])
            rows.append(e)
            if seq["contact"][i]:
                contact_rows.append(e)
            if name.startswith("oracle mask + oracle"):
                kept[(seq.name, i)] = rec
        summarise(name, rows, fails)
        if name.startswith("oracle mask + oracle") and contact_rows:
            summarise("  (frames in contact only)", contact_rows, 0)
    return kept


def full_size(ds, frames, width=640, height=480, repeats=15):
    """Re-render frames at width x height with the testbed renderer; print accuracy and ms per frame."""
    from testbed.degrade import RelativeDepth
    from testbed.render import Renderer
    from testbed.rig import default_rig
    rig_tb = default_rig(width, height)
    cam = rig_tb.camera
    meta = {"camera": {"K": cam.K, "R_CB": cam.R_CB, "t_CB": cam.t_CB}, "plane": ds.meta["plane"],
            "robot": ds.meta["robot"]}
    if not np.allclose(np.asarray(ds.meta["plane"]["point"]), rig_tb.plane_point):
        print("  (dataset plate differs from the default rig: full-size figures use the default rig's plate)")
        meta["plane"] = rig_tb.plane()
    rig = Rig(meta)
    renderer = Renderer(cam, rig_tb.scene(), rod_radius=rig.radius, rng=np.random.default_rng(1))
    rel_model = RelativeDepth(np.random.default_rng(2), height, width)
    rng = np.random.default_rng(3)
    rows, rows_rel, wall, cpu, renders = [], [], [], [], []
    for seq, i in frames:
        truth = seq["centreline"][i]
        rgb, depth, mask = renderer.render(truth, rng)
        renders.append((mask, depth))
        try:
            rec = rig.reconstruct(mask, depth)
            rows.append(errors_mm(rec.to_base(rig.R, rig.t), truth))
            rel = rel_model(depth)
            rec = rig.reconstruct(mask, rig.align(rel, mask))
            rows_rel.append(errors_mm(rec.to_base(rig.R, rig.t), truth))
        except ValueError:
            pass
    summarise(f"{width}x{height} oracle mask + depth", rows, len(frames) - len(rows))
    summarise(f"{width}x{height} oracle mask + relative", rows_rel, len(frames) - len(rows_rel))
    for mask, depth in renders[: max(1, min(len(renders), 8))]:
        rig.reconstruct(mask, depth)
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            rig.reconstruct(mask, depth)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
    print(f"  speed {width}x{height} mask+depth -> centreline: median {1e3 * np.median(wall):.1f} ms wall, "
          f"{1e3 * np.median(cpu):.1f} ms CPU (p90 wall {1e3 * np.percentile(wall, 90):.1f} ms; "
          f"{len(wall)} runs; DNN inference excluded)")
    seg_t = []
    rgb, _, _ = renderer.render(frames[0][0]["centreline"][frames[0][1]], rng)
    for _ in range(10):
        w0 = time.perf_counter()
        shape.segment(rgb)
        seg_t.append(time.perf_counter() - w0)
    print(f"  classical segmentation {width}x{height}: median {1e3 * np.median(seg_t):.1f} ms")


def end_to_end(ds, rig: Rig, frames, kept: dict) -> None:
    """Force error of cosserat.estimate_tip_force on reconstructed vs true centrelines."""
    import cosserat
    robot = cosserat.TendonRobot.from_dict(ds.meta["robot"])
    err_rec, err_true, times, fmag, nconv, lat, ax = [], [], [], [], 0, [], []
    for seq, i in frames:
        rec = kept.get((seq.name, i))
        if rec is None:
            continue
        tau = seq["tension"][i]
        f_true = seq["force"][i]
        pts = rec.to_base(rig.R, rig.t)
        w0 = time.perf_counter()
        est = cosserat.estimate_tip_force(robot, tau, pts)
        times.append(time.perf_counter() - w0)
        truth = seq["centreline"][i]
        ref = cosserat.estimate_tip_force(robot, tau, truth)
        nconv += int(est.converged)
        err_rec.append(np.linalg.norm(est.force - f_true))
        tangent = truth[-1] - truth[-2]
        tangent /= np.linalg.norm(tangent)
        d = est.force - f_true
        ax.append(abs(d @ tangent))
        lat.append(np.linalg.norm(d - (d @ tangent) * tangent))
        err_true.append(np.linalg.norm(ref.force - f_true))
        fmag.append(np.linalg.norm(f_true))
    if not err_rec:
        print("  no frames")
        return
    fmax = max(max(fmag), 1e-9)
    print(f"  frames {len(err_rec)} (converged {nconv}); |F| max {fmax:.3f} N; mean |F| {np.mean(fmag):.3f} N")
    print(f"  |F_est - F| from reconstructed centreline: mean {np.mean(err_rec):.3f} N, median "
          f"{np.median(err_rec):.3f} N (MRE {100 * np.mean(err_rec) / fmax:.1f} % of Fmax)")
    print(f"    split at the tip: along the tip tangent (axial) mean {np.mean(ax):.3f} N, across it (lateral) "
          f"mean {np.mean(lat):.3f} N")
    print(f"  |F_est - F| from the true centreline:      mean {np.mean(err_true):.3f} N, median "
          f"{np.median(err_true):.3f} N (MRE {100 * np.mean(err_true) / fmax:.1f} % of Fmax)")
    print(f"  estimator time per frame (cold): median {1e3 * np.median(times):.0f} ms")


def main(argv=None) -> int:
    """Run the benchmark; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="testbed dataset folder (default: testbed.default_dataset)")
    ap.add_argument("--quick", action="store_true", help="fewer frames (and the quick default dataset)")
    ap.add_argument("--frames", type=int, default=None, help="frames for the accuracy figures")
    ap.add_argument("--force-frames", type=int, default=None, help="frames for the end-to-end force figure")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", RuntimeWarning)
    import rigdata
    data = args.data or rigdata.default_dataset(quick=args.quick)
    ds = rigdata.load_dataset(data)
    rig = Rig(ds.meta)
    n = args.frames or (20 if args.quick else 120)
    frames = frames_of(ds, n)
    print(f"shape benchmark on {data} ({len(frames)} frames, {ds.meta['camera']['width']}x"
          f"{ds.meta['camera']['height']})")
    print("accuracy, dataset resolution:")
    kept = accuracy(ds, rig, frames)
    print("accuracy and speed, full resolution (testbed renderer, same centrelines):")
    full_size(ds, frames[: (6 if args.quick else 30)])
    print("end to end: reconstructed centreline -> cosserat.estimate_tip_force:")
    nf = args.force_frames or (4 if args.quick else 20)
    end_to_end(ds, rig, frames[:: max(1, len(frames) // nf)][:nf], kept)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
