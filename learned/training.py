"""Training: the PWM pre-training stage, the force stage, validation, checkpoints and resume."""
from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import random
import time
from pathlib import Path
from typing import Any, Sequence as SequenceT

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DistributedSampler
from tqdm.auto import tqdm

from .checkpoint import CheckpointError, check_optimizer_state, load_checkpoint, save_checkpoint
from .config import NetConfig, get_config
from .data import FrameStore, compute_stats
from .distributed import DistContext, setup_distributed
from .model import ALL_VIEWS, HYBRID_SPECS, MODEL_NAMES, ForceNet, build_model, build_pwm_net

__all__ = ["train_model", "split_sequences", "evaluate_store", "fit_elevation", "best_epoch", "stopped_early"]

# Fields that may change between a run and its resumption (they only extend or shorten it).
_RESUMABLE = {"epochs", "pretrain_epochs", "patience"}
# Fields the PWM pre-training network (time-discrete, concat fusion) does not depend on.
_NOT_PWM_NET = {"seq_len", "lstm_hidden", "lstm_layers", "attn_heads", "pwm_query", "pwm_input"}


def split_sequences(sequences: SequenceT[Any], val_fraction: float, seed: int
                    ) -> tuple[list[Any], list[Any]]:
    """Sequences -> (train, validation) lists, validation = a seeded fraction of whole sequences (the networks
    draw it with ``NetConfig.split_seed``)."""
    sequences = list(sequences)
    n = len(sequences)
    n_val = int(round(val_fraction * n))
    if val_fraction > 0 and n >= 2:
        n_val = max(1, n_val)
    n_val = min(n_val, max(0, n - 1))
    chosen = set(np.random.default_rng(seed).permutation(n)[:n_val].tolist())
    return ([s for i, s in enumerate(sequences) if i not in chosen],
            [s for i, s in enumerate(sequences) if i in chosen])


def _train_sequences(dataset: Any) -> list[Any]:
    if isinstance(dataset, (list, tuple)):
        seqs = list(dataset)
    elif hasattr(dataset, "split"):
        seqs = list(dataset.split("train"))
    else:
        raise ValueError("dataset must be a testbed dataset (with .split) or a list of sequences")
    if not seqs:
        raise ValueError("dataset has no training sequences")
    return seqs


def best_epoch(history: list[dict[str, Any]]) -> int:
    """A training history -> the 1-based epoch of its lowest validation loss (train loss without validation), 0 if empty."""
    scores = [h.get("val_loss", h["train_loss"]) for h in history]
    return int(np.argmin(scores)) + 1 if scores else 0


def stopped_early(history: list[dict[str, Any]], patience: int) -> bool:
    """True when early stopping ends this history: ``patience`` > 0 epochs with validation and none of the last
    ``patience`` epochs lowered the validation loss."""
    if patience <= 0 or not history or "val_loss" not in history[-1]:
        return False
    return len(history) - best_epoch(history) >= patience


@contextlib.contextmanager
def one_thread():
    """Run the block with one torch CPU thread, then restore the count: small layers' many tiny ops (the PWM
    elevation MLP, the hybrid heads) only wait on each other with more (the elevation fit measured 4-5x slower with
    2 threads on a loaded 2-core machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _finished(ckpt: dict[str, Any], epochs: int, patience: int) -> bool:
    """A checkpoint's run is over: all ``epochs`` trained, or stopped early with this ``patience``."""
    return ckpt["epoch"] >= epochs or stopped_early(list(ckpt.get("history", [])), patience)


def _lr(cfg: NetConfig, epoch: int) -> float:
    """Cosine learning-rate schedule over cfg.epochs (a pure function of the epoch: resumable)."""
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / max(1, cfg.epochs)))


def _epoch_seed(seed: int, epoch: int) -> int:
    return int(np.random.default_rng([seed, epoch, 7]).integers(0, 2**62))


