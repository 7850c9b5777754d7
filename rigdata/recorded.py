"""Recorded-real dataset folders (docs/conventions.md "Recorded datasets"): loader and exporter.

::

    DATASET/
      calibration.json      {"K", "R_CB", "t_CB", "robot", "plane" (optional), "pwm_max" (optional),
                             "tip_cap": "flat" | "round" (optional, default "flat"),
                             "pwm_hold": "linear" | "previous" | "current" (optional, default "linear":
                             what the drive did between two logged PWM samples, cosserat.PWMTensionMap),
                             "depth_kind": "metric" | "relative_inverse" (optional, default "metric"),
                             "mask_label": integer or [R, G, B] (optional: the rod's label / colour),
                             "true_robot" (optional: a generated rig's true values, diagnostics only)}
      split.json            {"train": [...], "test": [...]} (optional; otherwise 80/20 by sorted name)
      sequences/<name>/
        frames.csv          frame, time, pwm_0 ... pwm_{n-1}, fx, fy, fz [, tension_0 ...] [, contact] [, exclude]
        rgb/000000.png ...  8-bit RGB, one per kept row (file name = the row's frame number, 6 digits)
        depth/000000.npy    (optional) depth_kind "metric": float metric z-depth, or depth/000000.png 16-bit
                            millimetres; "relative_inverse": 8- or 16-bit PNG or float .npy, larger = nearer
        mask/000000.png     (optional) 8-bit (or 1-bit), rod > 127, or a 0/1 mask (rod = 1); or a label /
                            colour segment image whose rod pixels carry mask_label
        centreline.npy      (optional) (T, K, 3) float true centreline in B (simulated rigs; diagnostics only)

Forces are the tip force in B. Without a ``contact`` column, contact = |F| > ``CONTACT_THRESHOLD``.
Without ``pwm_max`` in the calibration, meta["pwm_max"] is the largest |PWM| found in the data.
Relative depth (testbed.encodings) is the sequence key "depth_relative" (a PNG scaled to 0 … 1, a .npy as
stored), never "depth": it is aligned to metres by the depth backends (compare.views). meta["depth_kind"] is
always set. Missing depth/mask come from the backends given to ``load_dataset`` (else the keys are absent). Rows with
``exclude`` = 1 are dropped (counted in meta["excluded_frames"]). The folder is validated before anything
is computed: see :mod:`testbed.validate`.
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .dataset import CONTACT_THRESHOLD, Dataset, Sequence, meta_to_numpy
from .encodings import (DEPTH_ENCODINGS, MASK_ENCODINGS, decode_mask, default_mask_label, depth_kind_of,
                        read_mask, relative_from_png, write_depth, write_mask)
from .storage import DatasetError

# testbed.validate is imported where it is used: `python -m testbed.validate` must be able to run it as a script

__all__ = ["load_recorded", "write_recorded", "write_sequence", "CONTACT_THRESHOLD"]


def _imread(path: Path, flags: int) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DatasetError(f"{path}: missing or unreadable image (corrupt PNG data?)")
    return img


class RecordedSequence(Sequence):
    """One validated sequences/<name>/ folder (a testbed.validate.RecordedSequenceInfo): CSV arrays from
    validation, images read on first access.

    Every image read is checked again (size, dtype, depth units), so a file changed after validation still
    fails with an error naming it instead of returning wrong numbers.
    """

    def __init__(self, info, size: tuple[int, int], depth_backend: Callable | None,
                 mask_backend: Callable | None, depth_kind: str = "metric", mask_label=None):
        self.folder = Path(info.folder)
        self._info = info
        self._size = size                        # (width, height)
        self._arrays = info.arrays
        self._frames = list(info.frames)
        self._depth_backend, self._mask_backend = depth_backend, mask_backend
        self._relative, self._mask_label = depth_kind == "relative_inverse", mask_label
        keys = list(self._arrays) + ["rgb"]
        if info.depth and self._relative:
            keys.append("depth_relative")
        elif info.depth or depth_backend is not None:
            keys.append("depth")
        if info.mask or mask_backend is not None:
            keys.append("mask")
        if info.centreline:
            keys.append("centreline")
        attrs = {"source": str(self.folder), "excluded_frames": list(info.excluded)}
        super().__init__(self.folder.name, len(self._frames), tuple(sorted(keys)), attrs)

    def _shape_ok(self, path: Path, img: np.ndarray, what: str) -> np.ndarray:
        w, h = self._size
        if img.shape[:2] != (h, w):
            raise DatasetError(f"{path}: {what} is {img.shape[1]}x{img.shape[0]} pixels, the dataset's {w}x{h}")
        return img

    def _from_backend(self, name: str, backend: Callable, frame: str) -> np.ndarray:
        """A backend's depth (H, W) float32 m or mask (H, W) bool for a frame, checked: DatasetError naming it."""
        out = backend(self._rgb(frame))
        w, h = self._size
        where = f"{self.folder}: frame {frame}: {name}"
        if out is None or not hasattr(out, "shape") or np.shape(out) != (h, w):
            raise DatasetError(f"{where} returned {type(out).__name__} of shape {np.shape(out)}, not the "
                               f"dataset's (H, W) = ({h}, {w}) image")
        arr = np.asarray(out)
        if name == "mask_backend":
            if arr.dtype != bool and not (np.issubdtype(arr.dtype, np.integer) and set(np.unique(arr)) <= {0, 1}):
                raise DatasetError(f"{where} must return a bool (H, W) mask, got dtype {arr.dtype}")
            return arr.astype(bool)
        if not np.issubdtype(arr.dtype, np.floating):
            raise DatasetError(f"{where} must return float z-depth in metres, got dtype {arr.dtype}")
        return arr.astype(np.float32)

    def _rgb(self, frame: str) -> np.ndarray:
        path = self.folder / "rgb" / f"{frame}.png"
        img = _imread(path, cv2.IMREAD_COLOR)
        return cv2.cvtColor(self._shape_ok(path, img, "rgb image"), cv2.COLOR_BGR2RGB)

    def _depth_relative(self, frame: str) -> np.ndarray:
        from .validate import read_depth_npy
        ext = self._info.depth_ext.get(frame)
        path = self.folder / "depth" / f"{frame}{ext}"
        if ext == ".npy":
            d = read_depth_npy(path)
        else:
            img = _imread(path, cv2.IMREAD_UNCHANGED)
            if img.dtype not in (np.uint8, np.uint16) or img.ndim != 2:
                raise DatasetError(f"{path}: relative depth PNG must be 8- or 16-bit grayscale, got {img.dtype} "
                                   f"with shape {img.shape}")
            d = relative_from_png(img)
        return self._shape_ok(path, d, "depth image")

    def _depth(self, frame: str) -> np.ndarray:
        from .validate import check_depth_units, read_depth_npy
        ext = self._info.depth_ext.get(frame)
        if self._relative and ext is not None:
            raise DatasetError(f"{self.folder / 'depth'}: holds relative depth (depth_kind relative_inverse), "
                               "not metres: read depth_relative and align it")
        if ext == ".npy":
            path = self.folder / "depth" / f"{frame}.npy"
            d = read_depth_npy(path)
        elif ext == ".png":
            path = self.folder / "depth" / f"{frame}.png"
            img = _imread(path, cv2.IMREAD_UNCHANGED)
            if img.dtype != np.uint16 or img.ndim != 2:
                raise DatasetError(f"{path}: depth PNG must be 16-bit grayscale millimetres, got {img.dtype} "
                                   f"with shape {img.shape}")
            d = img.astype(np.float32) / 1000.0
        elif self._depth_backend is not None:
            return self._from_backend("depth_backend", self._depth_backend, frame)
        else:
            raise DatasetError(f"{self.folder / 'depth'}: no depth for frame {frame} and no depth backend")
        self._shape_ok(path, d, "depth image")
        why = check_depth_units(path, d)
        if why and not why.startswith("no finite"):
            raise DatasetError(f"{path}: {why}")
        return d

    def _mask(self, frame: str) -> np.ndarray:
        path = self.folder / "mask" / f"{frame}.png"
        if self._info.mask:
            if not path.is_file():
                raise DatasetError(f"{path}: missing mask frame")
            try:
                img = read_mask(path, self._mask_label)
            except OSError as e:
                raise DatasetError(f"{path}: unreadable mask image ({e})") from None
            return decode_mask(self._shape_ok(path, img, "mask"), self._mask_label)
        if self._mask_backend is not None:
            return self._from_backend("mask_backend", self._mask_backend, frame)
        raise DatasetError(f"{path}: missing mask frame and no mask backend")

    def _centreline(self) -> np.ndarray:
        path = self.folder / "centreline.npy"
        try:
            c = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as e:
            raise DatasetError(f"{path}: corrupt centreline file ({e})") from None
        n_rows = len(self._frames) + len(self._info.excluded)
        if c.ndim != 3 or c.shape[0] != n_rows or c.shape[2] != 3:
            raise DatasetError(f"{path}: centreline must be (T={n_rows}, K, 3), got {c.shape}")
        return c[self._info.rows].astype(float)

    def _load(self, key: str, frames=slice(None)) -> np.ndarray:
        if key in self._arrays:
            return self._arrays[key][frames].copy()
        if key == "centreline":
            return self._centreline()[frames]
        names = np.asarray(self._frames)[frames]
        one = names.ndim == 0
        reader = {"rgb": self._rgb, "depth": self._depth, "depth_relative": self._depth_relative,
                  "mask": self._mask}[key]
        imgs = [reader(str(f)) for f in np.atleast_1d(names)]
        shapes = {im.shape[:2] for im in imgs}
        if len(shapes) > 1:
            raise DatasetError(f"{self.folder}: {key} frames have different sizes {sorted(shapes)}")
        out = np.stack(imgs) if imgs else np.zeros((0,) + (self._size[1], self._size[0]))
        return out[0] if one else out


