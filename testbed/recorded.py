"""Recorded-real dataset folders (CONVENTIONS.md "Recorded datasets"): loader and exporter.

::

    DATASET/
      calibration.json      {"K", "R_CB", "t_CB", "robot", "plane" (optional), "pwm_max" (optional),
                             "tip_cap": "flat" | "round" (optional, default "flat"),
                             "pwm_hold": "linear" | "previous" | "current" (optional, default "linear":
                             what the drive did between two logged PWM samples, cosserat.PWMTensionMap),
                             "true_robot" (optional: a generated rig's true values, diagnostics only)}
      split.json            {"train": [...], "test": [...]} (optional; otherwise 80/20 by sorted name)
      sequences/<name>/
        frames.csv          frame, time, pwm_0 ... pwm_{n-1}, fx, fy, fz [, tension_0 ...] [, contact] [, exclude]
        rgb/000000.png ...  8-bit RGB, one per kept row (file name = the row's frame number, 6 digits)
        depth/000000.npy    (optional) float metric z-depth; or depth/000000.png, 16-bit millimetres
        mask/000000.png     (optional) 8-bit (or 1-bit), rod > 127, or a 0/1 mask (rod = 1)
        centreline.npy      (optional) (T, K, 3) float true centreline in B (simulated rigs; diagnostics only)

Forces are the tip force in B. Without a ``contact`` column, contact = |F| > ``CONTACT_THRESHOLD``.
Without ``pwm_max`` in the calibration, meta["pwm_max"] is the largest |PWM| found in the data.
Missing depth/mask come from the backends given to ``load_dataset`` (else the keys are absent). Rows with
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
from .storage import DatasetError

# testbed.validate is imported where it is used: `python -m testbed.validate` must be able to run it as a script

__all__ = ["load_recorded", "write_recorded", "CONTACT_THRESHOLD"]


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
                 mask_backend: Callable | None):
        self.folder = Path(info.folder)
        self._info = info
        self._size = size                        # (width, height)
        self._arrays = info.arrays
        self._frames = list(info.frames)
        self._depth_backend, self._mask_backend = depth_backend, mask_backend
        keys = list(self._arrays) + ["rgb"]
        if info.depth or depth_backend is not None:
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

    def _depth(self, frame: str) -> np.ndarray:
        from .validate import check_depth_units, read_depth_npy
        ext = self._info.depth_ext.get(frame)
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
            img = self._shape_ok(path, _imread(path, cv2.IMREAD_GRAYSCALE), "mask")
            # 0/255 masks (rod > 127) and 0/1 masks (rod = 1) are both read right
            return img > (127 if img.max(initial=0) > 1 else 0)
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
        reader = {"rgb": self._rgb, "depth": self._depth, "mask": self._mask}[key]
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
            "tip_cap": calib.get("tip_cap", "flat"),
            "excluded_frames": {n: s.excluded for n, s in info.sequences.items() if s.excluded},
            "n_excluded_frames": sum(len(s.excluded) for s in info.sequences.values())}
    if "plane" in calib:
        meta["plane"] = dict(calib["plane"])
    if "true_robot" in calib:
        meta["true_robot"] = dict(calib["true_robot"])
    if "pwm_hold" in calib:
        meta["pwm_hold"] = str(calib["pwm_hold"])
    meta_to_numpy(meta)
    return Dataset(meta, names, lambda n: RecordedSequence(info.sequences[n], size, depth_backend, mask_backend),
                   root)


def write_recorded(ds: Dataset, out, names: list[str] | None = None, depth: str = "npy",
                   with_mask: bool = True, with_tension: bool = True, with_centreline: bool = True) -> Path:
    """Export sequences of a Dataset to the recorded folder layout at out (depth "npy", "png" or "none");
    ground-truth tensions and centrelines (diagnostics) only when asked.

    ``out`` must be new or empty (an existing dataset is never overwritten)."""
    import json
    if depth not in ("npy", "png", "none"):
        raise ValueError(f"depth must be 'npy', 'png' or 'none', got {depth!r}")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out} exists and is not an empty folder: write_recorded writes a new dataset folder "
                         "and never overwrites one")
    (out / "sequences").mkdir(parents=True, exist_ok=True)
    meta = ds.meta
    cam = meta["camera"]
    calib = {"K": np.asarray(cam["K"]).tolist(), "R_CB": np.asarray(cam["R_CB"]).tolist(),
             "t_CB": np.asarray(cam["t_CB"]).tolist(), "robot": meta["robot"], "pwm_max": meta.get("pwm_max"),
             "tip_cap": meta.get("tip_cap", "flat")}
    if "true_robot" in meta:
        calib["true_robot"] = meta["true_robot"]
    if "pwm_hold" in meta:
        calib["pwm_hold"] = meta["pwm_hold"]
    if "plane" in meta:
        pl = meta["plane"]
        calib["plane"] = {"point": np.asarray(pl["point"]).tolist(), "normal": np.asarray(pl["normal"]).tolist(),
                          "friction": float(pl["friction"])}
    (out / "calibration.json").write_text(json.dumps(calib, indent=1))
    names = list(ds.names if names is None else names)
    split = {k: [n for n in meta["split"][k] if n in names] for k in ("train", "test")}
    (out / "split.json").write_text(json.dumps(split, indent=1))
    for name in names:
        seq = ds[name]
        folder = out / "sequences" / name
        for sub in ("rgb",) + (("depth",) if depth != "none" else ()) + (("mask",) if with_mask else ()):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        n = seq["pwm"].shape[1]
        header = ["frame", "time"] + [f"pwm_{i}" for i in range(n)] + ["fx", "fy", "fz"]
        cols = [np.arange(len(seq)), seq["time"], *seq["pwm"].T, *seq["force"].T]
        if with_tension and "tension" in seq:
            header += [f"tension_{i}" for i in range(n)]
            cols += list(seq["tension"].T)
        header.append("contact")
        cols.append(seq["contact"].astype(int))
        with open(folder / "frames.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for row in np.stack(cols, axis=1):
                w.writerow([f"{v:.9g}" for v in row])
        if with_centreline and "centreline" in seq:
            np.save(folder / "centreline.npy", np.asarray(seq["centreline"], float))
        for k in range(len(seq)):
            cv2.imwrite(str(folder / "rgb" / f"{k:06d}.png"), cv2.cvtColor(seq["rgb"][k], cv2.COLOR_RGB2BGR))
            if depth == "npy":
                np.save(folder / "depth" / f"{k:06d}.npy", seq["depth"][k].astype(np.float32))
            elif depth == "png":
                mm = np.clip(np.round(seq["depth"][k] * 1000.0), 0, 65535).astype(np.uint16)
                cv2.imwrite(str(folder / "depth" / f"{k:06d}.png"), mm)
            if with_mask:
                cv2.imwrite(str(folder / "mask" / f"{k:06d}.png"), seq["mask"][k].astype(np.uint8) * 255)
    return out
