"""The validation pass over a whole dataset folder, before any compute: a recorded folder (calibration.json,
every sequence's frames.csv and images, split.json) or a testbed HDF5 folder (meta.json, the rig it declares,
the split, every sequence file by its SHA-256 or header).

Every problem of a recorded folder is collected (:class:`~rigdata.validate.problems.Problems`) and one
:class:`~rigdata.storage.DatasetError` lists them all, each naming the file, the field and the frame.
"""
from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .. import storage
from ..dataset import default_split
from ..storage import DatasetError
from .calibration import check_calibration, check_principal_point
from .frames import RecordedSequenceInfo, check_frames
from .images import MAX_IMAGE_SIDE, ImageSize, check_centreline, check_images, png_header
from .problems import MAX_PROBLEMS, Problems, read_json_object
from .split import validate_split

__all__ = ["validate_recorded", "validate_testbed", "validate_testbed_meta", "validate_folder", "folder_kind",
           "RecordedInfo"]


@dataclass
class RecordedInfo:
    """Validated calibration (as loaded, normalised) plus the sequences and the image size."""

    calibration: dict
    sequences: dict          # name -> RecordedSequenceInfo
    width: int
    height: int
    split: dict


def _files_unchecked(info: RecordedSequenceInfo) -> RecordedSequenceInfo:
    """info with depth and mask as the files present say, without checking them (``images=False``)."""
    depth = "files" if any((info.folder / "depth").glob(f"{info.frames[0]}.*")) else None
    ext = {f: (".npy" if (info.folder / "depth" / f"{f}.npy").exists() else ".png")
           for f in info.frames} if depth else {}
    return replace(info, depth=depth, depth_ext=ext, mask=(info.folder / "mask" / f"{info.frames[0]}.png").exists())


def validate_recorded(root, images: bool | str = True) -> RecordedInfo:
    """Validate a recorded dataset folder (module docstring) -> RecordedInfo; DatasetError listing every problem.

    ``images``: True checks every image file's header and the depth values of 3 frames per sequence; "full"
    decodes every file; False skips the image files (the CSV, JSON and split checks always run).
    """
    root = Path(root)
    problems = Problems(root)
    full = images == "full"
    calib_path = root / "calibration.json"
    calib = read_json_object(calib_path, problems)
    calib = None if calib is None else check_calibration(calib, calib_path, problems)
    ok = calib is not None
    seq_root = root / "sequences"
    names = sorted(p.name for p in seq_root.iterdir() if p.is_dir()) if seq_root.is_dir() else []
    if not names:
        problems.add(seq_root, "no sequence folders")
    if not ok:
        problems.raise_if_any()
    n_tendons = int(calib["robot"].get("n_tendons", 4))
    if n_tendons < 1:
        problems.raise_if_any()
    sizes = ImageSize()
    seqs = {}
    for name in names:
        info = check_frames(seq_root / name, n_tendons, problems, calib.get("pwm_max"))
        if info is None:
            continue
        n_rows = len(info.frames) + len(info.excluded)
        if images:
            info = check_images(info, sizes, problems, full, calib)
        else:
            info = _files_unchecked(info)
        seqs[name] = replace(info, centreline=check_centreline(info, n_rows, problems))
        if problems.distinct > 3 * MAX_PROBLEMS:
            break
    if sizes.size is None and seqs:
        first = seqs[names[0]] if names[0] in seqs else next(iter(seqs.values()))
        try:
            w, h, *_ = png_header(first.folder / "rgb" / f"{first.frames[0]}.png")
            sizes.size = (w, h)
        except (OSError, ValueError) as e:
            problems.add(first.folder / "rgb" / f"{first.frames[0]}.png", f"rgb image: {e}")
    if sizes.size is not None:
        check_principal_point(calib, *sizes.size, calib_path, problems)
    pwm_max = calib.get("pwm_max")
    if pwm_max is None and seqs and len(seqs) == len(names):
        pwm_max = float(max(np.abs(s.arrays["pwm"]).max() for s in seqs.values()))
        if not pwm_max > 0:
            problems.add(calib_path, "pwm_max is not given and every PWM value in frames.csv is 0: the PWM full "
                                     "scale cannot be derived (add \"pwm_max\")")
        calib["pwm_max"] = pwm_max
    split_path = root / "split.json"
    if split_path.exists():
        split = read_json_object(split_path, problems)
        if split is not None:
            validate_split(split, names, split_path, problems)
    else:
        split = default_split(names)
    problems.raise_if_any()
    excluded = {n: s.excluded for n, s in seqs.items() if s.excluded}
    if excluded:
        total = sum(len(v) for v in excluded.values())
        warnings.warn(f"{root}: {total} frame(s) excluded by frames.csv column 'exclude' in {len(excluded)} "
                      f"sequence(s) (see meta['excluded_frames'])", stacklevel=3)
    return RecordedInfo(calibration=calib, sequences=seqs, width=sizes.size[0], height=sizes.size[1],
                        split={"train": list(split["train"]), "test": list(split["test"]),
                               **{k: list(v) for k, v in split.items() if k not in ("train", "test")}})


