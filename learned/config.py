"""Network and training configurations: the paper's (GPU) and a small one for 2 CPU cores."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

__all__ = ["NetConfig", "CONFIGS", "get_config", "PWM_QUERIES", "PWM_INPUTS"]

PWM_QUERIES = ("elevated", "image", "image+signal", "signal")
PWM_INPUTS = ("standardised", "raw")
PRECISIONS = ("fp32", "bf16", "auto")


@dataclass(frozen=True)
class NetConfig:
    """All sizes and training settings of one configuration (images square, sizes in pixels).

    Example: ``get_config("small", epochs=5)`` returns the small config with 5 training epochs.
    """

    name: str = "custom"
    # --- encoder (AlexNet) ---
    image_size: int = 224          # square network input; frames are resized to it
    width: float = 1.0             # channel multiplier of AlexNet's (64, 192, 384, 256, 256)
    stem_stride: int = 4           # stride of the 11x11 first convolution (AlexNet: 4)
    pool_size: int = 6             # adaptive average pool before the FC layers (AlexNet: 6)
    feature_dim: int = 4096        # flattened image feature (AlexNet's penultimate layer)
    dropout: float = 0.5
    # --- fusion and decoder ---
    head_hidden: int = 1024        # hidden width of the regression head
    attn_heads: int = 8            # cross-attention heads (feature_dim must divide by it)
    lstm_hidden: int = 512
    lstm_layers: int = 1
    pwm_query: str = "elevated"    # Feature-pwm, the cross-attention query (docs/learned.md):
    #   "elevated": the measured PWM lifted into the PWM network's feature space (default);
    #   "image": the PWM network's feature of the images; "image+signal": that + a PWM embedding;
    #   "signal": a learned embedding of the PWM alone (no PWM pre-training: an ablation)
    pwm_input: str = "standardised"   # the PWM that MCAlexNet-PWM concatenates: "standardised" over the training
    #   frames (default), or "raw" as recorded (0-255 duty: the paper's mismatched amplitudes; an ablation)
    elevation_epochs: int = 100    # fitting the PWM -> Feature-pwm elevation (stage 1b)
    # --- training ---
    seq_len: int = 10              # LSTM training window (frames, 5 Hz)
    batch_size: int = 32           # frames per optimiser step
    lr: float = 1e-4
    weight_decay: float = 1e-4
    epochs: int = 300
    pretrain_epochs: int = 100     # PWM pre-training stage (Feature-pwm)
    grad_clip: float = 1.0
    val_fraction: float = 0.1      # fraction of training sequences held out for validation
    split_seed: int = 0            # which ones: the validation split is part of the data, as the test split is,
    #   so a training seed changes only the initialisation, dropout and batch order
    patience: int = 0              # early stopping: stop after this many epochs without a lower validation
    #   loss and keep the best epoch's weights (0: train all epochs, keep the last epoch's)
    precision: str = "fp32"        # the training steps' arithmetic: "fp32", "bf16" (autocast: convolutions, matrix
    #   products and the LSTM in bfloat16, weights, optimiser and loss in float32) or "auto" (bf16 where the
    #   device computes it natively: a CUDA GPU with bf16, a CPU with AVX512-BF16/AMX; else fp32). Evaluation and
    #   prediction always run in float32

    def __post_init__(self) -> None:
        positive_ints = ("image_size", "stem_stride", "pool_size", "feature_dim", "head_hidden",
                         "attn_heads", "lstm_hidden", "lstm_layers", "seq_len", "batch_size")
        for key in positive_ints:
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{key} must be a positive integer, got {value!r}")
        for key in ("epochs", "pretrain_epochs", "elevation_epochs", "patience", "split_seed"):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{key} must be a non-negative integer, got {value!r}")
        if not self.width > 0:
            raise ValueError(f"width must be > 0, got {self.width!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout!r}")
        if self.feature_dim % self.attn_heads:
            raise ValueError(f"feature_dim ({self.feature_dim}) must be divisible by attn_heads "
                             f"({self.attn_heads})")
        if self.pwm_query not in PWM_QUERIES:
            raise ValueError(f"pwm_query must be one of {PWM_QUERIES}, got {self.pwm_query!r}")
        if self.pwm_input not in PWM_INPUTS:
            raise ValueError(f"pwm_input must be one of {PWM_INPUTS}, got {self.pwm_input!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        for key in ("lr", "weight_decay", "grad_clip", "width", "dropout", "val_fraction"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{key} must be a finite number, got {value!r}")
        if not (0 < self.lr <= 1e3 and self.weight_decay >= 0 and self.grad_clip >= 0):
            raise ValueError(f"lr must be in (0, 1000], weight_decay and grad_clip >= 0; got lr={self.lr!r}, "
                             f"weight_decay={self.weight_decay!r}, grad_clip={self.grad_clip!r}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction!r}")
        if not 32 <= self.image_size <= 2048:
            raise ValueError(f"image_size must be from 32 to 2048 pixels, got {self.image_size} (one RGB view "
                             f"of one frame would be {3 * self.image_size ** 2 * 4 / 1e9:.2g} GB as float32)")

    def to_dict(self) -> dict:
        """Plain dict of all fields (for checkpoints)."""
        return dataclasses.asdict(self)


CONFIGS: dict[str, NetConfig] = {
    # Table I setting: AlexNet at 224x224, 4096-d features, 300 epochs. For a GPU.
    "paper": NetConfig(name="paper"),
    # Quarter-width AlexNet at 96x96 with 256-d features: trains on 2 CPU cores in minutes.
    "small": NetConfig(name="small", image_size=96, width=0.25, stem_stride=4, pool_size=2,
                       feature_dim=256, dropout=0.1, head_hidden=128, attn_heads=4,
                       lstm_hidden=128, seq_len=8, batch_size=32, lr=1e-3, weight_decay=1e-4,
                       epochs=30, pretrain_epochs=15, patience=0),
}


def get_config(config: Any = "paper", **overrides: Any) -> NetConfig:
    """Resolve ``config`` ("paper", "small", a NetConfig or a dict of fields) plus overrides -> NetConfig."""
    if isinstance(config, NetConfig):
        base = config
    elif isinstance(config, str):
        if config not in CONFIGS:
            raise ValueError(f"config must be one of {sorted(CONFIGS)}, got {config!r}")
        base = CONFIGS[config]
    elif isinstance(config, Mapping):
        known = {f.name for f in fields(NetConfig)}
        unknown = set(config) - known
        if unknown:
            raise ValueError(f"config has unknown fields {sorted(unknown)}")
        base = NetConfig(**dict(config))
    else:
        raise ValueError(f"config must be a name, a NetConfig or a dict, got {type(config).__name__}")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if overrides:
        known = {f.name for f in fields(NetConfig)}
        unknown = set(overrides) - known
        if unknown:
            raise ValueError(f"unknown config fields {sorted(unknown)}")
        base = replace(base, **overrides)
    return base