def _rng_state() -> dict[str, Any]:
    """The RNG states as plain data and tensors (what a weights_only checkpoint holds)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state = {"torch": torch.get_rng_state(),
             "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)],
             "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, np.asarray(keys, dtype=np.int64).astype(np.uint32), pos, has_gauss, cached))
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _check_resumable(ckpt: dict[str, Any], cfg: NetConfig, seed: int, path: Path) -> None:
    old = {"split_seed": ckpt.get("seed"), **ckpt["config"]}    # before split_seed, the training seed drew it
    diff = sorted(k for k, v in cfg.to_dict().items() if k not in _RESUMABLE and old.get(k) != v)
    if diff:
        raise ValueError(f"checkpoint {str(path)!r} was trained with a different config "
                         f"(fields {diff}); use another out_dir")
    if ckpt.get("seed") != seed:
        raise ValueError(f"checkpoint {str(path)!r} was trained with seed {ckpt.get('seed')}, "
                         f"not {seed}; use the same seed or another out_dir")


def bf16_native(device: torch.device) -> bool:
    """True when ``device`` computes bfloat16 natively (a CUDA GPU that supports it; a CPU with AVX512-BF16 or
    AMX): there autocast to bf16 is faster, elsewhere it is emulated and slower. (oneDNN's own "bf16 supported"
    is also True on AVX-512 CPUs without either, where it emulates bf16: a small training step is then about
    twice as slow as in float32, so it is not what this asks.)"""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        flags = [getattr(torch.cpu, n, None) for n in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
        try:
            return any(bool(f()) for f in flags if f is not None)
        except RuntimeError:
            return False
    return False


def training_precision(cfg: NetConfig, device: torch.device) -> str:
    """The arithmetic of the training steps, "fp32" or "bf16", for ``cfg.precision`` on ``device``."""
    if cfg.precision == "auto":
        return "bf16" if bf16_native(device) else "fp32"
    return cfg.precision


def autocast(precision: str, device: torch.device):
    """The autocast context of a training step at ``precision`` ("fp32": none)."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def _to(inputs: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in inputs.items()}


def _masked_loss(model: ForceNet, pred, target, valid) -> tuple[torch.Tensor, torch.Tensor]:
    """Standardised MSE (a hybrid network: on its standardised output; a Gaussian head: the Gaussian negative
    log-likelihood, constant dropped) over valid steps -> (loss, number of valid steps)."""
    if model.spec.is_hybrid:
        k = model.spec.out_dim
        z = model.normalise_target(target)
        if model.spec.head == "gaussian":
            mean, logvar = pred[..., :k], pred[..., k:]
            err = 0.5 * (logvar + (mean - z) ** 2 * torch.exp(-logvar))
        else:
            err = (pred - z) ** 2
    else:
        err = ((pred - target) / model.out_std) ** 2
    w = valid[..., None].to(err.dtype)
    count = w.sum()
    return (err * w).sum() / (count * err.shape[-1]).clamp_min(1.0), count


