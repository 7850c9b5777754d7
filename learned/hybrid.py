"""Hybrid heads on a frozen, trained encoder: the hybrid configurations (HYBRID_SPECS) trained cheaply.

``train_hybrid(name, sequences, base_checkpoint, ...)`` starts a hybrid network from a trained Table I network
of the same family (its base: e.g. TMCAlexPWMNet for ``tmcalexpwmnet-token``), keeps that network's AlexNet
encoder and Feature-pwm branch frozen, computes the encoder's view features of every training frame once,
and trains the rest (cross-attention with the physics token, LSTM, Gaussian head) on those features. An epoch
then costs a fraction of a second on the CPU instead of a minute: the encoder is what costs, and the base
network (a row of the comparison anyway) has trained it on the same split. The epoch with the lowest
validation loss is kept, and training stops after the base config's ``patience`` epochs without a lower one
(early stopping on the base network's held-out validation sequences).
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from .checkpoint import load_checkpoint, save_checkpoint
from .config import get_config
from .data import FrameStore
from .model import ALL_VIEWS, HYBRID_SPECS, SPECS, ForceNet, build_model
from .training import _batches, _check_out_dir, _lr, _masked_loss, one_thread, split_sequences, stopped_early

__all__ = ["train_hybrid", "encoder_features", "HEAD_LR"]

HEAD_LR = 1e-3          # learning rate of the heads (AdamW, cosine over the epochs)


@torch.no_grad()
def encoder_features(model: ForceNet, store: FrameStore, batch: int = 64) -> torch.Tensor:
    """A FrameStore's frames through the model's (frozen, eval-mode) encoder -> (N, views, feature_dim)."""
    was = model.training
    model.eval()
    out = []
    for i in range(0, len(store), batch):
        frames = {v: store.data[v][i:i + batch] for v in model.spec.views}
        out.append(torch.stack(model.view_features(frames), dim=1))
    model.train(was)
    return torch.cat(out, dim=0)


def _feature_store(store: FrameStore, feats: torch.Tensor) -> FrameStore:
    """A FrameStore whose only "view" is the encoder features (N, V, d): batches of features, not images."""
    clone = object.__new__(FrameStore)
    clone.__dict__.update(store.__dict__)
    clone.views = ("features",)
    clone.data = {k: v for k, v in store.data.items() if k not in ALL_VIEWS}
    clone.data["features"] = feats
    return clone


@torch.no_grad()
def _start_from(model: ForceNet, base: dict[str, Any]) -> list[str]:
    """Copy every tensor of the base network's state whose name and shape fit -> the names left untouched.

    The output layer starts so that the hybrid begins where it should: a residual network at a zero
    correction (the physics force), a Gaussian head's means at the base network's own output; the
    log-variances at 0 (the training split's variance).
    """
    own = model.state_dict()
    fit = {k: v for k, v in base["state"].items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(fit, strict=False)
    model.set_normalisation(base["normalisation"])
    last = model.decoder[-1]
    prefix = f"decoder.{len(model.decoder) - 1}"
    k = model.spec.out_dim
    if f"{prefix}.weight" not in fit:
        last.weight.zero_()
        last.bias.zero_()
        w, b = base["state"].get(f"{prefix}.weight"), base["state"].get(f"{prefix}.bias")
        if not model.spec.residual and w is not None and w.shape == last.weight[:k].shape:
            last.weight[:k] = w
            last.bias[:k] = b
            fit.update({f"{prefix}.weight": w, f"{prefix}.bias": b})
    return sorted(set(own) - set(fit))


def _frozen(model: ForceNet) -> None:
    """Freeze the encoder and the Feature-pwm branch: what the features were computed with."""
    model.encoder.requires_grad_(False)
    if hasattr(model, "pwm_net"):
        model.pwm_net.requires_grad_(False)


@torch.inference_mode()
def _val_loss(model: ForceNet, store: FrameStore, length: int) -> float:
    was = model.training
    model.eval()
    samples = store.window_samples(length)
    total, count = 0.0, 0.0
    for i in range(0, len(samples), 16):
        inputs, target, valid = store.batch(samples[i:i + 16], length)
        pred = model.forward_features(inputs["features"], inputs["pwm"], inputs.get("physics"))
        loss, n = _masked_loss(model, pred, target, valid)
        total, count = total + float(loss) * float(n), count + float(n)
    model.train(was)
    return total / max(count, 1.0)


def train_hybrid(name: str, sequences: list, base_checkpoint: str | Path, out_dir: str | Path,
                 physics: dict | None = None, loss_weight: dict | None = None, epochs: int = 40,
                 seed: int = 0, progress: bool = True, lr: float = HEAD_LR) -> Path:
    """Train hybrid ``name``'s heads on a trained base network's frozen encoder -> Path of its checkpoint.

    ``sequences``: the training sequences the base was trained on (the same validation split, by the base's
    ``split_seed``);
    ``physics`` {sequence name: (T, 13) pack_physics} for a network with a physics input; ``loss_weight``
    {name: (T,)} (0: in the input windows, not in the loss). The checkpoint ``out_dir/<name>.pt`` holds the
    epoch of lowest validation loss; a finished one for the same base, seed and epochs is returned at once.
    """
    if name not in HYBRID_SPECS:
        raise ValueError(f"name must be a hybrid network ({', '.join(HYBRID_SPECS)}), got {name!r}")
    spec = HYBRID_SPECS[name]
    if (spec.physics != "none") != (physics is not None):
        raise ValueError(f"{name} {'needs' if spec.physics != 'none' else 'takes no'} physics estimates (physics=)")
    if not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be a positive integer, got {epochs!r}")
    base = load_checkpoint(base_checkpoint)
    bs = base["spec"]
    if base["name"] not in SPECS or tuple(bs["views"]) != spec.views or bs["fusion"] != spec.fusion \
            or bs["temporal"] != spec.temporal:
        raise ValueError(f"base checkpoint {str(base_checkpoint)!r} holds {base['name']!r}, not a Table I network "
                         f"of {name}'s architecture (views {spec.views}, {spec.fusion}, temporal {spec.temporal})")
    out = Path(out_dir)
    _check_out_dir(out)
    path = out / f"{name}.pt"
    tag = {"base_digest": base["digest"], "seed": int(seed), "epochs": int(epochs), "lr": float(lr),
           "patience": int(base["config"].get("patience", 0))}
    if path.exists():
        done = load_checkpoint(path, expected_name=name)
        if done.get("hybrid") == tag:
            return path
    cfg = get_config(base["config"])
    train_seqs, val_seqs = split_sequences(list(sequences), cfg.val_fraction, cfg.split_seed)
    if [str(getattr(s, "name", "")) for s in train_seqs] != list(base.get("train_names", [])):
        raise ValueError(f"base checkpoint {str(base_checkpoint)!r} was trained on other sequences")
    torch.manual_seed(seed)
    model = build_model(name, cfg)
    fresh = _start_from(model, base)
    _frozen(model)
    stores = []
    for seqs in (train_seqs, val_seqs):
        if not seqs:
            stores.append(None)
            continue
        images = FrameStore(seqs, ALL_VIEWS if spec.needs_pretraining else spec.views, cfg.image_size,
                            physics=physics, loss_weight=loss_weight)
        stores.append(_feature_store(images, encoder_features(model, images)))
    store, val_store = stores
    with one_thread():                  # the heads' small ops: more threads only spin (measured 18x slower with 2)
        history, best = _train_heads(model, store, val_store, cfg, epochs, seed, lr, name, progress)
    save_checkpoint(path, {"name": name, "spec": dataclasses.asdict(spec), "config": cfg.to_dict(),
                           "state": {k: v.cpu() for k, v in model.state_dict().items()},
                           "epoch": int(np.argmin([h.get("val_loss", h["train_loss"]) for h in history])) + 1,
                           "seed": int(seed), "normalisation": model.normalisation(), "history": history,
                           "best_val": float(best), "train_names": store.names,
                           "val_names": val_store.names if val_store is not None else [],
                           "hybrid": tag, "base_checkpoint": str(base_checkpoint), "initialised_fresh": fresh})
    return path


def _train_heads(model: ForceNet, store: FrameStore, val_store: FrameStore | None, cfg, epochs: int, seed: int,
                 lr: float, name: str, progress: bool) -> tuple[list, float]:
    """The training loop of train_hybrid on feature stores; leaves the best validation epoch's weights in
    ``model`` -> (history, best validation loss)."""
    spec = model.spec
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=cfg.weight_decay)
    length = cfg.seq_len if spec.temporal else 1
    per_batch = max(1, cfg.batch_size // length)
    head_cfg = dataclasses.replace(cfg, lr=lr, epochs=epochs)
    history, best, best_state = [], math.inf, None
    for epoch in range(epochs):
        torch.manual_seed(int(np.random.default_rng([seed, epoch, 11]).integers(0, 2**62)))
        for group in opt.param_groups:
            group["lr"] = _lr(head_cfg, epoch)
        rng = np.random.default_rng([seed, epoch])
        samples = store.window_samples(length, rng) if spec.temporal else store.frame_samples()
        order = rng.permutation(len(samples))
        model.train()
        model.encoder.eval()
        t0, total, count = time.perf_counter(), 0.0, 0.0
        for i, j in _batches(len(order), per_batch, length):
            inputs, target, valid = store.batch(samples[order[i:j]], length)
            pred = model.forward_features(inputs["features"], inputs["pwm"], inputs.get("physics"))
            loss, n = _masked_loss(model, pred, target, valid)
            if not math.isfinite(loss.item()):
                raise ValueError(f"{name}: the head's training loss became {loss.item()} in epoch {epoch + 1}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            total, count = total + loss.item() * n.item(), count + n.item()
        record = {"epoch": epoch + 1, "lr": _lr(head_cfg, epoch), "train_loss": total / max(count, 1.0),
                  "seconds": time.perf_counter() - t0}
        if val_store is not None:
            record["val_loss"] = _val_loss(model, val_store, length)
        history.append(record)
        score = record.get("val_loss", record["train_loss"])
        if score < best:
            best, best_state = score, {k: v.detach().clone() for k, v in model.state_dict().items()}
        if progress:
            tqdm.write(f"{name} head epoch {epoch + 1}/{epochs}: train {record['train_loss']:.4f}"
                       + (f" val {record['val_loss']:.4f}" if "val_loss" in record else ""))
        if stopped_early(history, cfg.patience):     # the base config's patience (0: all epochs)
            break
    model.load_state_dict(best_state)
    return history, best
