"""Study cells: one harness run (compare.harness.run_comparison) on one variant of a dataset, cached on disk.

A cell is a JSON-serialisable ``spec`` {study, methods, seed, perturbation, magnitude, n_train,
calibration_frames, quick, epochs, segmentation, depth, ...}; its key is the SHA-256 of the spec, the
dataset's hash and :data:`CELL_VERSION` (``spec["runtime"]`` — checkpoint paths, the training folder — is
left out of the key: it says where things are, not what is computed). A finished cell is the folder
``ROOT/<key[:16]>/`` holding ``cell.json`` (spec, key, timings, calibration summary), ``predictions.csv`` and
``metrics.csv``; it is written under a temporary name and renamed when complete, so an interrupted cell
leaves only a ``.tmp-*`` folder, removed and redone on the next run.

Cells are independent: :func:`compare.cell_runner.run_cells` runs the unfinished ones in a process pool (default), on Ray
(``backend="ray"``, a local instance unless one is running) or one after the other (``"serial"``), with a
progress bar over cells. Cells that only change the **test** inputs (``spec["input"]``: depth noise, an
image shift) reuse the rig and error-model calibration of their unperturbed cell
(``runtime["calibration_from"]``), which saved it (``spec["share_calibration"]``) with its SHA-256 in
cell.json: the training split they calibrate on is the same, so the calibration is too. Within one worker
process, cells whose reconstruction inputs are identical (same camera, rod length and radius, tip cap,
plate, views, test inputs and training subset: e.g. cells that only change the declared modulus, tendon
offset or PWM gain) share the views (segmentation, aligned depth) and the test split's reconstructions; other
calibrations are never shared.
"""
from __future__ import annotations

import hashlib
import json
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from rigdata.json_values import json_values

__all__ = ["CELL_VERSION", "cell_key", "cell_dir", "is_done", "compute_cell", "load_cell", "train_subset"]

CELL_VERSION = 1          # bump when a change of the code changes what a cell computes
#: bump when a change of the physics pipeline (softforce: calibration, error model, estimates) changes what a
#: method calibrated on it computes (PhysicsMethod, HybridMethod); part of the key of cells that run one
PHYSICS_VERSION = 9       # 2: every covariance carries the rig's force scale; 3: sliding friction in the estimator;
#                           4: the error model may take a point-noise std profile along the rod;
#                           5: the error model's check holds out whole training sequences;
#                           6: its folds refit the rig by the whole calibration's procedure;
#                           7: σ scaled by the smallest factor that reaches the target (no tolerance band);
#                           8: that factor at the split-conformal rank (a promise on new frames);
#                           9: the check's temperature on the contact decision's log-odds
_SHARED: "OrderedDict[str, object]" = OrderedDict()    # per worker process: share key -> RunCache parts
_SHARED_MAX = 2
#: what a network cell's cell.json keeps of its training (compare/methods/networks.py records them)
TRAINING_RECORDS = ("epochs_trained", "best_epoch", "stopped_early", "pretrain_epochs_trained", "pretrain_best_epoch",
                    "training_precision",
                    "training_epoch_seconds", "seconds_this_run", "reused_finished_checkpoint")


def _digest(obj) -> str:
    """SHA-256 hex of obj as canonical JSON (rigdata.json_values, sorted keys)."""
    return hashlib.sha256(json.dumps(json_values(obj), sort_keys=True).encode()).hexdigest()


def _uses_physics(methods) -> bool:
    from .registry import method_class
    return any(getattr(method_class(m), "uses_physics", False) for m in methods)


def cell_key(spec: dict, dataset_digest: str) -> str:
    """SHA-256 hex key of a cell: its spec (without "runtime"), the dataset's hash and CELL_VERSION (and
    PHYSICS_VERSION when one of its methods is calibrated on the physics pipeline)."""
    body = {k: v for k, v in spec.items() if k != "runtime"}
    key = {"spec": body, "dataset": dataset_digest, "version": CELL_VERSION}
    if _uses_physics(spec.get("methods", ())):
        key["physics_version"] = PHYSICS_VERSION
    return _digest(key)


def cell_dir(root, key: str) -> Path:
    """The folder of the cell with this key under the study's cell root."""
    return Path(root) / key[:16]


