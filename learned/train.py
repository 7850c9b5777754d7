"""Command line: ``python -m learned.train --model NAME --data DIR --config small --epochs N --out DIR``.

Runs the PWM pre-training stage when the model needs it, then the force stage, with tqdm
progress, per-epoch validation and resumable checkpoints in --out. The network sees the mask and depth
that ``compare.run`` feeds it (``--segmentation``, ``--depth``, the same backends and defaults), so a
checkpoint trained here is the one ``compare.run --checkpoint`` expects. Under ``torchrun
--nproc_per_node=K -m learned.train ... --threads 1`` it trains with DistributedDataParallel.
"""
from __future__ import annotations

import argparse
import sys

from .config import PRECISIONS
from .model import MODEL_NAMES

# the backends compare.run feeds every method (softforce.views); named here so that --help needs no import of it
SEGMENTATION = ("auto", "stored", "fcn", "classical", "oracle")
DEPTH = ("auto", "relative", "dpt", "oracle")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m learned.train", description=__doc__.split("\n")[0])
    p.add_argument("--model", required=True, choices=MODEL_NAMES, help="Table I network")
    p.add_argument("--data", default=None,
                   help="testbed dataset folder (default: rigdata.default_dataset())")
    p.add_argument("--config", default="small", choices=("small", "paper"))
    p.add_argument("--epochs", type=int, default=None, help="force-stage epochs (config default)")
    p.add_argument("--pretrain-epochs", type=int, default=None, help="PWM pre-training epochs")
    p.add_argument("--patience", type=int, default=None,
                   help="early stopping: epochs without a lower validation loss (0: off; config default)")
    p.add_argument("--out", required=True, help="output folder for checkpoints")
    p.add_argument("--seed", type=int, default=0, help="seed of initialisation, split and batch order (default 0)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 ... (default: CUDA if present)")
    p.add_argument("--batch-size", type=int, default=None, help="frames per step (config default)")
    p.add_argument("--lr", type=float, default=None, help="learning rate (config default)")
    p.add_argument("--precision", default=None, choices=PRECISIONS,
                   help="training-step arithmetic: fp32, bf16 (autocast) or auto (bf16 where native; config default fp32)")
    p.add_argument("--stop-after", type=int, default=None,
                   help="run at most this many epochs per stage now (resume later)")
    p.add_argument("--segmentation", default="auto", choices=SEGMENTATION,
                   help="segmentation backend the network is fed, as compare.run (default auto: the dataset's "
                        "estimated masks, else classical)")
    p.add_argument("--depth", default="auto", choices=DEPTH,
                   help="depth backend the network is fed, as compare.run (default auto: the testbed's relative "
                        "depth aligned on the plate and base)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2, as compare.run; "
                   "1 per process under torchrun)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars or epoch lines")
    return p


def viewed_splits(dataset, segmentation: str, depth: str, seed: int, progress: bool) -> tuple[list, list]:
    """A dataset's (training, test) sequences as compare.run's networks see them: mask and depth from the named
    backends (softforce.views, fitted on the training split and seeded like a run), computed when first read."""
    from softforce.views import Views, ViewSpec     # the pipeline's backends: imported only by these commands
    train = list(dataset.split("train"))
    views = Views(ViewSpec(segmentation, depth), dataset.meta, train, seed=seed, progress=progress)
    return [views.wrap(s) for s in train], [views.wrap(s) for s in dataset.split("test")]


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, load the dataset, train; prints the final checkpoint path."""
    args = _parser().parse_args(argv)
    for flag, value, lo in (("--epochs", args.epochs, 0), ("--pretrain-epochs", args.pretrain_epochs, 0),
                            ("--batch-size", args.batch_size, 1), ("--stop-after", args.stop_after, 0),
                            ("--patience", args.patience, 0)):
        if value is not None and value < lo:
            _parser().error(f"{flag} must be >= {lo}, got {value}")
    import torch

    import rigdata

    from .training import train_model

    if not 1 <= args.threads <= 256:
        _parser().error(f"--threads must be between 1 and 256, got {args.threads}")
    torch.set_num_threads(args.threads)
    data = args.data if args.data is not None else rigdata.default_dataset()
    dataset = rigdata.load_dataset(data)
    train, _ = viewed_splits(dataset, args.segmentation, args.depth, args.seed, not args.no_progress)
    path = train_model(args.model, train, config=args.config, epochs=args.epochs,
                       out_dir=args.out, seed=args.seed, device=args.device,
                       progress=not args.no_progress, pretrain_epochs=args.pretrain_epochs,
                       stop_after=args.stop_after, batch_size=args.batch_size, lr=args.lr,
                       patience=args.patience, precision=args.precision)
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
