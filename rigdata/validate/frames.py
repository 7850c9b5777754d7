"""frames.csv of a recorded sequence: its parser, its header (the columns a robot of n tendons needs) and its
values (finite numbers, unique integer frame numbers, time strictly increasing, contact and exclude 0/1,
PWM within pwm_max, forces within MAX_FORCE_N, tensions >= 0).

A frame may be dropped explicitly with ``exclude`` = 1: excluded frames are counted and reported and need no
images. :func:`check_frames` gives what the rest of the pass and the loader use, a
:class:`RecordedSequenceInfo` over the kept rows.
"""
from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..dataset import CONTACT_THRESHOLD
from .problems import MAX_PROBLEMS, Problems

__all__ = ["RecordedSequenceInfo", "MAX_FORCE_N", "read_table", "check_frames"]

MAX_FORCE_N = 1000.0           # N: a tip force beyond this on a soft robot is a units or sensor error


@dataclass
class RecordedSequenceInfo:
    """What validation learned about one sequences/<name>/ folder (kept frames only)."""

    folder: Path
    frames: list            # 6-digit frame names of the kept rows, in row order
    arrays: dict            # time, pwm, force, contact [, tension] over the kept rows
    rows: np.ndarray        # indices of the kept rows among all rows of frames.csv (for centreline.npy)
    excluded: list          # frame names marked exclude = 1
    depth: str | None       # "files" when the sequence has depth files (extensions in depth_ext), else None
    depth_ext: dict = field(default_factory=dict)   # frame -> ".npy" / ".png"
    mask: bool = False
    centreline: bool = False