def load_recorded(root, depth_backend: Callable | None = None, mask_backend: Callable | None = None,
                  validate: bool | str = True) -> Dataset:
    """Open a recorded folder (layout above) as a lazy Dataset with the testbed's meta keys.

    The folder is validated first (:func:`testbed.validate.validate_recorded`): calibration, frames.csv,
    split.json always; every image file's header with ``validate=True`` (default), every image decoded with
    ``validate="full"``, no image files with ``validate=False``. One DatasetError lists every problem.
    """
    root = Path(root)
    if validate not in (True, False, "full"):
        raise ValueError(f"validate must be True, False or 'full', got {validate!r}")
    from .validate import validate_recorded
    info = validate_recorded(root, images=validate)
    calib = info.calibration
    names = sorted(info.sequences)
    size = (info.width, info.height)
    meta = {"format": "recorded", "source": str(root), "robot": dict(calib["robot"]),
            "camera": {"K": calib["K"], "R_CB": calib["R_CB"], "t_CB": calib["t_CB"], "width": info.width,
                       "height": info.height},
            "pwm_max": float(calib["pwm_max"]), "split": info.split, "names": names, "n_sequences": len(names),
            "tip_cap": calib.get("tip_cap", "flat"), "depth_kind": calib.get("depth_kind", "metric"),
            "excluded_frames": {n: s.excluded for n, s in info.sequences.items() if s.excluded},
            "n_excluded_frames": sum(len(s.excluded) for s in info.sequences.values())}
    if "plane" in calib:
        meta["plane"] = dict(calib["plane"])
    if "true_robot" in calib:
        meta["true_robot"] = dict(calib["true_robot"])
    if "pwm_hold" in calib:
        meta["pwm_hold"] = str(calib["pwm_hold"])
    mask_label = calib.get("mask_label")
    if mask_label is not None:
        meta["mask_label"] = mask_label
    meta_to_numpy(meta)
    return Dataset(meta, names, lambda n: RecordedSequence(info.sequences[n], size, depth_backend, mask_backend,
                                                           meta["depth_kind"], mask_label), root)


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
             "tip_cap": meta.get("tip_cap", "flat"), "depth_kind": meta.get("depth_kind", "metric")}
    for k in ("true_robot", "pwm_hold", "mask_label"):
        if meta.get(k) is not None:
            calib[k] = meta[k]
    if "plane" in meta:
        pl = meta["plane"]
        calib["plane"] = {"point": np.asarray(pl["point"]).tolist(), "normal": np.asarray(pl["normal"]).tolist(),
                          "friction": float(pl["friction"])}
    return calib


