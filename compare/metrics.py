"""Force-error metrics of the paper (RMSE, MRE per axis and for |F|) and their recomputation from CSV.

RMSE = sqrt(mean (F − F')²) in N per axis; MRE = mean |F − F'| / Fmax in percent, with Fmax one scalar:
the largest ground-truth |F| of the evaluated split (all evaluated frames, the same for every method).
The |Fc| columns compare the magnitudes |F| and |F'|. Frames whose prediction is NaN (no trusted
estimate) are left out of a method's metrics; ``n_frames`` counts the frames that entered them. The metric
itself is :func:`rigdata.metrics.force_metrics`, the same function the networks' own evaluation uses.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from rigdata.metrics import force_metrics   # the one NaN-aware metric, shared with learned
from softforce.error_model import coverage_2sigma as coverage_of_errors

__all__ = ["force_metrics", "fmax_of", "coverage_2sigma", "contact_metrics", "Predictions", "write_metrics_csv",
           "read_metrics_csv", "metrics_from_predictions", "uncertainty_note_of", "METRIC_COLUMNS", "OPTIONAL_COLUMNS",
           "TEXT_COLUMNS", "PREDICTION_COLUMNS", "STD_COLUMNS", "CONTACT_COLUMNS"]

METRIC_COLUMNS = ["method", "rmse_fx", "rmse_fy", "rmse_fz", "rmse_fc", "mre_fx", "mre_fy", "mre_fz", "mre_fc",
                  "fmax", "n_frames"]
#: optional metric columns, written after METRIC_COLUMNS (empty for methods without an uncertainty):
#: the 2σ coverage over all test frames, over the truly-in-contact and the truly-free ones, the count of test
#: frames whose contact/free decision is wrong, and what the method's uncertainty cannot promise (text)
OPTIONAL_COLUMNS = ["coverage_2sigma", "coverage_2sigma_contact", "coverage_2sigma_free", "contact_errors",
                    "uncertainty_note"]
TEXT_COLUMNS = ["uncertainty_note"]
PREDICTION_COLUMNS = ["method", "sequence", "frame", "fx", "fy", "fz", "fx_pred", "fy_pred", "fz_pred"]
#: optional prediction columns: each method's own standard deviation per axis (nan when it has none)
STD_COLUMNS = ["fx_std", "fy_std", "fz_std"]
#: optional prediction columns: the true contact (1/0, nan unknown) and the method's probability of contact
#: (nan for a method that makes no contact/free decision)
CONTACT_COLUMNS = ["contact", "contact_pred"]


def _as_forces(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
    return a


def fmax_of(true) -> float:
    """Largest ground-truth force magnitude (N) of forces (N, 3) N: the MRE normaliser Fmax."""
    t = _as_forces(true, "true")
    if len(t) == 0 or not np.all(np.isfinite(t)):
        raise ValueError("true must hold at least one frame of finite forces")
    return float(np.max(np.linalg.norm(t, axis=1)))


def coverage_2sigma(true, pred, std) -> float:
    """Fraction of force components (N, 3) with |F − F'| <= 2σ, over rows with finite pred and std (NaN if none):
    softforce.error_model.coverage_2sigma of the errors.

    >>> coverage_2sigma([[1.0, 0, 0]], [[0.9, 0, 0.5]], [[0.1, 0.1, 0.1]])
    0.6666666666666666
    """
    t, p = (np.asarray(a, float).reshape(-1, 3) for a in (true, pred))
    return coverage_of_errors(p - t, std)


def contact_metrics(true, pred, std, contact, contact_pred) -> dict:
    """Coverage split by the true contact and the decisions' errors: forces (N, 3) true/pred/std, ``contact``
    (N,) true contact (1/0, NaN unknown), ``contact_pred`` (N,) the method's probability of contact (NaN: none)
    -> {"coverage_2sigma_contact", "coverage_2sigma_free", "contact_errors"} (NaN where not defined).

    >>> contact_metrics([[1.0, 0, 0], [0, 0, 0]], [[0.9, 0, 0], [0, 0, 0]], [[0.01] * 3, [1e-21] * 3],
    ...                 [1, 0], [0.9, 0.2])
    {'coverage_2sigma_contact': 0.6666666666666666, 'coverage_2sigma_free': 1.0, 'contact_errors': 0.0}
    """
    t, p, s = (np.asarray(a, float).reshape(-1, 3) for a in (true, pred, std))
    c, cp = (np.asarray(a, float).reshape(-1) for a in (contact, contact_pred))
    known = np.isfinite(c)
    out = {"coverage_2sigma_contact": coverage_2sigma(t[known & (c > 0.5)], p[known & (c > 0.5)], s[known & (c > 0.5)]),
           "coverage_2sigma_free": coverage_2sigma(t[known & (c <= 0.5)], p[known & (c <= 0.5)], s[known & (c <= 0.5)])}
    decided = known & np.isfinite(cp) & np.all(np.isfinite(p), axis=1)
    out["contact_errors"] = float(np.sum((cp[decided] > 0.5) != (c[decided] > 0.5))) if decided.any() else float("nan")
    return out


class Predictions:
    """All methods' per-frame predictions: columns method, sequence, frame, true (N,3), pred (N,3) N."""

    def __init__(self):
        self.rows: list[tuple] = []
        self.notes: dict = {}       # method -> uncertainty_note (what its uncertainty cannot promise)

    def add(self, method: str, sequence: str, frames, true, pred, std=None, contact=None, contact_pred=None) -> None:
        """Append one sequence's frames (T,) with true (T,3), predicted (T,3) forces (NaN: no estimate),
        optionally the method's standard deviations (T,3) N, the true contact (T,) bool and the method's
        probability of contact (T,) (NaN: no decision)."""
        t, p = _as_forces(true, "true"), _as_forces(pred, "pred")
        sd = np.full(p.shape, np.nan) if std is None else _as_forces(std, "std")
        frames = np.asarray(frames, dtype=int)
        c = np.full(len(t), np.nan) if contact is None else np.asarray(contact, float).reshape(-1)
        cp = np.full(len(t), np.nan) if contact_pred is None else np.asarray(contact_pred, float).reshape(-1)
        if not (len(frames) == len(t) == len(p) == len(sd) == len(c) == len(cp)):
            raise ValueError("frames, true, pred, std, contact and contact_pred must have the same length")
        for k, a, b, d, e, f in zip(frames, t, p, sd, c, cp):
            self.rows.append((str(method), str(sequence), int(k), *map(float, a), *map(float, b), *map(float, d),
                              float(e), float(f)))

    def methods(self) -> list[str]:
        """Method names in first-seen order."""
        return list(dict.fromkeys(r[0] for r in self.rows))

    def arrays(self, method: str | None = None):
        """(sequence (N,), frame (N,), true (N,3), pred (N,3)) for one method (or all rows)."""
        rows = [r for r in self.rows if method is None or r[0] == method]
        seq = np.array([r[1] for r in rows], dtype=object)
        frame = np.array([r[2] for r in rows], dtype=int)
        vals = np.array([r[3:9] for r in rows], dtype=float).reshape(-1, 6)
        return seq, frame, vals[:, :3], vals[:, 3:]

    def stds(self, method: str) -> np.ndarray:
        """The method's standard deviations (N, 3) N, rows as in arrays(method) (NaN where it gave none)."""
        return np.array([r[9:12] for r in self.rows if r[0] == method], dtype=float).reshape(-1, 3)

    def contact(self, method: str) -> tuple[np.ndarray, np.ndarray]:
        """(true contact (N,), probability of contact (N,)) of a method, rows as in arrays(method) (NaN: unknown)."""
        rows = np.array([r[12:14] for r in self.rows if r[0] == method], dtype=float).reshape(-1, 2)
        return rows[:, 0], rows[:, 1]

    def fmax(self) -> float:
        """Fmax (N) over the distinct evaluated frames (sequence, frame) of all methods."""
        seen = {}
        for r in self.rows:
            seen[(r[1], r[2])] = r[3:6]
        return fmax_of(np.array(list(seen.values()), dtype=float).reshape(-1, 3))

    def metrics(self) -> list[dict]:
        """One metrics dict per method (METRIC_COLUMNS), sharing one Fmax."""
        fmax = self.fmax()
        out = []
        for m in self.methods():
            _, _, t, p = self.arrays(m)
            row = {"method": m, **force_metrics(t, p, fmax)}
            sd = self.stds(m)
            cov = coverage_2sigma(t, p, sd)
            if np.isfinite(cov):
                row["coverage_2sigma"] = cov
                row.update({k: v for k, v in contact_metrics(t, p, sd, *self.contact(m)).items() if np.isfinite(v)})
            if self.notes.get(m):
                row["uncertainty_note"] = str(self.notes[m])
            out.append(row)
        return out

    def write_csv(self, path) -> Path:
        """Write predictions.csv (PREDICTION_COLUMNS; empty cells would be ambiguous, so NaN is written 'nan')."""
        path = Path(path)
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(PREDICTION_COLUMNS + STD_COLUMNS + CONTACT_COLUMNS)
            for r in self.rows:
                w.writerow([r[0], r[1], r[2]] + [repr(float(v)) for v in r[3:14]])
        return path

    @classmethod
    def read_csv(cls, path) -> "Predictions":
        """Read a predictions.csv written by write_csv (or any file with PREDICTION_COLUMNS)."""
        obj = cls()
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = set(PREDICTION_COLUMNS) - set(reader.fieldnames or [])
            if missing:
                raise ValueError(f"predictions file {path} lacks columns {sorted(missing)}")
            has_std = all(c in (reader.fieldnames or []) for c in STD_COLUMNS)
            has_contact = all(c in (reader.fieldnames or []) for c in CONTACT_COLUMNS)
            for row in reader:
                std = [float(row[c]) for c in STD_COLUMNS] if has_std else [float("nan")] * 3
                con = [float(row[c]) for c in CONTACT_COLUMNS] if has_contact else [float("nan")] * 2
                obj.rows.append((row["method"], row["sequence"], int(row["frame"]),
                                 *(float(row[c]) for c in PREDICTION_COLUMNS[3:]), *std, *con))
        return obj