def _run(net, model: ForceNet, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
    """One forward pass of ``net`` (the model or its DDP wrapper) on a batch -> the output the loss takes."""
    if model.spec.is_hybrid:
        return net(inputs["rgb"], inputs.get("depth"), inputs.get("mask"), inputs["pwm"],
                   physics=inputs.get("physics"), normalised=True)
    return net(inputs["rgb"], inputs.get("depth"), inputs.get("mask"), inputs["pwm"])


@torch.inference_mode()
def evaluate_store(model: ForceNet, store: FrameStore, device: torch.device,
                   batch_size: int = 64) -> dict[str, Any]:
    """Mean standardised MSE and per-axis RMSE (target units) of ``model`` on a FrameStore."""
    was_training = model.training
    model.eval()
    length = model.cfg.seq_len if model.spec.temporal else 1
    samples = store.window_samples(length) if model.spec.temporal else store.frame_samples()
    per = max(1, batch_size // length)
    sq_std = torch.zeros(model.spec.out_dim, dtype=torch.float64)
    sq_phys = torch.zeros(model.spec.out_dim, dtype=torch.float64)
    n = 0.0
    for i in range(0, len(samples), per):
        inputs, target, valid = store.batch(samples[i:i + per], length)
        inputs = _to(inputs, device)
        target, valid = target.to(device), valid.to(device)
        pred = model(inputs["rgb"], inputs.get("depth"), inputs.get("mask"), inputs["pwm"],
                     **({"physics": inputs["physics"]} if "physics" in inputs else {}))
        w = valid[..., None].to(pred.dtype)
        sq_phys += (((pred - target) ** 2) * w).sum(dim=(0, 1)).double().cpu()
        sq_std += ((((pred - target) / model.out_std) ** 2) * w).sum(dim=(0, 1)).double().cpu()
        n += float(w.sum())
    model.train(was_training)
    return {"loss": float(sq_std.sum() / (n * model.spec.out_dim)),
            "rmse": (sq_phys / n).sqrt().tolist()}


def _fit(model: ForceNet, store: FrameStore, val_store: FrameStore | None, cfg: NetConfig,
         path: Path, ctx: DistContext, seed: int, stop_after: int | None, progress: bool,
         extra: dict[str, Any]) -> dict[str, Any]:
    """Train ``model`` for cfg.epochs or until early stopping (resuming from ``path`` if present); checkpoint
    every epoch (``path``: the last epoch, ``.best.pt``: the best). A finished run with ``cfg.patience`` > 0 ends
    with the best epoch's weights in ``path`` (``state``; the last epoch's in ``last_state``, for resuming)."""
    model.to(ctx.device)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=True)
    start, history, best = 0, [], math.inf
    if path.exists():
        ckpt = load_checkpoint(path, expected_name=model.name)       # verified: digest, finite weights, name
        _check_resumable(ckpt, cfg, seed, path)
        check_optimizer_state(ckpt, str(path))
        try:
            model.load_state_dict(ckpt.get("last_state", ckpt["state"]))
            opt.load_state_dict(ckpt["optimizer"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"checkpoint {str(path)!r} does not resume this run: "
                                  f"{str(exc).strip().splitlines()[0][:300]}") from None
        start, history, best = ckpt["epoch"], list(ckpt["history"]), ckpt["best_val"]
        _set_rng_state(ckpt["rng"])
    net = model
    if ctx.enabled:
        ids = [ctx.device.index] if ctx.device.type == "cuda" else None
        if ctx.device.type == "cuda":                     # BatchNorm statistics over all ranks
            net = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
        net = DistributedDataParallel(net, device_ids=ids)
    temporal = model.spec.temporal
    precision = training_precision(cfg, ctx.device)
    length = cfg.seq_len if temporal else 1
    per_batch = max(1, cfg.batch_size // length)
    done_here = 0
    for epoch in range(start, cfg.epochs):
        if (stop_after is not None and done_here >= stop_after) or stopped_early(history, cfg.patience):
            break
        torch.manual_seed(_epoch_seed(seed, epoch))          # dropout: a function of (seed, epoch)
        lr = _lr(cfg, epoch)
        for group in opt.param_groups:
            group["lr"] = lr
        rng = np.random.default_rng([seed, epoch])
        samples = store.window_samples(length, rng) if temporal else store.frame_samples()
        sampler = DistributedSampler(range(len(samples)), num_replicas=ctx.world_size,
                                     rank=ctx.rank, shuffle=True, seed=seed, drop_last=False)
        sampler.set_epoch(epoch)
        order = np.fromiter(iter(sampler), dtype=np.int64)
        net.train()
        t0 = time.perf_counter()
        total = torch.zeros(2, dtype=torch.float64)
        bar = tqdm(_batches(len(order), per_batch, length), desc=f"{model.name} {epoch + 1}/{cfg.epochs}",
                   disable=not (progress and ctx.is_main), leave=False)
        for i, j in bar:
            inputs, target, valid = store.batch(samples[order[i:j]], length)
            inputs = _to(inputs, ctx.device)
            target, valid = target.to(ctx.device), valid.to(ctx.device)
            with autocast(precision, ctx.device):
                pred = _run(net, model, inputs)
            loss, count = _masked_loss(model, pred.float(), target, valid)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip, foreach=True)
            if not math.isfinite(loss.item()):
                raise ValueError(f"{model.name}: the training loss became {loss.item()} in epoch {epoch + 1} "
                                 f"(diverged: lower the learning rate, or check the data for NaN/inf); "
                                 f"the checkpoint of the last finished epoch, if any, stays in {path}")
            opt.step()
            total += torch.tensor([loss.item() * count.item(), count.item()], dtype=torch.float64)
            bar.set_postfix(loss=f"{loss.item():.4f}")
        if ctx.enabled:
            total = total.to(ctx.device)
            torch.distributed.all_reduce(total)
            total = total.cpu()
        seconds = time.perf_counter() - t0
        record = {"epoch": epoch + 1, "lr": lr, "train_loss": float(total[0] / total[1]),
                  "seconds": seconds, "precision": precision}
        if val_store is not None:
            t1 = time.perf_counter()
            val = evaluate_store(model, val_store, ctx.device)
            record.update(val_loss=val["loss"], val_rmse=val["rmse"], val_seconds=time.perf_counter() - t1)
        history.append(record)
        score = record.get("val_loss", record["train_loss"])
        improved = score < best
        best = min(best, score)
        if ctx.is_main:
            t1 = time.perf_counter()
            payload = {"name": model.name, "spec": dataclasses.asdict(model.spec),
                       "config": cfg.to_dict(), "state": _cpu_state(model),
                       "optimizer": opt.state_dict(), "epoch": epoch + 1, "seed": seed,
                       "rng": _rng_state(), "normalisation": model.normalisation(),
                       "history": history, "best_val": best, "best_epoch": best_epoch(history),
                       "stopped_early": stopped_early(history, cfg.patience), **extra}
            if improved:
                save_checkpoint(path.with_suffix(".best.pt"), payload)
            finished = payload["stopped_early"] or epoch + 1 >= cfg.epochs
            if cfg.patience > 0 and "val_loss" in record and finished and not improved:
                best_ckpt = load_checkpoint(path.with_suffix(".best.pt"), expected_name=model.name)
                payload.update(state=best_ckpt["state"], last_state=payload["state"])   # finished: keep the best
            save_checkpoint(path, payload)
            record["checkpoint_seconds"] = time.perf_counter() - t1
            if progress:
                val_txt = f" val {record['val_loss']:.4f}" if "val_loss" in record else ""
                tqdm.write(f"{model.name} epoch {epoch + 1}/{cfg.epochs}: train "
                           f"{record['train_loss']:.4f}{val_txt} ({seconds:.1f} s)")
        ctx.barrier()
        done_here += 1
    return {"history": history, "path": path}


def _batches(n: int, per_batch: int, length: int) -> list[tuple[int, int]]:
    """[start, stop) batch bounds over n samples; a last batch of one frame joins the one before
    (BatchNorm needs two frames)."""
    bounds = [(i, min(n, i + per_batch)) for i in range(0, n, per_batch)]
    if len(bounds) > 1 and (bounds[-1][1] - bounds[-1][0]) * length < 2:
        bounds[-2:] = [(bounds[-2][0], n)]
    return bounds


def _cpu_state(model: ForceNet) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}


def train_model(name: str, dataset: Any, config: Any = "small", epochs: int | None = None,
                out_dir: str | Path | None = None, seed: int = 0, device: Any = None,
                progress: bool = True, *, pretrain_epochs: int | None = None,
                stop_after: int | None = None, pwm_checkpoint: str | Path | None = None,
                physics: dict | None = None, loss_weight: dict | None = None, **overrides: Any) -> Path:
    """Train a Table I model on a testbed dataset's "train" split -> Path of its final checkpoint.

    Runs the PWM pre-training stage first when the model needs Feature-pwm (its checkpoint is
    ``out_dir/pwmnet.pt``), then the force stage (``out_dir/<name>.pt``; best validation epoch
    in ``out_dir/<name>.best.pt``). An existing checkpoint in ``out_dir`` is resumed; a finished
    one returns at once. ``stop_after`` caps the epochs each stage runs in this call.
    ``pwm_checkpoint`` reuses a finished PWM pre-training checkpoint (same architecture and
    training split, e.g. from the sibling model) instead of training stage 1 again.
    A hybrid network (``learned.HYBRID_SPECS``) takes ``physics`` {sequence name: (T, 13) pack_physics
    array} when it has a physics input, and any model ``loss_weight`` {sequence name: (T,)}: frames of
    weight 0 stay in the input windows but not in its loss (the PWM stage ignores both).
    Example: ``train_model("mcalexnet", rigdata.load_dataset(d), "small", epochs=5, out_dir="runs/m")``.
    """
    if not isinstance(name, str) or (name not in MODEL_NAMES and name not in HYBRID_SPECS):
        raise ValueError(f"name must be one of {', '.join(MODEL_NAMES)} or a hybrid ({', '.join(HYBRID_SPECS)}); "
                         f"got {name!r}")
    needs_physics = name in HYBRID_SPECS and HYBRID_SPECS[name].physics != "none"
    if needs_physics != (physics is not None):
        raise ValueError(f"{name} {'needs' if needs_physics else 'takes no'} physics estimates (physics=)")
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if stop_after is not None and (not isinstance(stop_after, int) or stop_after < 0):
        raise ValueError(f"stop_after must be a non-negative integer or None, got {stop_after!r}")
    cfg = get_config(config, epochs=epochs, pretrain_epochs=pretrain_epochs, **overrides)
    out = Path(out_dir) if out_dir is not None else Path("runs") / "learned" / name
    _check_out_dir(out)
    final = out / f"{name}.pt"
    if final.exists():                      # finished already: no data loading at all
        done = load_checkpoint(final, expected_name=name)
        _check_resumable(done, cfg, seed, final)
        if _finished(done, cfg.epochs, cfg.patience):
            return final
    ctx = setup_distributed(device)
    if ctx.device.type == "cuda":
        torch.backends.cudnn.benchmark = False
    sequences = _train_sequences(dataset)
    train_seqs, val_seqs = split_sequences(sequences, cfg.val_fraction, cfg.split_seed)
    torch.manual_seed(seed)
    model = build_model(name, cfg)
    views = ALL_VIEWS if model.spec.needs_pretraining else model.spec.views
    store = FrameStore(train_seqs, views, cfg.image_size, target="force", physics=physics, loss_weight=loss_weight)
    val_store = FrameStore(val_seqs, views, cfg.image_size, target="force", physics=physics,
                           loss_weight=loss_weight) if val_seqs else None
    stats = compute_stats(store)
    names = {"train_names": store.names, "val_names": val_store.names if val_store else []}
    extra: dict[str, Any] = dict(names)
    if model.needs_pwm_net:
        pwm_ckpt = _pretrained_pwm(cfg, seed, store, val_store, stats, ctx, out, stop_after,
                                   progress, names, pwm_checkpoint)
        if pwm_ckpt is None:
            return final                # stopped early in the pre-training stage
        model.load_pwm_net(pwm_ckpt["state"])
        extra["pwm_checkpoint"] = str(pwm_ckpt["path"])
    model.set_normalisation(stats)
    result = _fit(model, store, val_store, cfg, final, ctx, seed, stop_after, progress, extra)
    return Path(result["path"])


def _check_out_dir(out: Path) -> None:
    """out_dir must be a folder (created here) that can be written: checked before any data is loaded."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir {str(out)!r} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"out_dir {str(out)!r} cannot be written ({exc.strerror or exc})") from None


def _pretrained_pwm(cfg: NetConfig, seed: int, store: FrameStore, val_store: FrameStore | None,
                    stats: dict[str, np.ndarray], ctx: DistContext, out: Path,
                    stop_after: int | None, progress: bool, names: dict[str, Any],
                    pwm_checkpoint: str | Path | None) -> dict[str, Any] | None:
    """Stage 1: train (or resume, or reuse) the PWM network -> its finished checkpoint, or None."""
    pwm_cfg = dataclasses.replace(cfg, epochs=cfg.pretrain_epochs)
    if pwm_checkpoint is not None:
        path = Path(pwm_checkpoint)
        ckpt = load_checkpoint(path, expected_name="pwmnet")
        old = ckpt["config"]
        diff = sorted(k for k, v in pwm_cfg.to_dict().items()
                      if k not in _RESUMABLE | _NOT_PWM_NET and old.get(k) != v)
        if diff:
            raise ValueError(f"pwm_checkpoint {str(path)!r} has a different config (fields {diff})")
        if list(ckpt.get("train_names", [])) != list(names["train_names"]):
            raise ValueError(f"pwm_checkpoint {str(path)!r} was trained on other sequences")
        if not _finished(ckpt, ckpt["config"]["epochs"], ckpt["config"].get("patience", 0)) or "elevation" not in ckpt:
            raise ValueError(f"pwm_checkpoint {str(path)!r} is unfinished "
                             f"({ckpt['epoch']}/{ckpt['config']['epochs']} epochs)")
        return dict(ckpt, path=path)
    path = out / "pwmnet.pt"
    torch.manual_seed(seed)
    pwm_net = build_pwm_net(pwm_cfg)
    pwm_net.set_normalisation(dict(stats, out_mean=stats["pwm_mean"], out_std=stats["pwm_std"]))
    pwm_net.elevation.requires_grad_(False)          # stage 1a trains images -> PWM only
    pwm_val = _retarget(val_store, "pwm") if val_store else None
    _fit(pwm_net, _retarget(store, "pwm"), pwm_val, pwm_cfg, path, ctx, seed, stop_after,
         progress, names)
    ckpt = load_checkpoint(path, expected_name=pwm_net.name)
    if not _finished(ckpt, pwm_cfg.epochs, pwm_cfg.patience):
        return None
    if "elevation" not in ckpt:                      # stage 1b: PWM -> Feature-pwm
        pwm_net.load_state_dict(ckpt["state"])
        pwm_net.to(ctx.device)
        info = fit_elevation(pwm_net, store, pwm_cfg, seed, ctx.device)
        if progress and ctx.is_main:
            tqdm.write(f"pwmnet elevation: PWM -> Feature-pwm fit, R^2 = {info['r2']:.3f}")
        ckpt.update(state=_cpu_state(pwm_net), elevation=info)
        if ctx.is_main:
            save_checkpoint(path, {k: v for k, v in ckpt.items() if k != "format"})
        ctx.barrier()
    return dict(ckpt, path=path)


def fit_elevation(pwm_net: ForceNet, store: FrameStore, cfg: NetConfig, seed: int,
                  device: torch.device) -> dict[str, float]:
    """Stage 1b: fit pwm_net.elevation (PWM -> Feature-pwm of the images) by MSE -> fit summary.

    The frozen PWM network's Feature-pwm of every training frame is the target; the measured
    PWM of the frame is the input. Deterministic for a given seed.
    """
    pwm_net.eval()
    feats = []
    with torch.no_grad():
        samples = store.frame_samples()
        for i in range(0, len(samples), 64):
            inputs, _, _ = store.batch(samples[i:i + 64], 1)
            frames = {v: inputs[v][:, 0].to(device) for v in store.views}
            feats.append(pwm_net.pwm_feature(frames))
    target = torch.cat(feats)
    pwm = store.data["pwm"].to(device)
    elev = pwm_net.elevation
    elev.requires_grad_(True)
    opt = torch.optim.Adam(elev.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(seed)
    batch = 128
    with one_thread() if device.type == "cpu" else contextlib.nullcontext():
        for _ in range(cfg.elevation_epochs):
            order = torch.randperm(len(pwm), generator=gen).to(device)
            for i in range(0, len(order), batch):
                idx = order[i:i + batch]
                loss = ((pwm_net.elevate(pwm[idx]) - target[idx]) ** 2).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
    elev.requires_grad_(False)
    with torch.no_grad():
        mse = float(((pwm_net.elevate(pwm) - target) ** 2).mean())
        var = float(((target - target.mean(0)) ** 2).mean())
    return {"epochs": cfg.elevation_epochs, "mse": mse, "r2": 1.0 - mse / max(var, 1e-12)}


def _retarget(store: FrameStore, target: str) -> FrameStore:
    """A view of ``store`` whose training target is another of its arrays (shares the tensors)."""
    clone = object.__new__(FrameStore)
    clone.__dict__.update(store.__dict__)
    clone.target = target
    # the PWM stage sees neither a hybrid's physics inputs nor its loss weights: the same stage as Table I's
    clone.data = {k: v for k, v in store.data.items() if k not in ("physics", "weight")}
    return clone