_LEGACY_DEPTH = {"npy": "metric", "png": "metric-png"}


def write_recorded(ds: Dataset, out, names: list[str] | None = None, depth: str = "metric", mask: str = "true",
                   mask_encoding: str = "255", with_tension: bool = True, with_centreline: bool = True,
                   relative_from: str = "auto", seed: int = 0, with_mask: bool | None = None) -> Path:
    """Export sequences of a Dataset (testbed or recorded) to the recorded folder layout at ``out``; returns
    ``out``, where ``export.json`` says what was written (encodings and their sources).

    depth: an encoding of testbed.encodings.DEPTH_ENCODINGS ("metric", "metric-png", "relative8",
    "relative16", "relative-npy"; "npy" / "png" are "metric" / "metric-png") or "none". Metric encodings
    write the dataset's metric depth. Relative ones write, with ``relative_from`` "auto", the dataset's own
    monocular relative depth (the testbed's ``depth_relative``) where it has one, else
    (``relative_from="model"`` always) testbed.monodepth.MonocularDepthModel applied to the metric depth and
    true mask (``seed``). mask: "true", "noisy" (the testbed's FCN-like ``mask_noisy``) or "none", stored as
    ``mask_encoding`` ("255", "01", "label", "colour"). Ground-truth tensions and centrelines (diagnostics)
    only when asked. ``out`` must be new or empty (an existing dataset is never overwritten).
    """
    import json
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
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out} exists and is not an empty folder: write_recorded writes a new dataset folder "
                         "and never overwrites one")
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
    mask_key = {"true": "mask", "noisy": "mask_noisy", "none": None}[mask]
    if mask_key is not None and mask_key not in keys:
        raise ValueError(f"mask {mask!r}: the dataset has no {mask_key!r} (noisy masks are the testbed's "
                         "mask_noisy)")
    (out / "sequences").mkdir(parents=True, exist_ok=True)
    meta = dict(ds.meta)
    if kind is not None:
        meta["depth_kind"] = kind
    meta.pop("mask_label", None)
    if mask_key is not None and default_mask_label(mask_encoding) is not None:
        meta["mask_label"] = default_mask_label(mask_encoding)
    (out / "calibration.json").write_text(json.dumps(calibration_of(meta), indent=1))
    split = {k: [n for n in ds.meta["split"][k] if n in names] for k in ("train", "test")}
    (out / "split.json").write_text(json.dumps(split, indent=1))
    from .monodepth import MonocularDepthModel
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
            rgb = seq["rgb"]
            model = MonocularDepthModel.for_sequence(seed, name, *rgb.shape[1:3])
            d = np.stack([model(z, m) for z, m in zip(seq["depth"], seq["mask"])])
        elif kind is not None:
            d = seq["depth_relative"]
        m = None if mask_key is None else np.asarray(seq[mask_key], bool)
        other = None
        if m is not None and mask_encoding in ("label", "colour") and "depth" in seq:
            z = np.asarray(seq["depth"], float)          # a second class: the near half of the scene
            other = z < np.nanmedian(z, axis=(1, 2), keepdims=True)
        write_sequence(out / "sequences" / name, arrays, seq["rgb"], d, m, depth_encoding=depth,
                       mask_encoding=mask_encoding, other=other)
    source = ("none" if kind is None else "the dataset's metric depth" if kind == "metric" else
              f"testbed.monodepth.MonocularDepthModel of the metric depth (seed {seed})" if use_model else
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
