"""Run methods on one dataset: fit each on the train split, predict every test sequence, time every frame."""
from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass, field

import numpy as np
from tqdm.auto import tqdm

from .background import BackgroundTraining, background_models
from .method import Method, Prediction, RunConfig
from .metrics import Predictions
from .registry import create_method
from softforce.views import ViewSpec, Views, describe


@dataclass
class RunResult:
    """Everything a run produced: predictions, per-method runtime rows, methods run, skipped methods {name: why},
    and the order the methods ran in (``fit_order``)."""

    predictions: Predictions
    runtime: list = field(default_factory=list)
    methods: dict = field(default_factory=dict)
    skipped: dict = field(default_factory=dict)
    fit_order: list = field(default_factory=list)


def _runtime_row(method: Method, fit_s: float, wall_s: float, frame_s: np.ndarray, valid: np.ndarray,
                 info: dict) -> dict:
    n = len(frame_s)
    return {"method": method.name, "label": method.label, "family": method.family,
            "fit_s": float(fit_s), "predict_s": float(wall_s),
            "ms_per_frame": float(1e3 * np.mean(frame_s)) if n else float("nan"),
            "ms_per_frame_median": float(1e3 * np.median(frame_s)) if n else float("nan"),
            "n_frames_total": int(n), "n_valid": int(valid.sum()), "n_failed": int(n - valid.sum()),
            "info": info}


def views_for(method: Method, config: RunConfig, meta: dict, train: list) -> Views:
    """The Views (segmentation + depth backends) that feed ``method``: its own ViewSpec or the run's, shared."""
    spec = method.views if method.views is not None else (config.views or ViewSpec())
    cache = config.cache.views
    if spec not in cache:
        cache[spec] = Views(spec, meta, train, fcn_weights=config.fcn_weights, dpt_weights=config.dpt_weights,
                            seed=config.seed, progress=config.progress)
    return cache[spec]


def run_method(method: Method, train: list, test: list, meta: dict, predictions: Predictions,
               progress: bool = True) -> dict:
    """Fit one method on the training sequences and predict all test sequences, both seen through the
    method's views, into ``predictions``; returns its runtime row."""
    views = views_for(method, method.config, meta, train)
    train, test = [views.wrap(s) for s in train], [views.wrap(s) for s in test]
    method.record("views", {"label": views.label, **describe(views.spec)})
    t0 = time.perf_counter()
    method.fit(train, meta)
    fit_s = time.perf_counter() - t0 + method.background_fit_s
    frame_s, valid, wall, infos, stages = [], [], 0.0, {}, {}
    for seq in tqdm(test, desc=f"{method.name}: test sequences", disable=not progress):
        true = np.asarray(seq["force"], float)
        t1 = time.perf_counter()
        pred = method.predict(seq)
        dt = time.perf_counter() - t1
        if not isinstance(pred, Prediction):
            raise TypeError(f"{method.name}.predict must return a Prediction, got {type(pred).__name__}")
        if pred.forces.shape != true.shape:
            raise ValueError(f"{method.name} predicted shape {pred.forces.shape} for sequence {seq.name} "
                             f"with forces of shape {true.shape}")
        wall += dt
        per = pred.frame_seconds if pred.frame_seconds is not None else np.full(len(true), dt / max(len(true), 1))
        frame_s.append(per)
        valid.append(pred.valid)
        for stage, sec in pred.info.pop("stage_seconds", {}).items():
            stages.setdefault(stage, []).append(np.asarray(sec, float))
        if pred.info:
            infos[seq.name] = pred.info
        predictions.add(method.name, seq.name, np.arange(len(true)), true, pred.forces, pred.std,
                        contact=_true_contact(seq), contact_pred=pred.contact)
    if getattr(method, "uncertainty_note", ""):
        predictions.notes[method.name] = method.uncertainty_note
    frame_s = np.concatenate(frame_s) if frame_s else np.zeros(0)
    valid = np.concatenate(valid) if valid else np.zeros(0, bool)
    row = _runtime_row(method, fit_s, wall, frame_s, valid, infos)
    row["stage_ms"] = {k: float(1e3 * np.mean(np.concatenate(v))) for k, v in stages.items()}
    return row


