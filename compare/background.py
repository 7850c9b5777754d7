"""Training a run's networks in background processes while the physics methods run (``compare.run
--train-workers N``).

A network's training is its own arithmetic on small tensors: on the 2-core machine one training on two torch
threads is only 1.03-1.43x faster than on one, so two one-thread trainings side by side do 1.4-1.9x the work
of one two-thread training. Each worker process trains whole networks, one torch thread each, at the lowest
CPU priority, so that the physics methods of the main process keep their core and their per-frame timings.
A worker trains into the run's work folder exactly what the network method's ``fit`` would train there (the
same views, epochs and seed); ``fit`` then finds the finished checkpoint and loads it.

Networks that share the PWM pre-training (MCAlexPWMNet, TMCAlexPWMNet and a hybrid's base) train one after
the other in one task, so that the shared ``pwmnet.pt`` is written once; the tasks start longest first.
A worker that fails for any reason other than bad input (a ``ValueError``, which the method's own ``fit``
would raise again) is reported, and the main process then trains that network itself, resuming from what
the worker saved.
"""
from __future__ import annotations

import dataclasses
import os
import queue
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from .cell_runner import init_worker, worker_context
from .method import RunCache, RunConfig
from .registry import create_method

__all__ = ["BackgroundTraining", "background_models"]


def background_models(methods: list) -> list[str]:
    """The model names that ``methods`` (Method instances) would train in their ``fit``, in order, duplicates
    removed: each method's ``background_models()``."""
    return list(dict.fromkeys(name for m in methods for name in m.background_models()))


def _tasks(models: list[str]) -> list[list[str]]:
    """Models -> tasks (lists trained one after the other in one worker), the longest first: the models that
    need the PWM pre-training share one task (the temporal network first: it is the longest and the hybrids'
    base), every other model is a task of its own, the later ones of ``models`` first (in Table I's order, the
    larger networks)."""
    import learned
    nets = {n: learned.build_model(n, "small") for n in models}
    pwm = sorted((n for n in models if nets[n].needs_pwm_net), key=lambda n: not nets[n].spec.temporal)
    rest = [n for n in reversed(models) if n not in pwm]
    return ([pwm] if pwm else []) + [[n] for n in rest]


_EVENTS = None       # in a worker: the queue on which it announces each model it has trained


def _init_worker(threads: int, events) -> None:
    """A worker's set-up: the lowest CPU priority, ``threads`` torch threads, the queue it announces models on."""
    global _EVENTS
    _EVENTS = events
    if hasattr(os, "nice"):
        os.nice(19)
    init_worker(threads)


def _train_task(root: str, names: list[str], config: RunConfig) -> dict:
    """Worker: train ``names`` on the dataset at ``root`` as their methods' ``fit`` would -> {name: {"path",
    "seconds", "pid", "checkpoint_existed"}} (a finished checkpoint already there returns at once)."""
    import rigdata
    from .harness import views_for
    ds = rigdata.load_dataset(root)
    train = list(ds.split("train"))
    out = {}
    for name in names:
        t0 = time.perf_counter()
        method = create_method(name, config)
        views = views_for(method, config, ds.meta, train)
        folder = Path(config.workdir) / "learned"
        existed = (folder / f"{name}.pt").exists()
        path = method._train([views.wrap(s) for s in train], folder)
        out[name] = {"path": str(path), "seconds": time.perf_counter() - t0, "pid": os.getpid(),
                     "checkpoint_existed": existed}
        if _EVENTS is not None:      # the next model of this task may take long: say this one is ready now
            _EVENTS.put((name, out[name]))
        if config.progress:
            print(f"compare: {name} trained in a background process ({out[name]['seconds']:.0f} s)", flush=True)
    return out


class BackgroundTraining:
    """The networks of one run training in ``workers`` processes of ``threads`` torch threads each.

    ``wait(name)`` blocks until that model is trained and returns its {"path", "seconds", "pid",
    "checkpoint_existed"} (None when it was not trained here, or its worker failed: the caller then trains
    it); ``ready(name)`` and ``finished()`` ask without waiting; ``close()`` waits for all of them and ends
    the workers. Use as a context manager.

    Example: ``with BackgroundTraining(ds.root, ["scalexnet", "mcalexnet"], config) as bg: bg.wait("mcalexnet")``.
    """

    def __init__(self, root, models: list[str], config: RunConfig, workers: int = 2, threads: int = 1):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        self.models = list(models)
        self.done: dict[str, dict] = {}
        self.failed: dict[str, str] = {}
        self._progress = config.progress
        tasks = _tasks(self.models)
        # the workers get a copy of the run's settings without its shared state (views, caches, records)
        quiet = dataclasses.replace(config, cache=RunCache(), records={})
        ctx = worker_context()
        self._events = ctx.Queue()
        self._pool = ProcessPoolExecutor(max(1, min(workers, len(tasks))), mp_context=ctx,
                                         initializer=_init_worker, initargs=(threads, self._events)) if tasks else None
        self._future = {}
        for task in tasks:
            fut = self._pool.submit(_train_task, str(root), task, quiet)
            for name in task:
                self._future[name] = fut

    def _collect(self, timeout: float = 0.0) -> None:
        """Take the workers' announcements of trained models (waiting up to ``timeout`` s for the first)."""
        try:
            while True:
                name, record = self._events.get(timeout=timeout) if timeout else self._events.get_nowait()
                self.done[name] = record
                timeout = 0.0
        except queue.Empty:
            pass

    def wait(self, name: str) -> dict | None:
        """Block until model ``name`` is trained -> {"path", "seconds", "pid", "checkpoint_existed"}; None if it
        is not trained here or its worker failed (reported once). A ValueError of its training (bad input) is
        raised here."""
        fut = self._future.get(name)
        if fut is None or name in self.failed:
            return None
        while name not in self.done and not fut.done():
            self._collect(timeout=1.0)
        if name in self.done:
            return self.done[name]
        try:
            self.done.update(fut.result())
        except ValueError:
            raise
        except Exception as e:       # a broken worker (killed, out of memory): the main process trains instead
            why = f"{type(e).__name__}: {e}"
            for n, f in self._future.items():
                if f is fut and n not in self.done:
                    self.failed[n] = why
            print(f"compare: warning: the background training of {name} failed ({why}); training it in the "
                  "main process", flush=True)
        return self.done.get(name)

    def ready(self, name: str) -> bool:
        """True when model ``name`` needs no waiting: trained, failed, or not trained here."""
        fut = self._future.get(name)
        self._collect()
        return fut is None or name in self.done or fut.done()

    def finished(self) -> bool:
        """True when every training of this pool has ended (trained or failed)."""
        return all(f.done() for f in self._future.values())

    def close(self) -> None:
        """Wait for every model (failures reported as in ``wait``) and end the worker processes."""
        if self._pool is None:
            return
        try:
            for name in self.models:
                try:
                    self.wait(name)
                except ValueError:
                    pass            # the method's own fit raises it again, and the harness reports it
        finally:
            self._end()

    def terminate(self) -> None:
        """End the workers now, trainings unfinished (what they saved is resumed by a later run)."""
        if self._pool is None:
            return
        for proc in list(getattr(self._pool, "_processes", {}).values()):   # the executor has no public kill
            proc.terminate()
        self._end()

    def _end(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None
        self._events.close()

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is not None:            # an error or an interrupt in the main process: do not wait for them
            self.terminate()
        self.close()
