"""A live loop with the calibrated monocular sensor: calibrate once, save, load, then force per frame.

    python examples/live_loop.py [--data DIR] [--model cosserat|pcc|prbm] [--sensor FILE] [--sequences N]

Calibrates a :class:`softforce.Sensor` on the dataset's training split (frames of known load; the default is
the small default testbed dataset), saves it to ``--sensor`` and loads it back, then replays the test
sequences frame by frame as a live rig would deliver them (camera frame, depth, PWM, time) and prints each
frame's tip force with its 2σ, and at the end the frames per second and the |F| error.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import softforce
from softforce.replay import frames


def main(argv=None) -> int:
    """Run the loop; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="dataset folder (default: the quick default testbed dataset)")
    ap.add_argument("--model", default="cosserat", choices=("cosserat", "pcc", "prbm"))
    ap.add_argument("--sensor", default=None, help="sensor file to write and read (default: a temporary file)")
    ap.add_argument("--sequences", type=int, default=2, help="test sequences to replay (default 2)")
    ap.add_argument("--quick", action="store_true", help="calibrate on fewer frames (as compare.run --quick)")
    a = ap.parse_args(argv)
    if a.data is None:
        import rigdata
        a.data = rigdata.default_dataset(quick=True, progress=False)
    ds = softforce.load_dataset(a.data)
    t0 = time.perf_counter()
    sensor = softforce.calibrate(ds, model=a.model, quick=a.quick)
    print(f"calibrated {a.model} on {len(ds.split('train'))} training sequences in {time.perf_counter() - t0:.1f} s: "
          f"Young's modulus {sensor.robot.youngs_modulus / 1e6:.3g} MPa ± {100 * sensor.stats.force_scale_std:.2g} %"
          f"{'' if not sensor.uncertainty_note else ' (' + sensor.uncertainty_note + ')'}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(a.sensor) if a.sensor else Path(tmp) / "rig.sensor"
        sensor.save(path)
        sensor = softforce.load(path)
        print(f"saved and loaded {path}")
    errors, true_norm, spent, n = [], [], 0.0, 0
    for seq in ds.split("test")[: a.sequences]:
        sensor.reset()                                   # a new sequence: PWM map state and warm start cleared
        forces = np.asarray(seq["force"], float)
        for k, frame in enumerate(frames(seq, sensor.depth_kind)):
            t1 = time.perf_counter()
            est = sensor.estimate(frame)
            spent += time.perf_counter() - t1
            n += 1
            if not est.converged:
                print(f"{seq.name} {k:3d}  no trusted estimate: {est.message}")
                continue
            f, s = est.force, 2 * est.std
            print(f"{seq.name} {k:3d}  F = ({f[0]:+.3f} ± {s[0]:.3f}, {f[1]:+.3f} ± {s[1]:.3f}, "
                  f"{f[2]:+.3f} ± {s[2]:.3f}) N   true ({forces[k][0]:+.3f}, {forces[k][1]:+.3f}, {forces[k][2]:+.3f})")
            errors.append(abs(np.linalg.norm(f) - np.linalg.norm(forces[k])))
            true_norm.append(np.linalg.norm(forces[k]))
    fmax = max(true_norm) if true_norm else float("nan")
    print(f"{n} frames in {spent:.2f} s: {n / max(spent, 1e-9):.1f} frames/s (reconstruction included); "
          f"|F| mean error {100 * np.mean(errors) / fmax:.2f} % of Fmax {fmax:.3f} N over {len(errors)} trusted frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
