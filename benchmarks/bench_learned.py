"""Benchmark the learned networks (small config, CPU): inference frames/s and training s/epoch.

Prints, per Table I model: model-only inference fps (batch of frames at the network size),
end-to-end Predictor fps on a 160x120 sequence (resizing and normalisation included), and
training milliseconds per frame and seconds per epoch for a 1500-frame epoch (measured on
a short generated run and scaled). Figures are the best of several repeats (shared machine);
"per CPU-s" is the Predictor's frames per CPU-second of this process (all its threads), which
other processes on the machine disturb much less than wall-clock time.
``--profile`` prints instead where one training epoch of each network goes on the default-run setting (the
default testbed dataset's training split, small config, the run's 2 threads): building the frame store and
its statistics, batching, forward, backward, gradient clipping, the optimiser step, validation and the
checkpoint, in seconds, for the second of two epochs; ``--precision bf16`` runs the training steps' forward pass
in bfloat16 autocast as ``precision="bf16"`` does (the header says whether this CPU computes bf16 natively).
Usage: ``python benchmarks/bench_learned.py [--threads 2] [--profile [--precision fp32|bf16]]``.
"""
from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch

import learned
from learned.data import FrameStore, compute_stats
from learned.model import ALL_VIEWS
from learned.predict import Predictor
from learned.tiny import tiny_dataset
from learned.training import _batches, _masked_loss, _run, autocast, bf16_native, evaluate_store, split_sequences

EPOCH_FRAMES = 1500


def _model_fps(model, batch: int, repeats: int) -> float:
    s = model.cfg.image_size
    x = (torch.rand(batch, 1, 3, s, s), torch.rand(batch, 1, 1, s, s),
         torch.rand(batch, 1, 1, s, s), torch.rand(batch, 1, 4))
    model.eval()
    times = []
    with torch.no_grad():
        model(*x)
        for _ in range(repeats):
            t0 = time.perf_counter()
            model(*x)
            times.append(time.perf_counter() - t0)
    return batch / min(times)          # best of repeats: the machine is shared


def _predictor_fps(model, seq, repeats: int) -> tuple[float, float]:
    """-> (frames per wall second, best of repeats; frames per CPU second of this process)."""
    pred = Predictor(model)
    pred.predict_sequence(seq)
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        pred.predict_sequence(seq)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return len(seq) / min(times), len(seq) / min(cpu)