def write_metrics_csv(metrics: list[dict], path) -> Path:
    """Write metrics.csv with METRIC_COLUMNS then OPTIONAL_COLUMNS (floats at full precision, text as is, empty
    where a method has no value)."""
    path = Path(path)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(METRIC_COLUMNS + OPTIONAL_COLUMNS)
        for m in metrics:
            w.writerow([m["method"]] + [repr(float(m[c])) for c in METRIC_COLUMNS[1:-1]] + [int(m["n_frames"])]
                       + [("" if c not in m else str(m[c]) if c in TEXT_COLUMNS else repr(float(m[c])))
                          for c in OPTIONAL_COLUMNS])
    return path


def read_metrics_csv(path) -> list[dict]:
    """Read metrics.csv -> list of dicts (floats, n_frames int)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        m = {"method": r["method"], **{c: float(r[c]) for c in METRIC_COLUMNS[1:-1]}, "n_frames": int(r["n_frames"])}
        m.update({c: (r[c] if c in TEXT_COLUMNS else float(r[c])) for c in OPTIONAL_COLUMNS
                  if r.get(c) not in (None, "")})
        out.append(m)
    return out


def uncertainty_note_of(row: dict) -> str:
    """A metrics row's uncertainty note, what the method's σ cannot promise ('' when absent, empty or not text)."""
    v = row.get("uncertainty_note")
    return v.strip() if isinstance(v, str) else ""


def metrics_from_predictions(path) -> list[dict]:
    """Recompute metrics.csv's rows from a predictions.csv file (same definitions, same Fmax)."""
    return Predictions.read_csv(path).metrics()


def write_rows(rows: list, path, columns: list | None = None) -> Path:
    """Write dict rows as CSV (columns: the given ones, else the first row's keys; floats at full precision)."""
    path = Path(path)
    columns = columns or (list(rows[0]) if rows else [])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow(["" if r.get(c) is None else repr(float(r[c])) if isinstance(r.get(c), (float, np.floating))
                        else r.get(c) for c in columns])
    return path
