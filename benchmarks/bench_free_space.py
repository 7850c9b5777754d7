"""Free space, shape only: the calibrated Cosserat pipeline on a second-source rig whose free tip carries loads.

``python benchmarks/bench_free_space.py [--data DIR] [--true-tensions]`` generates the ``free400`` rig of
``testbed.second_source`` (independent renderer, rod off its datasheet, loads hung on a free tip; 15 x 20
frames, seed 3, about a minute) unless ``--data`` names one, calibrates the rig model and its error model on
``--frames`` known-load training frames through the library (``softforce.calibrate``: the public noise
measurement, the coverage check cross-validated over the training sequences), estimates every test frame
warm-started along its sequence (``softforce.Sensor``), and prints the force error split at the true tip
tangent (the perpendicular part as % of Fmax), how often the tangential part and each force component lie
within the reported 2σ (and how many lie beyond 3σ), and the reconstruction's time per frame (the end-face fit
included).
``--true-tensions`` feeds the recorded tensions instead of the calibrated PWM map.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import rigdata
from _calibrated import calibrated
from softforce.replay import frames


def split_errors(est_force, covariance, force, tangent) -> tuple[float, float, float]:
    """(3,) estimate, (3, 3) covariance, (3,) true force N, (3,) unit tip tangent -> (perpendicular error N,
    tangential error N, tangential std N)."""
    e = np.asarray(est_force, float) - np.asarray(force, float)
    t = np.asarray(tangent, float)
    et = float(e @ t)
    return float(np.linalg.norm(e - et * t)), et, float(np.sqrt(t @ np.asarray(covariance, float) @ t))


def main(argv=None) -> int:
    """Run the check and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="a free-space rig folder (default: generate free400)")
    ap.add_argument("--true-tensions", action="store_true", help="the recorded tensions, not the PWM map")
    ap.add_argument("--frames", type=int, default=20, help="known-load training frames the calibration and the "
                    "noise measurement use (default 20; the coverage check is then cross-validated)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        data = a.data
        if data is None:
            from testbed.second_source import write_rig
            data = Path(tmp) / "free400"
            t0 = time.perf_counter()
            write_rig(data, "free400", 15, 20, seed=3)
            print(f"generated free400 (15 x 20 frames) in {time.perf_counter() - t0:.0f} s")
        ds = rigdata.load_dataset(data)
        t0 = time.perf_counter()
        sensor = calibrated(ds, frames={"free": a.frames, "contact": a.frames, "check": 0})
        rec = sensor.record["error_model"]
        print(f"calibration {time.perf_counter() - t0:.0f} s on {a.frames} known-load frames: modulus "
              f"{sensor.robot.youngs_modulus / 1e6:.3f} MPa ± {100 * rec['force_scale_std']:.2g} % ({rec['force_scale_std_from']}; "
              f"declared {ds.meta['robot']['youngs_modulus'] / 1e6:.3f}), "
              f"sigma x{rec['std_scale']:.3g} ({rec['check']}), {rec['noise_form']} noise std along the rod"
              f"{'; ' + sensor.uncertainty_note if sensor.uncertainty_note else ''}")
        perp, tang, ok, loads, rec_s, within, beyond3 = [], [], [], [], [], [], []
        for seq in ds.split("test"):
            sensor.reset()
            tau_true = np.asarray(seq["tension"], float)
            for k, frame in enumerate(frames(seq, sensor.depth_kind)):
                est = sensor.estimate(frame, tensions=tau_true[k] if a.true_tensions else None)
                rec_s.append(sensor.seconds["reconstruction"])
                if not est.converged:
                    continue
                c = np.asarray(seq["centreline"][k], float)
                t = c[-1] - c[-3]
                p, et, st = split_errors(est.force, est.covariance, seq["force"][k], t / np.linalg.norm(t))
                perp.append(p)
                tang.append(abs(et))
                ok.append(abs(et) <= 2.0 * st)
                within.extend(np.abs(est.force - seq["force"][k]) <= 2.0 * est.std)
                beyond3.extend(np.abs(est.force - seq["force"][k]) > 3.0 * est.std)
                loads.append(float(np.linalg.norm(seq["force"][k])))
    fmax = max(loads)
    print(f"{'true tensions' if a.true_tensions else 'calibrated PWM map'}: {len(perp)} test frames, "
          f"Fmax {fmax:.2f} N")
    print(f"  perpendicular to the tip tangent: {100 * np.mean(perp) / fmax:.2f} % of Fmax "
          f"(p90 {100 * np.percentile(perp, 90) / fmax:.1f} %)")
    print(f"  along it: |error| {100 * np.mean(tang) / fmax:.1f} % of Fmax, within the reported 2 sigma "
          f"{np.mean(ok):.2f}")
    print(f"  force components within the reported 2 sigma: {np.mean(within):.2f} (beyond 3 sigma: "
          f"{int(np.sum(beyond3))} of {len(beyond3)}; a Gaussian puts 0.3 % there)")
    print(f"  reconstruction (end-face fit included): {1e3 * np.median(rec_s):.1f} ms per frame median, "
          f"{1e3 * np.mean(rec_s):.1f} mean")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
