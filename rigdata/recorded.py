"""Recorded dataset folders (docs/conventions.md "Recorded datasets"): the layout and its reader.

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
Relative depth (rigdata.encodings) is the sequence key "depth_relative" (a PNG scaled to 0 … 1, a .npy as
stored), never "depth": it is aligned to metres by the depth backends (softforce.views). meta["depth_kind"] is
always set. Missing depth/mask come from the backends given to ``load_dataset`` (else the keys are absent). Rows with
``exclude`` = 1 are dropped (counted in meta["excluded_frames"]). The folder is validated before anything
is computed: see :mod:`rigdata.validate`. Writing the layout: :mod:`rigdata.recorded_writer`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .dataset import CONTACT_THRESHOLD, Dataset, Sequence, meta_to_numpy
from .encodings import decode_mask, read_mask, relative_from_png
from .geometry import DEFAULT_TIP_CAP
from .storage import DatasetError
from .validate import check_depth_units, read_depth_npy, validate_recorded

__all__ = ["load_recorded", "RecordedSequence", "CONTACT_THRESHOLD"]


def _imread(path: Path, flags: int) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DatasetError(f"{path}: missing or unreadable image (corrupt PNG data?)")
    return img


class RecordedSequence(Sequence):
    """One validated sequences/<name>/ folder (a rigdata.validate.RecordedSequenceInfo): CSV arrays from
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

    The folder is validated first (:func:`rigdata.validate.validate_recorded`): calibration, frames.csv,
    split.json always; every image file's header with ``validate=True`` (default), every image decoded with
    ``validate="full"``, no image files with ``validate=False``. One DatasetError lists every problem.
    """
    root = Path(root)
    if validate not in (True, False, "full"):
        raise ValueError(f"validate must be True, False or 'full', got {validate!r}")
    info = validate_recorded(root, images=validate)
    calib = info.calibration
    names = sorted(info.sequences)
    size = (info.width, info.height)
    meta = {"format": "recorded", "source": str(root), "robot": dict(calib["robot"]),
            "camera": {"K": calib["K"], "R_CB": calib["R_CB"], "t_CB": calib["t_CB"], "width": info.width,
                       "height": info.height},
            "pwm_max": float(calib["pwm_max"]), "split": info.split, "names": names, "n_sequences": len(names),
            "tip_cap": calib.get("tip_cap", DEFAULT_TIP_CAP), "depth_kind": calib.get("depth_kind", "metric"),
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