def validate_testbed(root, level: bool | str = True) -> dict:
    """Validate a testbed HDF5 folder -> its meta dict (JSON values); DatasetError naming file and field.

    Checks meta.json (format, sequence names, the rig via :func:`validate_testbed_meta`, the split) and that
    every sequence file exists; ``level`` True also checks each file's SHA-256 against meta.json, "full"
    reads every array (Fletcher-32 checksums, shapes), False opens each file's header only.
    """
    root = Path(root)
    meta = storage.read_json(root / "meta.json")
    if meta.get("format") != storage.FORMAT:
        raise DatasetError(f"{root / 'meta.json'}: not a testbed dataset (format {meta.get('format')!r})")
    names = meta.get("names", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or not names:
        raise DatasetError(f"{root / 'meta.json'}: 'names' must be a non-empty list of sequence names")
    if len(set(names)) != len(names):
        raise DatasetError(f"{root / 'meta.json'}: 'names' lists a sequence twice")
    hint = f"resume with `python -m testbed.generate --out {root}`"
    missing = [n for n in names if not (root / f"{n}.h5").exists()]
    if missing:
        raise DatasetError(f"{root}: incomplete dataset, {len(missing)} of {len(names)} sequence files missing "
                           f"(e.g. {missing[0]}.h5); {hint}")
    if meta.get("complete", True) is not True:
        raise DatasetError(f"{root / 'meta.json'}: incomplete dataset, 'complete' is {meta.get('complete')!r} (the "
                           f"generation did not finish); {hint}")
    validate_split(meta.get("split"), names, root / "meta.json")
    meta = validate_testbed_meta(meta, root / "meta.json")
    checksums = meta.get("checksums") if isinstance(meta.get("checksums"), dict) else {}
    for n in names:                      # every file before any compute: its SHA-256, else its header
        path = root / f"{n}.h5"
        if level and n in checksums and storage.file_sha256(path) != checksums[n]:
            raise DatasetError(f"{path}: damaged: its SHA-256 differs from the one recorded in meta.json; {hint} "
                               "(regenerates it)")
        if level == "full":
            storage.verify_sequence(path, meta.get("n_frames"), (meta.get("width"), meta.get("height")))
        else:
            storage.open_sequence(path).close()
    return meta


def folder_kind(root) -> str:
    """The kind of a dataset folder: 'testbed' (it has a meta.json) or 'recorded' (a calibration.json).

    DatasetError when the folder is missing or is neither.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    if (root / "meta.json").exists():
        return "testbed"
    if (root / "calibration.json").exists():
        return "recorded"
    raise DatasetError(f"{root}: neither a testbed dataset (meta.json) nor a recorded dataset (calibration.json)")


def validate_folder(root, level: bool | str = True) -> tuple[int, int]:
    """Validate a testbed or recorded dataset folder -> (number of sequences, number of frames)."""
    root = Path(root)
    if folder_kind(root) == "testbed":
        meta = validate_testbed(root, level)
        frames = 0
        for n in meta["names"]:
            with storage.open_sequence(root / f"{n}.h5") as f:
                frames += int(f["time"].shape[0])
        return len(meta["names"]), frames
    info = validate_recorded(root, images=level)
    return len(info.sequences), sum(len(s.frames) for s in info.sequences.values())


def validate_testbed_meta(meta: dict, path: Path) -> dict:
    """The rig description in a testbed meta.json (camera, robot, plane, pwm_max, tip_cap) checked like a
    calibration.json -> a copy of meta with R_CB the nearest rotation and the plane normal of unit length
    (``meta`` itself is not changed); DatasetError listing the problems."""
    problems = Problems(Path(path).parent, "testbed")
    cam = meta.get("camera") if isinstance(meta.get("camera"), dict) else {}
    calib = {k: cam[k] for k in ("K", "R_CB", "t_CB") if k in cam}
    for k in ("robot", "true_robot", "plane", "pwm_max", "tip_cap"):
        if k in meta:
            calib[k] = meta[k]
    if "pwm_max" not in calib:
        problems.add(path, "missing key 'pwm_max'")
    calib = check_calibration(calib, Path(path), problems)
    if calib is not None:
        w, h = cam.get("width"), cam.get("height")
        if not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_IMAGE_SIDE for v in (w, h)):
            problems.add(path, f"camera width/height must be pixel counts 1 … {MAX_IMAGE_SIDE}, got {w!r}, {h!r}")
        else:
            check_principal_point(calib, w, h, Path(path), problems)
    problems.raise_if_any()
    out = copy.deepcopy(meta)
    out["camera"]["R_CB"] = calib["R_CB"]
    if "plane" in calib and isinstance(out.get("plane"), dict):
        out["plane"]["normal"] = calib["plane"]["normal"]
    return out