def _true_contact(seq) -> np.ndarray | None:
    """A test sequence's true contact (T,) bool from its flags (None when the dataset records none)."""
    return np.asarray(seq["contact"], bool) if "contact" in seq.keys() else None


def _next_method(queue: list, methods: dict, background) -> str:
    """Take the next method to run from ``queue`` (names): the first physics method, else the first whose
    background trainings are done, else the first (whose trainings the caller then waits for)."""
    ready = [n for n in queue if methods[n].family == "physics"] or [
        n for n in queue if all(background.ready(m) for m in methods[n].background_models())]
    name = ready[0] if ready else queue[0]
    queue.remove(name)
    return name


def run_comparison(dataset, names: list, config: RunConfig, progress: bool = True, train_workers: int = 0,
                   train_threads: int = 1) -> RunResult:
    """Fit and evaluate each named method on dataset's train/test split -> RunResult (methods in ``names`` order).

    A method that cannot run on this dataset (its fit or predict raises ValueError, e.g. the oracle on data
    without ground-truth centrelines) is skipped with the reason; the others still run.
    ``train_workers`` > 0 (and a dataset read from a folder): the networks train in that many background
    processes of ``train_threads`` torch threads each (compare.background) while this process runs the
    physics methods, then each other method as soon as the networks it needs are trained; it uses one torch
    thread until every training is done. The workers are started processes (forkserver or spawn), so a script
    that calls this with ``train_workers`` > 0 needs Python's ``if __name__ == "__main__":`` guard.
    """
    train, test = list(dataset.split("train")), list(dataset.split("test"))
    if not test:
        raise ValueError("dataset has no test sequences (split['test'] is empty)")
    if isinstance(train_workers, bool) or not isinstance(train_workers, int) or train_workers < 0:
        raise ValueError(f"train_workers must be a non-negative integer, got {train_workers!r}")
    methods = {name: create_method(name, config) for name in names}
    models = background_models(list(methods.values())) if train_workers else []
    background = None
    if models and getattr(dataset, "root", None) is not None:
        import torch
        threads = torch.get_num_threads()
        background = BackgroundTraining(dataset.root, models, config, train_workers, train_threads)
        torch.set_num_threads(1)
    queue = list(names)
    done: dict = {}
    result = RunResult(Predictions())
    with background if background is not None else nullcontext():
        while queue:
            name = queue.pop(0) if background is None else _next_method(queue, methods, background)
            method = methods[name]
            if background is not None:
                for model in method.background_models():
                    try:
                        background.wait(model)
                    except ValueError:
                        pass           # bad input: the method's own fit meets it again and is skipped for it
                finished = background.finished()
                if finished:
                    background.close()         # collects every training's record and ends the workers
                config.cache.trained.update(background.done)
                if finished:                   # no worker left: this process gets its torch threads back
                    torch.set_num_threads(threads)
                    background = None
            scratch = Predictions()
            try:
                row = run_method(method, train, test, dataset.meta, scratch, progress)
            except ValueError as e:
                result.skipped[name] = str(e)
                print(f"compare: skipped {name}: {e}", flush=True)
                continue
            done[name] = (scratch, row)
            result.fit_order.append(name)
            if progress:
                where = " in a background process" if method.background_fit_s else ""
                print(f"compare: {name} done: fit {row['fit_s']:.1f} s{where}, {row['ms_per_frame']:.1f} ms/frame, "
                      f"{row['n_failed']} of {row['n_frames_total']} frames without a trusted estimate", flush=True)
        if background is not None:         # only methods without networks ran after all
            background.close()
            torch.set_num_threads(threads)
    for name in names:                 # in the order asked for, whatever order they ran in
        if name in done:
            scratch, row = done[name]
            result.predictions.rows.extend(scratch.rows)
            result.predictions.notes.update(scratch.notes)
            result.runtime.append(row)
            result.methods[name] = methods[name]
    return result
