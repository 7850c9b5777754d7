"""Recorded-real dataset folders (CONVENTIONS.md "Recorded datasets"): loader and exporter.

::

    DATASET/
      calibration.json      {"K", "R_CB", "t_CB", "robot", "plane" (optional), "pwm_max" (optional),
                             "tip_cap": "flat" | "round" (optional, default "flat"),
                             "true_robot" (optional: a generated rig's true values, diagnostics only)}
      split.json            {"train": [...], "test": [...]} (optional; otherwise 80/20 by sorted name)
      sequences/<name>/
        frames.csv          frame, time, pwm_0 ... pwm_{n-1}, fx, fy, fz [, tension_0 ...] [, contact]
        rgb/000000.png ...  8-bit RGB, one per row (file name = the row's frame number, 6 digits)
        depth/000000.npy    (optional) float32 metric z-depth; or depth/000000.png, 16-bit millimetres
        mask/000000.png     (optional) 8-bit, rod > 127
        centreline.npy      (optional) (T, K, 3) float true centreline in B (simulated rigs; diagnostics only)

Forces are the tip force in B. Without a ``contact`` column, contact = |F| > ``CONTACT_THRESHOLD``.
Without ``pwm_max`` in the calibration, meta["pwm_max"] is the largest |PWM| found in the data.
Missing depth/mask come from the backends given to ``load_dataset`` (else the keys are absent).
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .dataset import Dataset, Sequence, default_split, meta_to_numpy
from .storage import DatasetError, read_json

__all__ = ["load_recorded", "write_recorded", "CONTACT_THRESHOLD"]

#: N; |F| above which a frame counts as in contact when frames.csv has no contact column
CONTACT_THRESHOLD = 0.02
#: tip geometries a rig may declare (CONVENTIONS.md); "flat" when calibration.json does not say
TIP_CAPS = ("flat", "round")


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise DatasetError(f"{path}: frames.csv not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: unreadable ({e})") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if len(rows) < 2:
        raise DatasetError(f"{path}: needs a header row and at least one frame")
    header = [c.strip() for c in rows[0]]
    try:
        data = np.array([[float(c) for c in r] for r in rows[1:]], dtype=float)
    except ValueError as e:
        raise DatasetError(f"{path}: non-numeric value ({e})") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise DatasetError(f"{path}: every row needs {len(header)} values like the header")
    return header, data


def _imread(path: Path, flags: int) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DatasetError(f"{path}: missing or unreadable image")
    return img


class RecordedSequence(Sequence):
    """One sequences/<name>/ folder; CSV read at construction, images read on first access."""

    def __init__(self, folder: Path, n_tendons: int, depth_backend: Callable | None,
                 mask_backend: Callable | None):
        self.folder = Path(folder)
        header, data = _read_csv(self.folder / "frames.csv")
        col = {h: i for i, h in enumerate(header)}
        need = ["frame", "time"] + [f"pwm_{i}" for i in range(n_tendons)] + ["fx", "fy", "fz"]
        missing = [c for c in need if c not in col]
        if missing:
            raise DatasetError(f"{self.folder / 'frames.csv'}: missing columns {missing}")
        self._arrays = {
            "time": data[:, col["time"]],
            "pwm": data[:, [col[f"pwm_{i}"] for i in range(n_tendons)]],
            "force": data[:, [col["fx"], col["fy"], col["fz"]]],
        }
        tension_cols = [f"tension_{i}" for i in range(n_tendons)]
        if all(c in col for c in tension_cols):
            self._arrays["tension"] = data[:, [col[c] for c in tension_cols]]
        if "contact" in col:
            self._arrays["contact"] = data[:, col["contact"]] > 0.5
        else:
            self._arrays["contact"] = np.linalg.norm(self._arrays["force"], axis=1) > CONTACT_THRESHOLD
        self._frames = [f"{int(round(v)):06d}" for v in data[:, col["frame"]]]
        for f in self._frames[:1] + self._frames[-1:]:
            if not (self.folder / "rgb" / f"{f}.png").exists():
                raise DatasetError(f"{self.folder / 'rgb' / (f + '.png')}: missing frame image")
        self._depth_backend, self._mask_backend = depth_backend, mask_backend
        keys = list(self._arrays) + ["rgb"]
        f0 = self._frames[0]
        if any((self.folder / "depth" / f"{f0}{ext}").exists() for ext in (".npy", ".png")) or depth_backend:
            keys.append("depth")
        if (self.folder / "mask" / f"{f0}.png").exists() or mask_backend is not None:
            keys.append("mask")
        if (self.folder / "centreline.npy").exists():
            keys.append("centreline")
        super().__init__(self.folder.name, len(self._frames), tuple(sorted(keys)), {"source": str(self.folder)})

    def _rgb(self, frame: str) -> np.ndarray:
        return cv2.cvtColor(_imread(self.folder / "rgb" / f"{frame}.png", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    def _depth(self, frame: str) -> np.ndarray:
        npy = self.folder / "depth" / f"{frame}.npy"
        png = self.folder / "depth" / f"{frame}.png"
        if npy.exists():
            try:
                return np.load(npy).astype(np.float32)
            except (OSError, ValueError) as e:
                raise DatasetError(f"{npy}: corrupt depth file ({e})") from None
        if png.exists():
            d = _imread(png, cv2.IMREAD_UNCHANGED)
            if d.dtype != np.uint16:
                raise DatasetError(f"{png}: depth PNG must be 16-bit millimetres, got {d.dtype}")
            return d.astype(np.float32) / 1000.0
        if self._depth_backend is not None:
            return np.asarray(self._depth_backend(self._rgb(frame)), dtype=np.float32)
        raise DatasetError(f"{npy}: missing depth frame (neither .npy nor .png) and no depth backend")

    def _mask(self, frame: str) -> np.ndarray:
        png = self.folder / "mask" / f"{frame}.png"
        if png.exists():
            return _imread(png, cv2.IMREAD_GRAYSCALE) > 127
        if self._mask_backend is not None:
            return np.asarray(self._mask_backend(self._rgb(frame)), dtype=bool)
        raise DatasetError(f"{png}: missing mask frame and no mask backend")

    def _centreline(self) -> np.ndarray:
        path = self.folder / "centreline.npy"
        try:
            c = np.load(path)
        except (OSError, ValueError) as e:
            raise DatasetError(f"{path}: corrupt centreline file ({e})") from None
        if c.ndim != 3 or c.shape[0] != len(self._frames) or c.shape[2] != 3:
            raise DatasetError(f"{path}: centreline must be (T={len(self._frames)}, K, 3), got {c.shape}")
        return c.astype(float)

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
        out = np.stack(imgs)
        return out[0] if one else out


def load_recorded(root, depth_backend: Callable | None = None, mask_backend: Callable | None = None) -> Dataset:
    """Open a recorded folder (layout above) as a lazy Dataset with the testbed's meta keys."""
    root = Path(root)
    calib = read_json(root / "calibration.json")
    missing = [k for k in ("K", "R_CB", "t_CB", "robot") if k not in calib]
    if missing:
        raise DatasetError(f"{root / 'calibration.json'}: missing keys {missing}")
    robot = dict(calib["robot"])
    n_tendons = int(robot.get("n_tendons", 4))
    seq_root = root / "sequences"
    names = sorted(p.name for p in seq_root.iterdir() if p.is_dir()) if seq_root.is_dir() else []
    if not names:
        raise DatasetError(f"{seq_root}: no sequence folders")
    seqs = {n: RecordedSequence(seq_root / n, n_tendons, depth_backend, mask_backend) for n in names}
    first = seqs[names[0]]
    h, w = first._rgb(first._frames[0]).shape[:2]
    pwm_max = calib.get("pwm_max")
    if pwm_max is None:
        pwm_max = float(max(np.abs(s._arrays["pwm"]).max() for s in seqs.values()))
    split = read_json(root / "split.json") if (root / "split.json").exists() else default_split(names)
    for part in ("train", "test"):
        if part not in split:
            raise DatasetError(f"{root / 'split.json'}: missing {part!r}")
    meta = {"format": "recorded", "source": str(root), "robot": robot,
            "camera": {"K": calib["K"], "R_CB": calib["R_CB"], "t_CB": calib["t_CB"], "width": w, "height": h},
            "pwm_max": pwm_max, "split": {"train": list(split["train"]), "test": list(split["test"])},
            "names": names, "n_sequences": len(names)}
    if "plane" in calib:
        meta["plane"] = dict(calib["plane"])
    tip_cap = calib.get("tip_cap", "flat")
    if tip_cap not in TIP_CAPS:
        raise DatasetError(f"{root / 'calibration.json'}: tip_cap must be one of {TIP_CAPS}, got {tip_cap!r}")
    meta["tip_cap"] = tip_cap
    if "true_robot" in calib:
        meta["true_robot"] = dict(calib["true_robot"])
    meta_to_numpy(meta)
    if np.asarray(meta["camera"]["K"]).shape != (3, 3) or np.asarray(meta["camera"]["R_CB"]).shape != (3, 3) \
            or np.asarray(meta["camera"]["t_CB"]).shape != (3,):
        raise DatasetError(f"{root / 'calibration.json'}: K and R_CB must be 3x3, t_CB 3 numbers")
    return Dataset(meta, names, lambda n: RecordedSequence(seq_root / n, n_tendons, depth_backend, mask_backend),
                   root)


def write_recorded(ds: Dataset, out, names: list[str] | None = None, depth: str = "npy",
                   with_mask: bool = True, with_tension: bool = True, with_centreline: bool = True) -> Path:
    """Export sequences of a Dataset to the recorded folder layout at out (depth "npy", "png" or "none");
    ground-truth tensions and centrelines (diagnostics) only when asked."""
    import json
    if depth not in ("npy", "png", "none"):
        raise ValueError(f"depth must be 'npy', 'png' or 'none', got {depth!r}")
    out = Path(out)
    (out / "sequences").mkdir(parents=True, exist_ok=True)
    meta = ds.meta
    cam = meta["camera"]
    calib = {"K": np.asarray(cam["K"]).tolist(), "R_CB": np.asarray(cam["R_CB"]).tolist(),
             "t_CB": np.asarray(cam["t_CB"]).tolist(), "robot": meta["robot"], "pwm_max": meta.get("pwm_max"),
             "tip_cap": meta.get("tip_cap", "flat")}
    if "true_robot" in meta:
        calib["true_robot"] = meta["true_robot"]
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