def read_table(path: Path, problems: Problems):
    """frames.csv parsed -> (header, line numbers, (N, columns) float values), or None after adding why."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        problems.add(path, "file not found (every sequence folder needs a frames.csv)")
        return None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        problems.add(path, f"unreadable ({e})")
        return None
    numbered = [(i + 1, r) for i, r in enumerate(rows) if r and any(c.strip() for c in r)]
    if len(numbered) < 2:
        problems.add(path, "needs a header row and at least one frame")
        return None
    header = [c.strip() for c in numbered[0][1]]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        problems.add(path, f"header: duplicate columns {dup}")
        return None
    data, bad = [], 0
    for line, r in numbered[1:]:
        if len(r) != len(header):
            problems.add(path, f"line {line}: {len(r)} values, the header has {len(header)} columns")
            bad += 1
            continue
        vals = []
        for h, c in zip(header, r):
            try:
                vals.append(float(c))
            except ValueError:
                problems.add(path, f"line {line}: column {h!r}: {c.strip()!r} is not a number")
                bad += 1
                vals.append(np.nan)
        data.append((line, vals))
        if bad > MAX_PROBLEMS:
            break
    if bad:
        return None
    return header, [ln for ln, _ in data], np.array([v for _, v in data], dtype=float)


def check_frames(folder: Path, n_tendons: int, problems: Problems,
                 pwm_max: float | None = None) -> RecordedSequenceInfo | None:
    """frames.csv of one sequence -> its info over the kept rows (None if it cannot be used); PWM must lie in
    0 … ``pwm_max`` (when given; else >= 0) and forces within MAX_FORCE_N."""
    path = folder / "frames.csv"
    table = read_table(path, problems)
    if table is None:
        return None
    header, lines, data = table
    col = {h: i for i, h in enumerate(header)}
    n0 = len(problems)
    need = ["frame", "time"] + [f"pwm_{i}" for i in range(n_tendons)] + ["fx", "fy", "fz"]
    missing = [c for c in need if c not in col]
    pwm_cols = sorted((c for c in header if re.fullmatch(r"pwm_\d+", c)), key=lambda c: int(c[4:]))
    if len(pwm_cols) != n_tendons or missing and any(c.startswith("pwm_") for c in missing):
        problems.add(path, f"has {len(pwm_cols)} PWM columns {pwm_cols} but calibration.json robot.n_tendons is "
                           f"{n_tendons} (one pwm_i column per tendon, i = 0 … {n_tendons - 1})")
    elif missing:
        problems.add(path, f"missing columns {missing}")
    tension_cols = [c for c in header if re.fullmatch(r"tension_\d+", c)]
    want_t = [f"tension_{i}" for i in range(n_tendons)]
    if tension_cols and sorted(tension_cols) != sorted(want_t):
        problems.add(path, f"tension columns {tension_cols} do not match the {n_tendons} tendons ({want_t})")
    if len(problems) > n0:
        return None

    def where(k: int) -> str:
        f = data[k, col["frame"]]
        name = f"{int(f):06d}" if np.isfinite(f) and float(f).is_integer() and 0 <= f <= 999999 else repr(float(f))
        return f"line {lines[k]} (frame {name})"

    for c in ("exclude", "contact"):
        if c in col:
            v = data[:, col[c]]
            for k in np.flatnonzero(~np.isin(v, (0.0, 1.0)))[:5]:
                problems.add(path, f"{where(k)}: {c} must be 0 or 1, got {float(v[k])!r}")
    if len(problems) > n0:
        return None
    keep = np.ones(len(data), bool) if "exclude" not in col else data[:, col["exclude"]] == 0.0
    frame = data[:, col["frame"]]
    with np.errstate(invalid="ignore"):
        integral = np.isfinite(frame) & (np.mod(frame, 1.0) == 0) & (frame >= 0) & (frame <= 999999)
    for k in np.flatnonzero(~integral)[:5]:
        problems.add(path, f"line {lines[k]}: frame must be an integer 0 … 999999 (it names rgb/%06d.png), "
                           f"got {float(frame[k])!r}")
    if len(problems) > n0:
        return None
    values, first = np.unique(frame, return_index=True)
    for v in values[np.bincount(np.searchsorted(values, frame)) > 1][:5]:
        ks = np.flatnonzero(frame == v)
        problems.add(path, f"frame {int(v):06d} appears {len(ks)} times (lines {[lines[k] for k in ks]}): "
                           "frame numbers must be unique")
    used = [c for c in header if c in need or c in want_t or c == "contact"]
    for k in np.flatnonzero(keep):
        bad = [c for c in used if not np.isfinite(data[k, col[c]])]
        if bad:
            problems.add(path, f"{where(k)}: {', '.join(bad)} {'is' if len(bad) == 1 else 'are'} not finite "
                               f"({', '.join(repr(float(data[k, col[c]])) for c in bad)}); fix it or drop the frame with "
                               "a column 'exclude' = 1")
        if len(problems) - n0 > MAX_PROBLEMS:
            return None
    if len(problems) > n0:
        return None
    if not keep.any():
        problems.add(path, "every frame is excluded: nothing left")
        return None
    t = data[keep, col["time"]]
    kept_idx = np.flatnonzero(keep)
    for j in np.flatnonzero(np.diff(t) <= 0)[:5]:
        a, b = kept_idx[j], kept_idx[j + 1]
        problems.add(path, f"{where(b)}: time {float(t[j + 1])!r} s does not increase after {where(a)} at "
                           f"{float(t[j])!r} s "
                           "(time must increase strictly, row by row)")
    if want_t[0] in col:
        tens = data[np.ix_(kept_idx, [col[c] for c in want_t])]
        for k in np.flatnonzero(np.any(tens < 0, axis=1))[:5]:
            problems.add(path, f"{where(kept_idx[k])}: tensions must be >= 0 N (tendons cannot push), got "
                               f"{tens[k].tolist()}")
    _check_ranges(data, col, kept_idx, n_tendons, pwm_max, where, path, problems)
    if len(problems) > n0:
        return None
    arrays = {"time": t.copy(),
              "pwm": data[np.ix_(kept_idx, [col[f"pwm_{i}"] for i in range(n_tendons)])],
              "force": data[np.ix_(kept_idx, [col["fx"], col["fy"], col["fz"]])]}
    if want_t[0] in col:
        arrays["tension"] = data[np.ix_(kept_idx, [col[c] for c in want_t])]
    if "contact" in col:
        arrays["contact"] = data[kept_idx, col["contact"]] > 0.5
    else:
        arrays["contact"] = np.linalg.norm(arrays["force"], axis=1) > CONTACT_THRESHOLD
    names = [f"{int(v):06d}" for v in frame]
    return RecordedSequenceInfo(folder=folder, frames=[names[k] for k in kept_idx], arrays=arrays, rows=kept_idx,
                                excluded=[names[k] for k in np.flatnonzero(~keep)], depth=None)


def _check_ranges(data, col, kept, n_tendons, pwm_max, where, path, problems) -> None:
    """Physical ranges of the kept rows: PWM in 0 … pwm_max (>= 0 without one), |force| components <= MAX_FORCE_N."""
    ok = isinstance(pwm_max, (int, float)) and not isinstance(pwm_max, bool) and np.isfinite(pwm_max) and pwm_max > 0
    hi = float(pwm_max) if ok else np.inf            # an invalid pwm_max is reported by check_calibration
    for c, lo, top, what in ([(f"pwm_{i}", 0.0, hi, f"PWM must lie in 0 … {hi:g} (pwm_max)" if np.isfinite(hi)
                               else "PWM must be >= 0") for i in range(n_tendons)]
                             + [(c, -MAX_FORCE_N, MAX_FORCE_N, f"forces must lie within ±{MAX_FORCE_N:g} N")
                                for c in ("fx", "fy", "fz")]):
        v = data[kept, col[c]]
        bad = np.flatnonzero((v < lo) | (v > top))
        if bad.size:
            more = f" ({bad.size - 1} more rows like it)" if bad.size > 1 else ""
            problems.add(path, f"{where(kept[bad[0]])}, column {c}: {what}, got {float(v[bad[0]])!r}{more}")