def is_done(root, key: str) -> bool:
    """True when the cell's folder is complete (its cell.json names this key)."""
    f = cell_dir(root, key) / "cell.json"
    if not f.is_file():
        return False
    try:
        return json.loads(f.read_text()).get("key") == key
    except (OSError, ValueError):
        return False


def load_cell(root, key: str) -> tuple:
    """(Predictions, cell.json dict) of a finished cell; the predictions carry each method's uncertainty note
    (what its σ cannot promise) from the cell's metrics.csv."""
    from .metrics import Predictions, read_metrics_csv, uncertainty_note_of
    d = cell_dir(root, key)
    preds = Predictions.read_csv(d / "predictions.csv")
    if (d / "metrics.csv").is_file():
        notes = {m["method"]: uncertainty_note_of(m) for m in read_metrics_csv(d / "metrics.csv")}
        preds.notes.update({name: note for name, note in notes.items() if note})
    return preds, json.loads((d / "cell.json").read_text())


# --- what one cell computes -------------------------------------------------------------------------------
class _Split:
    """A dataset as the harness reads it: ``meta`` and ``split(which)`` over given train/test sequences."""

    def __init__(self, meta: dict, train: list, test: list):
        self.meta, self._parts = meta, {"train": list(train), "test": list(test)}

    def split(self, which: str) -> list:
        return list(self._parts[which])


def _share_key(spec: dict, meta: dict, digest: str) -> str:
    """What the views and the test reconstructions depend on (never the robot's stiffness or the map)."""
    cam = meta["camera"]
    robot = meta["robot"]
    return _digest({"dataset": digest, "K": cam["K"], "R": cam["R_CB"], "t": cam["t_CB"],
                    "radius": robot["radius"], "length": robot["length"], "tip_cap": meta.get("tip_cap", "flat"),
                    "plane": meta.get("plane"), "views": [spec["segmentation"], spec["depth"]],
                    "input": [spec["perturbation"], spec["magnitude"]] if spec.get("input") else None,
                    "n_train": spec.get("n_train"), "seed": spec["seed"], "quick": spec["quick"]})


def _run_cache(share: str):
    from .method import RunCache
    if share not in _SHARED:
        _SHARED[share] = RunCache()
        while len(_SHARED) > _SHARED_MAX:
            _SHARED.popitem(last=False)
    _SHARED.move_to_end(share)
    base = _SHARED[share]
    return RunCache(views=base.views, reconstruction=base.reconstruction)


def train_subset(train: list, n: int | None, seed: int) -> list:
    """The first n of a seeded permutation of the training sequences (nested in n; None: all), in split order."""
    if n is None or n >= len(train):
        return list(train)
    if n < 1:
        raise ValueError(f"n_train must be >= 1, got {n}")
    pick = np.sort(np.random.default_rng([seed, 7919]).permutation(len(train))[:n])
    return [train[i] for i in pick]


def _summary(records: dict) -> dict:
    cal = {}
    for label, r in (records.get("calibration") or {}).items():
        cal[label] = {k: r.get(k) for k in ("youngs_modulus_Pa", "tendon_offset_m", "gain", "exponent",
                                             "converged", "frames_used", "seconds")}
    infl = {m: {k: (r.get("error_model") or {}).get(k) for k in ("inflation", "prior_inflation", "std_scale",
                                                                 "check_coverage_2sigma", "noise_form",
                                                                 "decision_temperature")}
            for m, r in records.items() if isinstance(r, dict) and "error_model" in r}
    train = {m: {k: r[k] for k in TRAINING_RECORDS if k in r}
             for m, r in records.items() if isinstance(r, dict) and "epochs_trained" in r}
    return {"calibration": cal, "error_model": infl, "training": train}