def _profile_epoch(name: str, train: list, cfg, precision: str = "fp32") -> dict:
    """One network (or "pwmnet") on the training sequences: seconds of each part of its second epoch."""
    t0 = time.perf_counter()
    tr, va = split_sequences(train, cfg.val_fraction, 0)
    model = learned.build_pwm_net(cfg) if name == "pwmnet" else learned.build_model(name, cfg)
    views = ALL_VIEWS if name == "pwmnet" or model.spec.needs_pretraining else model.spec.views
    target = "pwm" if name == "pwmnet" else "force"
    store, val = FrameStore(tr, views, cfg.image_size, target), FrameStore(va, views, cfg.image_size, target)
    t1 = time.perf_counter()
    stats = compute_stats(store)
    model.set_normalisation(dict(stats, out_mean=stats["pwm_mean"], out_std=stats["pwm_std"])
                            if name == "pwmnet" else stats)
    out = {"store": t1 - t0, "stats": time.perf_counter() - t1}
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=True)
    length = cfg.seq_len if model.spec.temporal else 1
    parts = dict.fromkeys(("batch", "forward", "backward", "clip", "step"), 0.0)
    for epoch in range(2):
        rng = np.random.default_rng(epoch)
        samples = store.window_samples(length, rng) if model.spec.temporal else store.frame_samples()
        order = rng.permutation(len(samples))
        model.train()
        t_epoch = time.perf_counter()
        for i, j in _batches(len(order), max(1, cfg.batch_size // length), length):
            t = [time.perf_counter()]
            inputs, target_, valid = store.batch(samples[order[i:j]], length)
            t.append(time.perf_counter())
            with autocast(precision, torch.device("cpu")):
                pred = _run(model, model, inputs)
            loss, _ = _masked_loss(model, pred.float(), target_, valid)
            t.append(time.perf_counter())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            t.append(time.perf_counter())
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip, foreach=True)
            t.append(time.perf_counter())
            loss.item()
            opt.step()
            t.append(time.perf_counter())
            if epoch == 1:
                for k, a, b in zip(parts, t, t[1:]):
                    parts[k] += b - a
        out["epoch"] = time.perf_counter() - t_epoch
    t2 = time.perf_counter()
    evaluate_store(model, val, torch.device("cpu"))
    out["validation"] = time.perf_counter() - t2
    with tempfile.TemporaryDirectory() as d:
        t3 = time.perf_counter()
        learned.checkpoint.save_checkpoint(f"{d}/c.pt", {
            "name": model.name, "state": model.state_dict(), "optimizer": opt.state_dict(),
            "normalisation": model.normalisation()})
        out["checkpoint"] = time.perf_counter() - t3
    return {**out, **parts, "frames": len(store)}


def profile(threads: int, precision: str = "fp32") -> None:
    """Print the per-epoch profile of the five networks and the PWM pre-training network (default run data)."""
    import rigdata
    ds = rigdata.load_dataset(rigdata.default_dataset(progress=False))
    train = list(ds.split("train"))
    cfg = learned.get_config("small")
    native = "native" if bf16_native(torch.device("cpu")) else "emulated"
    print(f"per-epoch profile, default dataset training split, small config, {threads} threads, {precision} "
          f"training steps (this CPU's bf16: {native}; seconds; store = frame store incl. resizing, shared between "
          f"networks in one process)")
    cols = ("store", "stats", "epoch", "batch", "forward", "backward", "clip", "step", "validation", "checkpoint")
    print(f"{'network':14s} " + " ".join(f"{c:>10s}" for c in cols))
    for name in ["pwmnet", *learned.MODEL_NAMES]:
        r = _profile_epoch(name, train, cfg, precision)
        print(f"{name:14s} " + " ".join(f"{r[c]:10.2f}" for c in cols), flush=True)


def main() -> None:
    """Run the benchmark and print a table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--profile", action="store_true", help="per-epoch profile of training on the default dataset")
    p.add_argument("--precision", default="fp32", choices=("fp32", "bf16"), help="--profile's training steps")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.profile:
        profile(args.threads, args.precision)
        return
    ds = tiny_dataset(n_sequences=6, frames=40, height=120, width=160, seed=0)
    seq = ds.split("test")[0]
    n_train_frames = 0
    print(f"learned small config, CPU, {torch.get_num_threads()} threads, torch {torch.__version__}")
    print(f"{'model':15s} {'model fps':>10s} {'predictor fps':>14s} {'per CPU-s':>10s} "
          f"{'train ms/frame':>15s} {'s/epoch@1500':>13s}")
    for name in learned.MODEL_NAMES:
        torch.manual_seed(0)
        model = learned.build_model(name, "small")
        fps = _model_fps(model, batch=64, repeats=args.repeats)
        pfps, pcpu = _predictor_fps(model, seq, repeats=args.repeats)
        with tempfile.TemporaryDirectory() as out:
            path = learned.train_model(name, ds, config="small", epochs=1 + args.repeats,
                                       pretrain_epochs=1, out_dir=out, progress=False)
            ckpt = learned.load_checkpoint(path)
        n_train_frames = sum(len(ds[n]) for n in ckpt["train_names"])
        epoch_s = min(h["seconds"] for h in ckpt["history"][1:])
        ms = 1e3 * epoch_s / n_train_frames
        print(f"{name:15s} {fps:10.0f} {pfps:14.0f} {pcpu:10.0f} {ms:15.2f} {ms * EPOCH_FRAMES / 1e3:13.1f}",
              flush=True)
    print(f"(best of {args.repeats} repeats; training: best epoch after the first, "
          f"{n_train_frames} frames of 160x120 per epoch; the PWM pre-training "
          f"stage of mcalexpwmnet/tmcalexpwmnet costs about one mcalexnet epoch per epoch extra)")


if __name__ == "__main__":
    main()
