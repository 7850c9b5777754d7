"""Writing the recorded folder layout (:mod:`rigdata.recorded`): one sequence folder, a whole new folder, and
the export of any Dataset to it in any encoding of :mod:`rigdata.encodings`."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Callable, Iterable

import cv2
import numpy as np

from .dataset import Dataset
from .encodings import DEPTH_ENCODINGS, MASK_ENCODINGS, default_mask_label, depth_kind_of, write_depth, write_mask
from .geometry import DEFAULT_TIP_CAP

__all__ = ["write_sequence", "write_folder", "write_recorded", "calibration_of"]


def write_sequence(folder, arrays: dict, rgb: np.ndarray, depth: np.ndarray | None = None,
                   mask: np.ndarray | None = None, *, depth_encoding: str = "metric", mask_encoding: str = "255",
                   other: np.ndarray | None = None) -> Path:
    """Write one sequences/<name>/ folder: frames.csv from arrays (time, pwm, force, contact; tension and
    centreline when present), rgb (T, H, W, 3) uint8, depth (T, H, W) in the kind of ``depth_encoding``
    (metres, or relative inverse depth), mask (T, H, W) bool as ``mask_encoding`` (``other``: a second class
    for label / colour images). Returns the folder."""
    folder = Path(folder)
    for sub, present in (("rgb", True), ("depth", depth is not None), ("mask", mask is not None)):
        if present:
            (folder / sub).mkdir(parents=True, exist_ok=True)
    pwm = np.asarray(arrays["pwm"], float)
    n, T = pwm.shape[1], len(pwm)
    header = ["frame", "time"] + [f"pwm_{i}" for i in range(n)] + ["fx", "fy", "fz"]
    cols = [np.arange(T), arrays["time"], *pwm.T, *np.asarray(arrays["force"], float).T]
    if arrays.get("tension") is not None:
        header += [f"tension_{i}" for i in range(n)]
        cols += list(np.asarray(arrays["tension"], float).T)
    header.append("contact")
    cols.append(np.asarray(arrays["contact"]).astype(int))
    with open(folder / "frames.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for k, row in enumerate(np.stack([np.asarray(c, float) for c in cols], axis=1)):
            w.writerow([k] + [f"{v:.10g}" for v in row[1:-1]] + [int(row[-1])])
    if arrays.get("centreline") is not None:
        np.save(folder / "centreline.npy", np.asarray(arrays["centreline"], float))
    for k in range(T):
        name = f"{k:06d}"
        cv2.imwrite(str(folder / "rgb" / f"{name}.png"), cv2.cvtColor(np.asarray(rgb[k]), cv2.COLOR_RGB2BGR))
        if depth is not None:
            write_depth(folder / "depth", name, depth[k], depth_encoding)
        if mask is not None:
            write_mask(folder / "mask" / f"{name}.png", mask[k], mask_encoding,
                       None if other is None else other[k])
    return folder


def calibration_of(meta: dict) -> dict:
    """calibration.json's dict of a dataset's meta (camera, robot, plane, pwm_max, tip_cap, pwm_hold, true_robot,
    depth_kind, mask_label) as JSON values."""
    cam = meta["camera"]
    calib = {"K": np.asarray(cam["K"]).tolist(), "R_CB": np.asarray(cam["R_CB"]).tolist(),
             "t_CB": np.asarray(cam["t_CB"]).tolist(), "robot": meta["robot"], "pwm_max": meta.get("pwm_max"),
             "tip_cap": meta.get("tip_cap", DEFAULT_TIP_CAP), "depth_kind": meta.get("depth_kind", "metric")}
    for k in ("true_robot", "pwm_hold", "mask_label"):
        if meta.get(k) is not None:
            calib[k] = meta[k]
    if "plane" in meta:
        pl = meta["plane"]
        calib["plane"] = {"point": np.asarray(pl["point"]).tolist(), "normal": np.asarray(pl["normal"]).tolist(),
                          "friction": float(pl["friction"])}
    return calib


_LEGACY_DEPTH = {"npy": "metric", "png": "metric-png"}


def _new_folder(out) -> Path:
    """out as a Path; ValueError if it exists and is not an empty folder."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out} exists and is not an empty folder: a recorded dataset is written into a new "
                         "folder and never overwrites one")
    return out


