"""Train the FCN segmentation backend on testbed masks: python -m shape.train_segmentation --data DIR --out FILE."""

from __future__ import annotations

import argparse

import numpy as np
import torch

from .fcn import predict_mask, save_fcn, train_fcn


def load_frames(data: str, split: str = "train", max_frames: int = 400, stride: int = 1):
    """Return (images (N, H, W, 3) uint8, masks (N, H, W) bool) from a testbed dataset split."""
    import rigdata
    ds = rigdata.load_dataset(data)
    seqs = ds.split(split) or list(ds)
    imgs, masks = [], []
    for seq in seqs:
        rgb, m = seq["rgb"], seq["mask"]
        for i in range(0, len(seq), stride):
            imgs.append(rgb[i])
            masks.append(m[i])
            if len(imgs) >= max_frames:
                return np.stack(imgs), np.stack(masks)
    if not imgs:
        raise ValueError(f"no frames found in {data!r} split {split!r}")
    return np.stack(imgs), np.stack(masks)


def iou(pred: np.ndarray, truth: np.ndarray) -> float:
    """Return the intersection over union of two bool masks (1.0 when both are empty)."""
    union = np.logical_or(pred, truth).sum()
    return 1.0 if union == 0 else float(np.logical_and(pred, truth).sum() / union)


def main(argv=None) -> int:
    """Command line entry point; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", default=None, help="testbed dataset folder (default: the embedded default dataset, rigdata.default_dataset)")
    ap.add_argument("--out", default="fcn_weights.pt", help="where to save the weights")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-2)
    ap.add_argument("--max-frames", type=int, default=400)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for flag, value in (("--threads", args.threads), ("--epochs", args.epochs), ("--batch-size", args.batch_size),
                        ("--width", args.width), ("--max-frames", args.max_frames)):
        if value < 1:
            ap.error(f"{flag} must be >= 1, got {value}")
    if not (args.lr > 0 and args.lr < float("inf")):
        ap.error(f"--lr must be a positive finite number, got {args.lr}")
    torch.set_num_threads(args.threads)
    data = args.data
    if data is None:
        import rigdata
        data = rigdata.default_dataset(quick=True)
    x, y = load_frames(data, "train", args.max_frames)
    model = train_fcn(x, y, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, width=args.width,
                      seed=args.seed, log=print)
    save_fcn(model, args.out)
    xt, yt = load_frames(data, "test", 100)
    pred = predict_mask(model, xt)
    print(f"saved {args.out}; test IoU {np.mean([iou(p, t) for p, t in zip(pred, yt)]):.3f} on {len(xt)} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
