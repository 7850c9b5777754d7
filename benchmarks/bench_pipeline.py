"""The monocular physics pipeline per frame: depth alignment, reconstruction, the calibrated estimator.

``python benchmarks/bench_pipeline.py [--sequences N] [--quick]`` calibrates the rig model on the default
dataset's training split (as ``compare.run`` does), then times every stage of every frame of the first N
test sequences: aligning the DPT-like relative depth (``shape.align_relative_depth``), reconstructing the
centreline (``shape.reconstruct``), and the Cosserat estimate with the plate (two hypotheses), warm-started
along the sequence and, separately, cold. Prints medians and means (ms) and the pipeline's frames per
second. Figures are CPU time on this machine (one core); a loaded machine reads slower.
"""
from __future__ import annotations

import argparse
import os
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):   # one core, as the table says
    os.environ.setdefault(_var, "1")

import numpy as np

import shape
import testbed
from _calibrated import calibrated
from compare import physics
from compare.method import RunConfig
from compare.views import alignment_anchors


def _cpu(fun):
    t0 = time.process_time()
    out = fun()
    return out, time.process_time() - t0


def main(argv=None) -> int:
    """Run the benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=4, help="test sequences to time (default 4)")
    ap.add_argument("--quick", action="store_true", help="the quick default dataset")
    a = ap.parse_args(argv)
    ds = testbed.load_dataset(testbed.default_dataset(quick=a.quick, progress=False))
    config = RunConfig(quick=a.quick, progress=False)
    test = ds.split("test")[: a.sequences]
    t0 = time.perf_counter()
    _, shared, est_fn, model = calibrated(ds, config)
    t_cal = time.perf_counter() - t0
    anchors = alignment_anchors(ds.meta)
    rig = shared.rig
    plate = model.plate or rig.plate
    kw = dict(noise=model.noise, prior=shared.prior, plate=plate, contact_probability=shared.contact_probability)
    times = {"align": [], "reconstruct": [], "warm": [], "cold": []}
    for seq in test:
        rel, masks = np.asarray(seq["depth_relative"], float), np.asarray(seq["mask_noisy"], bool)
        tau = shared.tension_map.tensions(np.asarray(seq["pwm"], float), np.asarray(seq["time"], float))
        prev = None
        for k in range(len(seq)):
            depth, dt = _cpu(lambda: shape.align_relative_depth(rel[k], masks[k], **anchors))
            times["align"].append(dt)
            try:
                (pts, obs, _), dt = _cpu(lambda: physics.reconstruct_points(masks[k], depth, rig))
            except ValueError:
                prev = None
                continue
            times["reconstruct"].append(dt)
            est, dt = _cpu(lambda: est_fn(shared.robot, tau[k], pts, prev, tip_observed=obs, **kw))
            if prev is not None:
                times["warm"].append(dt)
            prev = est if est.converged else None
            _, dt = _cpu(lambda: est_fn(shared.robot, tau[k], pts, None, tip_observed=obs, **kw))
            times["cold"].append(dt)
    ms = {k: 1e3 * np.asarray(v) for k, v in times.items()}
    print(f"monocular pipeline, default testbed ({len(test)} test sequences, {len(ms['align'])} frames, "
          f"{ds.meta['width']}x{ds.meta['height']}); calibration {t_cal:.1f} s wall")
    print(f"{'stage':28s}{'median ms':>11s}{'mean ms':>10s}")
    for name, label in (("align", "depth alignment"), ("reconstruct", "reconstruction"),
                        ("warm", "estimate, warm (2 hyp.)"), ("cold", "estimate, cold (2 hyp.)")):
        print(f"{label:28s}{np.median(ms[name]):11.2f}{np.mean(ms[name]):10.2f}")
    per_frame = np.mean(ms["align"]) + np.mean(ms["reconstruct"]) + np.mean(ms["warm"])
    print(f"pipeline (align + reconstruct + warm estimate): {per_frame:.1f} ms per frame = "
          f"{1e3 / per_frame:.0f} frames/s on one core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
