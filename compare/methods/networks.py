"""The paper's five networks (Table I), trained here with the small CPU config unless a checkpoint is given.

One factory makes a registered Method per entry of ``learned.TABLE_I`` (its name, label and input-type
columns): `scalexnet`, `mcalexnet`, `mcalexnet-pwm`, `mcalexpwmnet`, `tmcalexpwmnet`.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

import learned

from ..method import InputTypes, Method, Prediction
from ..registry import register

# Training length (the paper: 300 epochs on a GPU). The default run trains the small config's own 30 epochs
# (PWM pre-training 15; the config's early stopping is off, docs/learned.md says why): about 10 s per epoch for all
# five networks together on an idle 2-core machine, several times more on a loaded one. --quick trains 3 (2)
# epochs: a smoke run. --epochs overrides both.
RUN_EPOCHS = {False: {}, True: {"epochs": 3, "pretrain_epochs": 2}}


class NetworkMethod(Method):
    """A Table I network: ``fit`` trains it (small config) or loads ``config.checkpoints[name]``."""

    family = "learned"
    approach = "Learned (end-to-end)"
    model_name = ""

    def _training_overrides(self) -> dict:
        """The training overrides of this run: epochs, PWM pre-training epochs, early-stopping patience, precision."""
        if self.config.epochs is not None:
            out = {"epochs": int(self.config.epochs), "pretrain_epochs": max(1, int(self.config.epochs) // 2)}
        else:
            out = dict(RUN_EPOCHS[bool(self.config.quick)])
        if self.config.patience is not None:
            out["patience"] = int(self.config.patience)
        if self.config.precision is not None:
            out["precision"] = str(self.config.precision)
        return out

    def background_models(self) -> list[str]:
        """The networks this method's fit trains that a background process may train first (compare.background):
        its own, unless it is given a checkpoint."""
        return [] if self.config.checkpoints.get(self.name) else [self.model_name]

    def fit(self, train, meta):
        """Train on the training sequences (resumes/reuses a finished run in the workdir, or loads what a
        background process of this run trained) or load a checkpoint."""
        super().fit(train, meta)
        torch.manual_seed(self.config.seed)
        path = self.config.checkpoints.get(self.name)
        t0 = time.perf_counter()
        if path is None:
            out = Path(self.config.workdir) / "learned"
            background = self.config.cache.trained.get(self.model_name)
            self.background_fit_s = float(background["seconds"]) if background else 0.0
            reused = background["checkpoint_existed"] if background else (out / f"{self.model_name}.pt").exists()
            try:
                path = self._train(train, out)
                self.predictor = learned.load_predictor(path, device="cpu", expected_name=self.model_name)
            except (RuntimeError, KeyError, ValueError) as e:
                if not reused:
                    raise
                # a cached checkpoint from an older version of the networks: train again, once
                print(f"compare: cached {self.name} checkpoint does not load ({str(e).splitlines()[0]}); "
                      "training it again", flush=True)
                for stale in [*out.glob(f"{self.model_name}.*"), *out.glob("pwmnet.*")]:
                    stale.unlink()
                reused = False
                path = self._train(train, out)
                self.predictor = learned.load_predictor(path, device="cpu", expected_name=self.model_name)
            self.record("trained", {"config": "small", "patience": learned.get_config("small").patience,
                                    **self._training_overrides(), "checkpoint": str(path),
                                    "seconds_this_run": time.perf_counter() - t0 + self.background_fit_s,
                                    "trained_in_background_process": background is not None,
                                    "reused_finished_checkpoint": reused})
        else:
            if not Path(path).is_file():
                raise ValueError(f"checkpoint for {self.name} not found: {path}")
            self.record("checkpoint", str(path))
            try:
                self.predictor = learned.load_predictor(path, device="cpu", expected_name=self.model_name)
            except (RuntimeError, KeyError) as e:
                raise ValueError(f"checkpoint {path} does not load as {self.name}: {str(e).splitlines()[0]}") from e
        history = getattr(self.predictor, "history", []) or []
        self.record("epochs_trained", len(history))
        self.record("best_epoch", learned.training.best_epoch(history))
        cfg = self.predictor.config
        self.record("stopped_early", learned.training.stopped_early(history, cfg.patience))
        pwm = self._pwm_history(path)
        if pwm is not None:
            self.record("pretrain_epochs_trained", len(pwm))
            self.record("pretrain_best_epoch", learned.training.best_epoch(pwm))
        self.record("training_epoch_seconds", float(sum(h.get("seconds", 0.0) for h in history)))
        if history:
            self.record("training_precision", str(history[-1].get("precision", "fp32")))
        if history and "val_rmse" in history[-1]:
            self.record("final_val_rmse_N", history[-1]["val_rmse"])

    @staticmethod
    def _pwm_history(path) -> list | None:
        """The PWM pre-training history of the run that wrote checkpoint ``path`` (None: none, or not found)."""
        pwm = Path(path).with_name("pwmnet.pt")
        if not pwm.is_file():
            return None
        try:
            return list(learned.load_checkpoint(pwm, expected_name="pwmnet").get("history", []))
        except ValueError:
            return None

    def _train(self, train, out: Path) -> Path:
        """learned.train_model with the small config and the run's epochs into out -> checkpoint path."""
        return learned.train_model(self.model_name, list(train), config="small", out_dir=out,
                                   seed=int(self.config.seed), device="cpu", progress=self.config.progress,
                                   **self._training_overrides())

    def predict(self, sequence) -> Prediction:
        """Forces (T, 3) N for the whole sequence in one batched pass (time per frame = wall time / T)."""
        forces = np.asarray(self.predictor.predict_sequence(sequence), float)
        return Prediction(forces)


def _network(model: learned.TableIModel) -> type:
    """The registered Method class of one Table I network."""
    inputs = InputTypes(*model.spec.input_types)
    cls = type(f"Net_{model.name.replace('-', '_')}", (NetworkMethod,), {
        "name": model.name, "label": model.label, "inputs": inputs, "model_name": model.name,
        "sensor": "Monocular-vision (RGB)" if not inputs.multi_inputs else "Monocular-vision (RGB + depth + mask)"
                  + (" + PWM" if inputs.pwm_info else ""),
        "description": f"{model.label} (Table I), small CPU config: quarter-width AlexNet at 96x96",
        "__doc__": f"The paper's {model.label}: {model.summary}"})
    return register(cls)


for _model in learned.TABLE_I.values():
    _network(_model)
