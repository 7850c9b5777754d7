"""The monocular physics pipeline per frame through the library: a softforce.Sensor on a live stream of frames.

``python benchmarks/bench_pipeline.py [--sequences N] [--quick] [--model cosserat|pcc|prbm] [--repeat K]`` calibrates a
Sensor on the default dataset's training split (as ``compare.run`` does), replays the first N test sequences
frame by frame (RGB, estimated mask, DPT-like relative depth, PWM, time) and times ``Sensor.estimate`` on
each: the depth alignment and reconstruction, and the estimate with the plate (two hypotheses) warm-started
along the sequence; and, separately, the estimate cold. Prints medians and means (ms) and the frames per
second. Figures are CPU time on one core (BLAS and OpenMP held to one thread; run it under
``taskset -c 0`` to pin the process); a loaded machine reads slower.
"""
from __future__ import annotations

import argparse
import os
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):   # one core, as the table says
    os.environ.setdefault(_var, "1")

import numpy as np

import rigdata
from _calibrated import calibrated
from softforce.replay import frames


def main(argv=None) -> int:
    """Run the benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=4, help="test sequences to time (default 4)")
    ap.add_argument("--quick", action="store_true", help="the quick default dataset")
    ap.add_argument("--model", default="cosserat", choices=("cosserat", "pcc", "prbm"))
    ap.add_argument("--repeat", type=int, default=0, help="further passes over the frames, timed whole (default 0)")
    a = ap.parse_args(argv)
    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:
        pass
    ds = rigdata.load_dataset(rigdata.default_dataset(quick=a.quick, progress=False))
    test = ds.split("test")[: a.sequences]
    t0 = time.perf_counter()
    sensor = calibrated(ds, quick=a.quick, model=a.model)
    t_cal = time.perf_counter() - t0
    times = {"frame": [], "reconstruct": [], "warm": [], "cold": []}
    _stream(sensor, test, times)
    for seq in test:
        state = None                         # the same frames, each estimated cold (reset: no warm start)
        for frame in frames(seq, sensor.depth_kind):
            tau, state = sensor.tension_map.step(state, frame["pwm"], frame["time"])
            sensor.reset()
            if sensor.estimate(frame, tensions=tau).converged:
                times["cold"].append(sensor.seconds["estimate"])
    ms = {k: 1e3 * np.asarray(v) for k, v in times.items()}
    print(f"softforce.Sensor ({a.model}), default testbed{' (quick)' if a.quick else ''} ({len(test)} test "
          f"sequences, {len(ms['frame'])} frames, {ds.meta['width']}x{ds.meta['height']}); calibration "
          f"{t_cal:.1f} s wall{'; ' + sensor.uncertainty_note if sensor.uncertainty_note else ''}")
    print(f"{'stage':36s}{'median ms':>11s}{'mean ms':>10s}")
    for name, label in (("reconstruct", "alignment + reconstruction (wall)"), ("warm", "estimate, warm (wall)"),
                        ("cold", "estimate, cold (wall)"), ("frame", "Sensor.estimate, whole frame (CPU)")):
        print(f"{label:36s}{np.median(ms[name]):11.2f}{np.mean(ms[name]):10.2f}")
    per_frame = np.mean(ms["frame"])
    print(f"pipeline (Sensor.estimate: align + reconstruct + warm estimate): {per_frame:.1f} ms CPU per frame = "
          f"{1e3 / per_frame:.0f} frames/s on one core")
    if a.repeat > 0:
        passes = [1e3 * _stream(sensor, test, {"frame": [], "reconstruct": [], "warm": []}) for _ in range(a.repeat)]
        print(f"{a.repeat} more passes, mean CPU ms per frame: {' '.join(f'{p:.1f}' for p in passes)}; median "
              f"{np.median(passes):.1f} ({1e3 / np.median(passes):.0f} frames/s), best {min(passes):.1f} "
              f"({1e3 / min(passes):.0f} frames/s)")
    return 0


def _stream(sensor, sequences, times: dict) -> float:
    """Stream the sequences through the sensor, each from a reset, appending to ``times`` each frame's CPU
    seconds ("frame"), its reconstruction's and its trusted warm estimate's wall seconds -> the mean of "frame"."""
    start = len(times["frame"])
    for seq in sequences:
        sensor.reset()
        for frame in frames(seq, sensor.depth_kind):
            c0 = time.process_time()
            est = sensor.estimate(frame)
            times["frame"].append(time.process_time() - c0)
            times["reconstruct"].append(sensor.seconds["reconstruction"])
            if est.converged and sensor.seconds["estimate"] > 0:
                times["warm"].append(sensor.seconds["estimate"])
    return float(np.mean(times["frame"][start:]))


if __name__ == "__main__":
    raise SystemExit(main())
