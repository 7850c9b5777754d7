"""Inference: load a trained checkpoint and predict per-frame tip forces for a sequence."""
from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from .checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint
from .data import prepare_sequence
from .distributed import check_device
from .model import ALL_VIEWS, ForceNet

__all__ = ["Predictor", "load_predictor"]


class Predictor:
    """A trained network ready for inference: ``predict_sequence(seq) -> (T, 3)`` forces in N.

    For the LSTM model each frame's force is the last output of the LSTM run over the
    ``seq_len`` frames ending at it (``lstm_mode="window"``, the training regime; the first
    frames use the history they have), or of one run over the whole sequence ("stateful").
    """

    def __init__(self, model: ForceNet, device: Any = None, batch_size: int = 64,
                 lstm_mode: str = "window", checkpoint: dict | None = None):
        if lstm_mode not in ("window", "stateful"):
            raise ValueError(f"lstm_mode must be 'window' or 'stateful', got {lstm_mode!r}")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
        self.device = check_device(device) if device is not None else torch.device("cpu")
        self.model = model.to(self.device).eval()
        self.name = model.name
        self.config = model.cfg
        self.batch_size, self.lstm_mode = batch_size, lstm_mode
        self.history = (checkpoint or {}).get("history", [])

    @torch.inference_mode()
    def predict_sequence(self, seq: Any, physics: np.ndarray | None = None) -> np.ndarray:
        """A testbed Sequence (or mapping with rgb, depth, mask, pwm) [+ a hybrid's physics (T, 13),
        learned.pack_physics] -> (T, 3) float64 forces in N."""
        return self.predict_gaussian(seq, physics)[0] if self.model.spec.head == "gaussian" else \
            self._predict_prepared(self._prepare(seq, physics))

    @torch.inference_mode()
    def predict_gaussian(self, seq: Any, physics: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Gaussian-head networks: a sequence [+ physics (T, 13)] -> (mean (T, 3) N, variance (T, 3) N^2)."""
        if self.model.spec.head != "gaussian":
            raise ValueError(f"{self.name} has no Gaussian head")
        out = torch.as_tensor(self._predict_prepared(self._prepare(seq, physics), standardised=True))
        mean, var = self.model.gaussian(out.to(self.model.out_std.dtype))
        return mean.double().numpy(), var.double().numpy()

    def _prepare(self, seq: Any, physics: np.ndarray | None) -> dict[str, torch.Tensor]:
        model = self.model
        views = ALL_VIEWS if model.spec.needs_pretraining else model.spec.views
        data = prepare_sequence(seq, views, model.cfg.image_size, targets=())
        if physics is not None:
            if model.spec.physics == "none":
                raise ValueError(f"{self.name} takes no physics input")
            p = torch.as_tensor(np.asarray(physics, np.float32))
            if tuple(p.shape) != (data["pwm"].shape[0], 13) or not bool(torch.isfinite(p).all()):
                raise ValueError(f"physics must be finite (T={data['pwm'].shape[0]}, 13), got {tuple(p.shape)}")
            data["physics"] = p
        return data

    @torch.inference_mode()
    def predict_arrays(self, rgb: np.ndarray, depth: np.ndarray | None, mask: np.ndarray | None,
                       pwm: np.ndarray) -> np.ndarray:
        """(T,H,W,3) uint8, (T,H,W) m, (T,H,W) bool, (T,4) -> (T, 3) float64 forces in N."""
        seq = {"rgb": rgb, "depth": depth, "mask": mask, "pwm": pwm}
        return self.predict_sequence(seq)

    def _predict_prepared(self, data: dict[str, torch.Tensor], standardised: bool = False) -> np.ndarray:
        model, dev = self.model, self.device
        t = data["pwm"].shape[0]
        physics = data.get("physics")
        fused = []
        for i in range(0, t, self.batch_size):
            frames = {k: v[i:i + self.batch_size].to(dev) for k, v in data.items() if k not in ("pwm", "physics")}
            phys = None if physics is None else physics[i:i + self.batch_size].to(dev)
            fused.append(model.fuse(frames, data["pwm"][i:i + self.batch_size].to(dev), phys))
        fused = torch.cat(fused, dim=0)                                     # (T, fused_dim)
        if not model.spec.temporal:
            out = model.decode(fused[None])[0]
        elif self.lstm_mode == "stateful":
            out = model.decode(fused[None])[0]
        else:
            out = self._windowed(fused)
        if model.spec.is_hybrid:
            out = model.head(out, None if physics is None else physics.to(dev))
            if standardised:
                return out.double().cpu().numpy()
            out = out[..., :model.spec.out_dim]
        forces = out * model.out_std + model.out_mean
        return forces.double().cpu().numpy()

    def _windowed(self, fused: torch.Tensor) -> torch.Tensor:
        model, length = self.model, self.model.cfg.seq_len
        t = fused.shape[0]
        head = model.decode(fused[None, :min(length, t)])[0]               # frames 0 .. L-1
        if t <= length:
            return head
        idx = torch.arange(length, device=fused.device)[None, :] + torch.arange(
            1, t - length + 1, device=fused.device)[:, None]               # windows ending at L..T-1
        tails = []
        per = max(1, (self.batch_size * 4) // length)
        for i in range(0, idx.shape[0], per):
            tails.append(model.decode(fused[idx[i:i + per]])[:, -1])
        return torch.cat([head] + tails, dim=0)


def load_predictor(checkpoint_path: str | os.PathLike, device: Any = None,
                   lstm_mode: str = "window", expected_name: str | None = None) -> Predictor:
    """Checkpoint file written by ``train_model`` -> Predictor (ValueError if missing or invalid).

    The file is verified (see :func:`learned.checkpoint.load_checkpoint`); ``expected_name`` also requires
    it to hold that network. Example:
    ``load_predictor("runs/m/mcalexnet.pt", expected_name="mcalexnet").predict_sequence(ds.split("test")[0])``.
    """
    ckpt = load_checkpoint(checkpoint_path, expected_name=expected_name)
    if ckpt["name"] == "pwmnet":
        raise CheckpointError(f"checkpoint_path {str(checkpoint_path)!r} holds the PWM pre-training "
                              f"network, not a force model")
    return Predictor(model_from_checkpoint(ckpt, str(checkpoint_path)), device=device, lstm_mode=lstm_mode,
                     checkpoint=ckpt)
