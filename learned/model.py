"""The Table I family as one configurable network, ForceNet, plus the PWM pre-training network.

``TABLE_I`` is the one registry of the paper's networks: each ``register_model`` call adds a name, its
label, what it sees and how it fuses, and returns the model's builder; ``SPECS``, ``MODEL_NAMES``, the
input-type columns and compare's network methods are all read from it.

ForceNet(spec, cfg): a shared (Siamese) AlexNet encoder over the views of ``spec``, a fusion step
("concat", "concat_pwm" or "cross_attention" with the frozen Feature-pwm as the query), and a
decoder (an MLP per frame, or an LSTM over the sequence when ``spec.temporal``).
Inputs are raw (rgb in [0, 1] or uint8, depth in metres, mask 0/1, pwm as recorded); the model
normalises them with statistics stored in its buffers and returns forces in newtons.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .alexnet import AlexNetEncoder
from .config import NetConfig, get_config

__all__ = ["ModelSpec", "TableIModel", "TABLE_I", "register_model", "ForceNet", "MODEL_NAMES", "SPECS",
           "PWM_NET", "build_model", "build_pwm_net", "scalexnet", "mcalexnet", "mcalexnet_pwm",
           "mcalexpwmnet", "tmcalexpwmnet"]

N_PWM = 4


@dataclass(frozen=True)
class ModelSpec:
    """What a network sees and how it fuses: views, fusion kind, temporal decoder, output size."""

    name: str
    views: tuple[str, ...]
    fusion: str            # "concat" | "concat_pwm" | "cross_attention"
    temporal: bool
    out_dim: int = 3       # 3 for (Fx, Fy, Fz); 4 for the PWM pre-training network

    @property
    def needs_pretraining(self) -> bool:
        """True when the network uses the pre-trained Feature-pwm (cross-attention fusion)."""
        return self.fusion == "cross_attention"

    @property
    def input_types(self) -> tuple:
        """Table I's input-type columns (multi-inputs, PWM info, time series): bools, PWM info "concat" for the
        raw concatenation of MCAlexNet-PWM."""
        pwm = {"concat": False, "concat_pwm": "concat", "cross_attention": True}[self.fusion]
        return (len(self.views) > 1, pwm, self.temporal)


@dataclass(frozen=True)
class TableIModel:
    """One network of the paper's Table I: its spec, its name in the tables and a one-line summary."""

    spec: ModelSpec
    label: str
    summary: str

    @property
    def name(self) -> str:
        """The registry name (``build_model``'s argument), e.g. "tmcalexpwmnet"."""
        return self.spec.name


ALL_VIEWS = ("rgb", "depth", "mask")
#: the paper's Table I, in its order: name -> TableIModel (filled by register_model)
TABLE_I: dict[str, TableIModel] = {}


def register_model(name: str, label: str, views: tuple, fusion: str, temporal: bool, summary: str):
    """Add a network to TABLE_I (name, table label, views, fusion, LSTM or not, summary); returns its builder
    NetConfig -> untrained ForceNet."""
    if name in TABLE_I:
        raise ValueError(f"model {name!r} is registered twice")
    entry = TableIModel(ModelSpec(name, tuple(views), fusion, temporal), label, summary)
    TABLE_I[name] = entry

    def build(cfg: NetConfig) -> "ForceNet":
        return ForceNet(entry.spec, cfg)

    build.__name__ = build.__qualname__ = name.replace("-", "_")
    build.__doc__ = f"{label}: {summary} NetConfig -> untrained ForceNet."
    return build


scalexnet = register_model("scalexnet", "SCAlexNet", ("rgb",), "concat", False,
                           "RGB only, no PWM, time-discrete.")
mcalexnet = register_model("mcalexnet", "MCAlexNet", ALL_VIEWS, "concat", False,
                           "RGB, depth and mask through one shared encoder, features concatenated.")
mcalexnet_pwm = register_model("mcalexnet-pwm", "MCAlexNet-PWM", ALL_VIEWS, "concat_pwm", False,
                               "MCAlexNet with the 4 (normalised) PWM values concatenated to the features.")
mcalexpwmnet = register_model("mcalexpwmnet", "MCAlexPWMNet", ALL_VIEWS, "cross_attention", False,
                              "Feature-pwm (frozen pre-trained PWM net) queries the three image features.")
