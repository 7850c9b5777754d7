"""A recorded sequence replayed as a live rig's stream of frames (what :meth:`softforce.Sensor.estimate` takes).

Each frame is a dict: "rgb" (H,W,3) uint8, "pwm" (n,), "time" s, "depth" (H,W) — the relative depth the
sequence holds ("depth_relative") for a sensor whose depth is relative, else its metric "depth" — and
"mask" (H,W) bool, the sequence's estimated mask ("mask_noisy", a testbed's segmentation network output)
or its "mask", when it has one (otherwise the sensor segments the RGB image itself).
"""
from __future__ import annotations

import numpy as np


def frames(seq, depth_kind: str = "metric"):
    """Yield the frames (dicts, see the module docstring) of a dataset sequence, in time order."""
    keys = set(seq.keys())
    depth_key = "depth_relative" if depth_kind == "relative_inverse" and "depth_relative" in keys else "depth"
    if depth_key not in keys:
        raise ValueError(f"sequence {seq.name} holds no {depth_key!r} frames for a sensor whose depth is {depth_kind}")
    mask_key = "mask_noisy" if "mask_noisy" in keys else "mask" if "mask" in keys else None
    pwm, t = np.asarray(seq["pwm"], float), np.asarray(seq["time"], float)
    for k in range(len(seq)):
        frame = {"rgb": seq.read("rgb", slice(k, k + 1))[0], "pwm": pwm[k], "time": float(t[k]),
                 "depth": seq.read(depth_key, slice(k, k + 1))[0]}
        if mask_key is not None:
            frame["mask"] = seq.read(mask_key, slice(k, k + 1))[0]
        yield frame