def write_folder(out, calibration: dict, split: dict, sequences: Iterable, *, depth_encoding: str = "metric",
                 mask_encoding: str = "255") -> Path:
    """Write a new recorded folder at ``out`` -> ``out``: one sequences/<name>/ per item (name, arrays, rgb,
    depth, mask, other) of ``sequences`` (:func:`write_sequence`'s arguments; depth, mask and other may be
    None), then split.json and calibration.json (JSON dicts as given).

    ``out`` must be new or empty: an existing dataset is never overwritten. calibration.json is written last,
    so an interrupted write never leaves a folder that reads as a complete dataset.
    """
    out = _new_folder(out)
    (out / "sequences").mkdir(parents=True, exist_ok=True)
    for name, arrays, rgb, depth, mask, other in sequences:
        write_sequence(out / "sequences" / name, arrays, rgb, depth, mask, depth_encoding=depth_encoding,
                       mask_encoding=mask_encoding, other=other)
    (out / "split.json").write_text(json.dumps(split, indent=1))
    (out / "calibration.json").write_text(json.dumps(calibration, indent=1))
    return out


def write_recorded(ds: Dataset, out, names: list[str] | None = None, depth: str = "metric", mask: str = "true",
                   mask_encoding: str = "255", with_tension: bool = True, with_centreline: bool = True,
                   relative_from: str = "auto", *, relative_model: Callable | None = None,
                   with_mask: bool | None = None) -> Path:
    """Export sequences of a Dataset (testbed or recorded) to the recorded folder layout at ``out``; returns
    ``out``, where ``export.json`` says what was written (encodings and their sources).

    depth: an encoding of rigdata.encodings.DEPTH_ENCODINGS ("metric", "metric-png", "relative8",
    "relative16", "relative-npy"; "npy" / "png" are "metric" / "metric-png") or "none". Metric encodings
    write the dataset's metric depth. Relative ones write, with ``relative_from`` "auto", the dataset's own
    monocular relative depth (the testbed's ``depth_relative``) where it has one, else (``relative_from=
    "model"`` always) ``relative_model`` applied to the metric depth and true mask: a function (sequence name,
    height, width) -> model(depth (H, W) m, mask (H, W) bool) -> relative inverse depth (H, W), whose
    ``description`` attribute (if any) goes into export.json (``testbed.write_recorded`` passes the testbed's
    depth-network model). mask: "true", "noisy" (the testbed's FCN-like ``mask_noisy``) or "none", stored as
    ``mask_encoding`` ("255", "01", "label", "colour"). Ground-truth tensions and centrelines (diagnostics)
    are written wherever the dataset holds them, unless ``with_tension`` / ``with_centreline`` is False.
    ``out`` must be new or empty (an existing dataset is never overwritten).
    """
    depth = _LEGACY_DEPTH.get(depth, depth)
    if with_mask is not None:                        # older keyword: with_mask=False is mask="none"
        mask = mask if with_mask else "none"
    if depth != "none" and depth not in DEPTH_ENCODINGS:
        raise ValueError(f"depth must be one of {DEPTH_ENCODINGS} or 'none', got {depth!r}")
    if mask not in ("true", "noisy", "none"):
        raise ValueError(f"mask must be 'true', 'noisy' or 'none', got {mask!r}")
    if mask_encoding not in MASK_ENCODINGS:
        raise ValueError(f"mask_encoding must be one of {MASK_ENCODINGS}, got {mask_encoding!r}")
    if relative_from not in ("auto", "dataset", "model"):
        raise ValueError(f"relative_from must be 'auto', 'dataset' or 'model', got {relative_from!r}")
    out = _new_folder(out)                           # refused before anything is read
    names = list(ds.names if names is None else names)
    sample = ds[names[0]]
    keys = set(sample.keys())
    kind = depth_kind_of(depth) if depth != "none" else None
    if kind == "metric" and "depth" not in keys:
        raise ValueError(f"depth {depth!r}: the dataset has no metric depth (its depth_kind is "
                         f"{ds.meta.get('depth_kind', 'metric')!r}); export a relative encoding")
    use_model = kind == "relative_inverse" and (relative_from == "model" or (
        relative_from == "auto" and "depth_relative" not in keys))
    if kind == "relative_inverse" and not use_model and "depth_relative" not in keys:
        raise ValueError("relative_from='dataset': the dataset holds no relative depth (depth_relative)")
    if use_model and not {"depth", "mask"} <= keys:
        raise ValueError("relative depth from the depth-network model needs the dataset's metric depth and masks")
    if use_model and relative_model is None:
        raise ValueError("relative depth from a depth-network model: give relative_model (testbed.write_recorded "
                         "passes the testbed's), or export a dataset that holds relative depth")
    mask_key = {"true": "mask", "noisy": "mask_noisy", "none": None}[mask]
    if mask_key is not None and mask_key not in keys:
        raise ValueError(f"mask {mask!r}: the dataset has no {mask_key!r} (noisy masks are the testbed's "
                         "mask_noisy)")
    meta = dict(ds.meta)
    if kind is not None:
        meta["depth_kind"] = kind
    meta.pop("mask_label", None)
    if mask_key is not None and default_mask_label(mask_encoding) is not None:
        meta["mask_label"] = default_mask_label(mask_encoding)
    split = {k: [n for n in ds.meta["split"][k] if n in names] for k in ("train", "test")}

    def sequences():
        for name in names:
            seq = ds[name]
            arrays = {k: seq[k] for k in ("time", "pwm", "force", "contact")}
            if with_tension and "tension" in seq:
                arrays["tension"] = seq["tension"]
            if with_centreline and "centreline" in seq:
                arrays["centreline"] = seq["centreline"]
            d = None
            if kind == "metric":
                d = seq["depth"]
            elif use_model:
                model = relative_model(name, *seq["rgb"].shape[1:3])
                d = np.stack([model(z, m) for z, m in zip(seq["depth"], seq["mask"])])
            elif kind is not None:
                d = seq["depth_relative"]
            m = None if mask_key is None else np.asarray(seq[mask_key], bool)
            other = None
            if m is not None and mask_encoding in ("label", "colour") and "depth" in seq:
                z = np.asarray(seq["depth"], float)          # a second class: the near half of the scene
                other = z < np.nanmedian(z, axis=(1, 2), keepdims=True)
            yield name, arrays, seq["rgb"], d, m, other

    write_folder(out, calibration_of(meta), split, sequences(), depth_encoding=depth, mask_encoding=mask_encoding)
    source = ("none" if kind is None else "the dataset's metric depth" if kind == "metric" else
              getattr(relative_model, "description", f"{relative_model!r} of the metric depth") if use_model else
              "the dataset's monocular relative depth (depth_relative)")
    report = {"depth": {"encoding": depth, "depth_kind": kind, "source": source},
              "mask": {"view": mask, "encoding": mask_encoding if mask_key else None,
                       "mask_label": meta.get("mask_label"),
                       "source": {"mask": "the dataset's masks", "mask_noisy": "the testbed's FCN-like noisy masks",
                                  None: "none"}[mask_key]},
              "tension": bool(with_tension and "tension" in keys),
              "centreline": bool(with_centreline and "centreline" in keys),
              "sequences": len(names), "frames": int(sum(len(ds[n]) for n in names)),
              "source": str(getattr(ds, "root", ds.meta.get("source", "")))}
    (out / "export.json").write_text(json.dumps(report, indent=1))
    return out