tmcalexpwmnet = register_model("tmcalexpwmnet", "TMCAlexPWMNet", ALL_VIEWS, "cross_attention", True,
                               "MCAlexPWMNet with an LSTM over the 5 Hz sequence.")
SPECS: dict[str, ModelSpec] = {name: entry.spec for name, entry in TABLE_I.items()}
MODEL_NAMES = tuple(TABLE_I)
# "The same encoder-decoder architecture, same inputs, outputs changed to the PWM signals".
PWM_NET = ModelSpec("pwmnet", ALL_VIEWS, "concat", False, out_dim=N_PWM)


def _default_stats(out_dim: int) -> dict[str, np.ndarray]:
    return {"rgb_mean": np.full(3, 0.5), "rgb_std": np.full(3, 0.25),
            "depth_mean": np.zeros(1), "depth_std": np.ones(1),
            "mask_mean": np.full(1, 0.5), "mask_std": np.full(1, 0.5),
            "pwm_mean": np.zeros(N_PWM), "pwm_std": np.ones(N_PWM),
            "out_mean": np.zeros(out_dim), "out_std": np.ones(out_dim)}


class ForceNet(nn.Module):
    """One configurable network of Table I: (B,T,3,H,W), (B,T,1,H,W), (B,T,1,H,W), (B,T,4) -> (B,T,3) N.

    Example: ``ForceNet(SPECS["mcalexnet"], get_config("small"))``; use ``build_model`` instead.
    """

    def __init__(self, spec: ModelSpec, cfg: NetConfig):
        super().__init__()
        if spec.fusion not in ("concat", "concat_pwm", "cross_attention"):
            raise ValueError(f"spec.fusion must be concat, concat_pwm or cross_attention, "
                             f"got {spec.fusion!r}")
        self.spec, self.cfg, self.name = spec, cfg, spec.name
        self.feature_dim = cfg.feature_dim
        d = cfg.feature_dim
        self.encoder = AlexNetEncoder(cfg.image_size, cfg.width, cfg.stem_stride, cfg.pool_size,
                                      d, cfg.dropout)
        for key, value in _default_stats(spec.out_dim).items():
            self.register_buffer(key, torch.as_tensor(value, dtype=torch.float32))
        if spec.fusion == "cross_attention":
            self.pwm_net = ForceNet(PWM_NET, cfg)
            self.pwm_net.requires_grad_(False)
            self.register_buffer("pwm_pretrained", torch.zeros((), dtype=torch.bool))
            # pre-norm cross-attention (as in CrossViT): Feature-pwm queries the view tokens.
            # Per-dimension standardisation over frames (BatchNorm), not LayerNorm: the features
            # carry a large frame-constant pattern that a per-token LayerNorm would keep while
            # shrinking the frame-to-frame variation, which is the signal.
            self.view_embed = nn.Parameter(torch.zeros(len(ALL_VIEWS), d))
            self.q_norm = nn.BatchNorm1d(d)
            self.kv_norm = nn.BatchNorm1d(len(ALL_VIEWS) * d)
            self.attn = nn.MultiheadAttention(d, cfg.attn_heads, batch_first=True)
            self.attn_norm = nn.LayerNorm(d)
            self.pwm_embed = nn.Linear(N_PWM, d) if cfg.pwm_query == "image+signal" else None
            fused = d
        elif spec.fusion == "concat_pwm":
            fused = len(spec.views) * d + N_PWM
        else:
            fused = len(spec.views) * d
        self.fused_dim = fused
        if spec == PWM_NET:
            # stage 1b: lifts the measured PWM into this network's Feature-pwm space
            self.elevation = nn.Sequential(nn.Linear(N_PWM, cfg.head_hidden), nn.ReLU(inplace=True),
                                           nn.Linear(cfg.head_hidden, cfg.head_hidden),
                                           nn.ReLU(inplace=True), nn.Linear(cfg.head_hidden, d))
        if spec.temporal:
            self.seq_norm = nn.LayerNorm(fused)
            self.lstm = nn.LSTM(fused, cfg.lstm_hidden, cfg.lstm_layers, batch_first=True)
            self.decoder = nn.Sequential(nn.Linear(cfg.lstm_hidden, cfg.head_hidden),
                                         nn.ReLU(inplace=True),
                                         nn.Linear(cfg.head_hidden, spec.out_dim))
        else:
            # decoder[0:2] is the feature_dim-wide decoder feature (Feature-pwm in the PWM net)
            self.decoder = nn.Sequential(nn.Linear(fused, d), nn.ReLU(inplace=True),
                                         nn.Dropout(cfg.dropout),
                                         nn.Linear(d, cfg.head_hidden), nn.ReLU(inplace=True),
                                         nn.Linear(cfg.head_hidden, spec.out_dim))

    # ----------------------------------------------------------------- normalisation
    def set_normalisation(self, stats: Mapping[str, Any]) -> None:
        """Store normalisation statistics (dict of arrays named like the buffers) in the model."""
        for key in _default_stats(self.spec.out_dim):
            if key not in stats:
                raise ValueError(f"normalisation stats lack {key!r}")
            value = torch.as_tensor(np.asarray(stats[key], dtype=np.float32)).reshape(-1)
            buf = getattr(self, key)
            if value.shape != buf.shape:
                raise ValueError(f"stats[{key!r}] has shape {tuple(value.shape)}, "
                                 f"expected {tuple(buf.shape)}")
            buf.copy_(value)

    def normalisation(self) -> dict[str, np.ndarray]:
        """The stored normalisation statistics as a dict of float64 arrays."""
        return {k: getattr(self, k).detach().cpu().double().numpy()
                for k in _default_stats(self.spec.out_dim)}

    def normalise_target(self, y: torch.Tensor) -> torch.Tensor:
        """Targets in physical units (..., out_dim) -> standardised targets."""
        return (y - self.out_mean) / self.out_std

    # ----------------------------------------------------------------- preparation
    def _prepare(self, x: torch.Tensor, view: str) -> torch.Tensor:
        """(N, C, H, W) raw view -> (N, C, S, S) normalised float tensor at the network size."""
        if x.dtype == torch.uint8 and view == "rgb":
            x = x.float() / 255.0
        x = x.float()
        if view == "depth":
            x = torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        size = self.cfg.image_size
        if x.shape[-2:] != (size, size):
            x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True,
                              align_corners=False)
        mean, std = getattr(self, f"{view}_mean"), getattr(self, f"{view}_std")
        return (x - mean.view(1, -1, 1, 1)) / std.view(1, -1, 1, 1)

    def _check_inputs(self, rgb, depth, mask, pwm) -> tuple[int, int]:
        for label, x in (("rgb", rgb), ("depth", depth), ("mask", mask), ("pwm", pwm)):
            if x is not None and not isinstance(x, torch.Tensor):
                raise ValueError(f"{label} must be a torch.Tensor, got {type(x).__name__} (torch.from_numpy "
                                 "converts a NumPy array)")
        if rgb is None or rgb.dim() != 5 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be (B, T, 3, H, W), got {None if rgb is None else tuple(rgb.shape)}")
        b, t = rgb.shape[:2]
        for label, x in (("depth", depth), ("mask", mask)):
            if label in self._all_views() and (x is None or x.dim() != 5 or x.shape[2] != 1
                                               or tuple(x.shape[:2]) != (b, t)):
                got = None if x is None else tuple(x.shape)
                raise ValueError(f"{label} must be (B, T, 1, H, W) with B={b}, T={t}, got {got}")
        if pwm is None or pwm.dim() != 3 or tuple(pwm.shape) != (b, t, N_PWM):
            got = None if pwm is None else tuple(pwm.shape)
            raise ValueError(f"pwm must be (B, T, {N_PWM}) with B={b}, T={t}, got {got}")
        if pwm.is_floating_point() and not bool(torch.isfinite(pwm).all()):
            raise ValueError("pwm must be finite (NaN or inf in the PWM input)")
        return b, t

    def _all_views(self) -> tuple[str, ...]:
        return ALL_VIEWS if self.spec.fusion == "cross_attention" else self.spec.views

    # ----------------------------------------------------------------- stages
    def view_features(self, frames: Mapping[str, torch.Tensor]) -> list[torch.Tensor]:
        """{view: (N, C, H, W) raw} -> list of (N, feature_dim), one per view, shared encoder."""
        return self.encoder.encode_views([self._prepare(frames[v], v) for v in self.spec.views])

    def pwm_feature(self, frames: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """PWM network only: raw views -> (N, feature_dim) Feature-pwm (its decoder feature)."""
        fused = torch.cat(self.view_features(frames), dim=1)
        return self.decoder[1](self.decoder[0](fused))

    def elevate(self, pwm: torch.Tensor) -> torch.Tensor:
        """PWM network only: raw pwm (N, 4) -> (N, feature_dim) elevated Feature-pwm."""
        return self.elevation((pwm.float() - self.pwm_mean) / self.pwm_std)

    def fuse(self, frames: Mapping[str, torch.Tensor], pwm: torch.Tensor) -> torch.Tensor:
        """Raw views (N, C, H, W) and pwm (N, 4) -> (N, fused_dim) fused frame features."""
        feats = self.view_features(frames)
        pwm_n = (pwm.float() - self.pwm_mean) / self.pwm_std
        if self.spec.fusion == "concat":
            return torch.cat(feats, dim=1)
        if self.spec.fusion == "concat_pwm":
            return torch.cat(feats + [pwm_n], dim=1)
        with torch.no_grad():
            if self.cfg.pwm_query == "elevated":
                query = self.pwm_net.elevate(pwm)
            else:
                query = self.pwm_net.pwm_feature(frames)
        if self.pwm_embed is not None:
            query = query + self.pwm_embed(pwm_n)
        n = query.shape[0]
        tokens = self.kv_norm(torch.cat(feats, dim=1)).view(n, len(feats), -1) + self.view_embed
        q = self.q_norm(query)
        attended, _ = self.attn(q[:, None], tokens, tokens, need_weights=False)   # (N, 1, D)
        return self.attn_norm(q + attended[:, 0])

    def decode(self, fused: torch.Tensor) -> torch.Tensor:
        """(B, T, fused_dim) -> (B, T, out_dim) standardised outputs (LSTM over T if temporal)."""
        if self.spec.temporal:
            hidden, _ = self.lstm(self.seq_norm(fused))
            return self.decoder(hidden)
        return self.decoder(fused)

    def forward_normalised(self, rgb, depth, mask, pwm) -> torch.Tensor:
        """Raw (B,T,...) inputs -> (B, T, out_dim) standardised predictions (the training output)."""
        b, t = self._check_inputs(rgb, depth, mask, pwm)
        frames = {"rgb": rgb.flatten(0, 1)}
        for label, x in (("depth", depth), ("mask", mask)):
            if label in self._all_views():
                frames[label] = x.flatten(0, 1)
        fused = self.fuse(frames, pwm.reshape(b * t, N_PWM))
        return self.decode(fused.view(b, t, -1))

    def forward(self, rgb, depth, mask, pwm) -> torch.Tensor:
        """Raw (B,T,3,H,W), (B,T,1,H,W), (B,T,1,H,W), (B,T,4) -> (B,T,out_dim) forces in N."""
        return self.forward_normalised(rgb, depth, mask, pwm) * self.out_std + self.out_mean

    # ----------------------------------------------------------------- PWM stage
    def load_pwm_net(self, state: Mapping[str, torch.Tensor]) -> None:
        """Load the pre-trained PWM network's state into the frozen Feature-pwm branch."""
        if self.spec.fusion != "cross_attention":
            raise ValueError(f"{self.name} has no Feature-pwm branch")
        self.pwm_net.load_state_dict(state)
        self.pwm_net.requires_grad_(False)
        self.pwm_pretrained.fill_(True)

    def train(self, mode: bool = True) -> "ForceNet":
        """Set training mode; the frozen Feature-pwm branch always stays in eval mode."""
        super().train(mode)
        if self.spec.fusion == "cross_attention":
            self.pwm_net.eval()
        return self


def build_model(name: str, config: Any = "paper", **overrides: Any) -> ForceNet:
    """Table I name + config ("paper" | "small" | NetConfig | dict) -> untrained ForceNet.

    Example: ``build_model("tmcalexpwmnet", config="small")``.
    """
    if not isinstance(name, str) or name.lower() not in SPECS:
        raise ValueError(f"name must be one of {', '.join(MODEL_NAMES)}; got {name!r}")
    return ForceNet(SPECS[name.lower()], get_config(config, **overrides))


def build_pwm_net(config: Any = "paper", **overrides: Any) -> ForceNet:
    """The PWM pre-training network (images -> 4 PWM values) for a config -> ForceNet."""
    return ForceNet(PWM_NET, get_config(config, **overrides))