def compute_cell(spec: dict, data: str, digest: str, out: Path) -> dict:
    """Run one cell's methods on its dataset variant into folder ``out`` (predictions.csv, metrics.csv);
    returns the cell's summary (timings, calibration, runtime rows)."""
    import rigdata
    from . import perturb
    from .harness import run_comparison
    from .method import RunConfig
    from .metrics import write_metrics_csv
    from .registry import method_class
    from softforce.views import ViewSpec

    t0 = time.perf_counter()
    ds = rigdata.load_dataset(data, validate=False)          # the study validated it once
    meta = perturb.apply_declared(ds.meta, spec["perturbation"], spec["magnitude"])
    train = train_subset(ds.split("train"), spec.get("n_train"), spec["seed"])
    test = list(ds.split("test"))
    if spec.get("max_test_frames"):
        test = _cap_frames(test, int(spec["max_test_frames"]))
    runtime = spec.get("runtime", {})
    spec_views = ViewSpec(spec["segmentation"], spec["depth"])
    config = RunConfig(quick=spec["quick"], seed=spec["seed"], checkpoints=dict(runtime.get("checkpoints", {})),
                       progress=False, workdir=Path(runtime.get("workdir", out / "work")), epochs=spec.get("epochs"),
                       patience=spec.get("patience"), precision=spec.get("precision"), views=spec_views,
                       calibration_frames=spec.get("calibration_frames"))
    config.cache = _run_cache(_share_key(spec, meta, digest))
    if spec.get("input"):
        from .perturbed_inputs import InputPerturbed, NoisyDepthViews
        p = perturb.perturbation(spec["perturbation"])
        if p.name == "depth_noise":
            noisy = {}                       # one NoisyDepthViews per view spec of this cell (never another cell's)
            for name in spec["methods"]:
                vs = method_class(name).views or spec_views
                if vs not in noisy:
                    noisy[vs] = config.cache.views[vs] = NoisyDepthViews(
                        vs, meta, train, apply=p.apply, magnitude=spec["magnitude"], targets=[s.name for s in test],
                        noise_seed=spec["seed"], seed=spec["seed"])
        else:
            test = [InputPerturbed(s, p.apply, spec["magnitude"], spec["seed"]) for s in test]
    if runtime.get("calibration_from"):
        _load_calibration(config.cache, runtime["calibration_from"])
    result = run_comparison(_Split(meta, train, test), list(spec["methods"]), config, progress=False)
    out.mkdir(parents=True, exist_ok=True)
    calibration_sha = _save_calibration(config.cache, out) if spec.get("share_calibration") else None
    result.predictions.write_csv(out / "predictions.csv")
    write_metrics_csv(result.predictions.metrics() if result.predictions.rows else [], out / "metrics.csv")
    rows = [dict(r, info={seq: {k: v for k, v in i.items() if k != "messages"} | {
        "messages": dict(list((i.get("messages") or {}).items())[:3])} for seq, i in r["info"].items()})
        for r in result.runtime]
    return {"seconds": time.perf_counter() - t0, "skipped": result.skipped, "runtime": rows,
            "calibration_sha256": calibration_sha, "calibration_from": runtime.get("calibration_from"),
            "n_train": len(train), "n_test_frames": sum(len(s) for s in test), **_summary(config.records)}


CALIBRATION_FILE = "calibration.pkl"


def _save_calibration(cache, out: Path) -> str:
    """Write the run's rig and rod-model calibrations (RunCache.calibration, .model_calibration) to
    out/calibration.pkl -> its SHA-256 (kept in cell.json and checked before the file is read)."""
    import pickle
    data = pickle.dumps({"calibration": cache.calibration, "model_calibration": cache.model_calibration})
    (out / CALIBRATION_FILE).write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def _load_calibration(cache, cell_folder) -> None:
    """Put the calibrations a finished cell saved into ``cache``: only this study's own file, whose SHA-256
    matches the one its cell.json recorded (ValueError otherwise)."""
    import pickle
    folder = Path(cell_folder)
    want = json.loads((folder / "cell.json").read_text()).get("calibration_sha256")
    data = (folder / CALIBRATION_FILE).read_bytes()
    if not want or hashlib.sha256(data).hexdigest() != want:
        raise ValueError(f"{folder / CALIBRATION_FILE}: SHA-256 does not match its cell.json; delete the cell "
                         "folder to recompute it")
    saved = pickle.loads(data)           # noqa: S301 - written by this study, digest checked above
    cache.calibration.update(saved["calibration"])
    cache.model_calibration.update(saved["model_calibration"])


def _cap_frames(test: list, n: int) -> list:
    """Whole test sequences in split order until about n frames (at least one sequence)."""
    out, total = [], 0
    for s in test:
        if out and total + len(s) > n:
            break
        out.append(s)
        total += len(s)
    return out


if __name__ == "__main__":      # pragma: no cover
    import sys
    sys.exit("compare.cells is a library; run python -m compare.study")
