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

from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .alexnet import AlexNetEncoder
from .config import NetConfig, get_config

__all__ = ["ModelSpec", "TableIModel", "TABLE_I", "register_model", "ForceNet", "MODEL_NAMES", "SPECS",
           "PWM_NET", "build_model", "build_pwm_net", "scalexnet", "mcalexnet", "mcalexnet_pwm",
           "mcalexpwmnet", "tmcalexpwmnet", "HYBRID_SPECS", "register_hybrid", "pack_physics", "N_PHYSICS"]

N_PWM = 4
#: the raw physics input of a hybrid network, per frame: force (3) N, covariance (9, row-major) N^2, valid (1)
N_PHYSICS = 13
_PHYSICS_FEATURES = 10       # standardised force (3), log std (3), correlations (3), valid (1)
_LOGVAR_RANGE = (-12.0, 6.0)  # clamp of the Gaussian head's standardised log-variance


@dataclass(frozen=True)
class ModelSpec:
    """What a network sees and how it fuses: views, fusion kind, temporal decoder, output size."""

    name: str
    views: tuple[str, ...]
    fusion: str            # "concat" | "concat_pwm" | "cross_attention"
    temporal: bool
    out_dim: int = 3       # 3 for (Fx, Fy, Fz); 4 for the PWM pre-training network
    # hybrid networks (docs/hybrid.md); the Table I networks keep the defaults
    physics: str = "none"          # "none" | "token": the physics estimate as an extra input token
    head: str = "point"            # "point" (MSE) | "gaussian" (mean and log-variance per axis, Gaussian NLL)
    residual: bool = False         # the output is the physics force plus a learned correction
    physics_dropout: float = 0.0   # training: fraction of frames whose physics token is withheld

    @property
    def is_hybrid(self) -> bool:
        """True for a network with a physics input or a Gaussian head (trained on standardised outputs)."""
        return self.physics != "none" or self.head != "point"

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

#: hybrid configurations of the family (not Table I rows): name -> ModelSpec, filled by register_hybrid
HYBRID_SPECS: dict[str, ModelSpec] = {}


def register_hybrid(name: str, base: str, physics: str = "none", head: str = "gaussian", residual: bool = False,
                    physics_dropout: float = 0.0) -> ModelSpec:
    """Add a hybrid configuration of the Table I network ``base`` (physics token, head, residual) -> its spec."""
    if name in HYBRID_SPECS or name in TABLE_I or base not in TABLE_I:
        raise ValueError(f"hybrid {name!r} is registered twice or its base {base!r} is not a Table I network")
    if physics not in ("none", "token") or head not in ("point", "gaussian") or not 0 <= physics_dropout < 1:
        raise ValueError(f"hybrid {name!r}: physics must be none|token, head point|gaussian, dropout in [0, 1)")
    if residual and physics == "none":
        raise ValueError(f"hybrid {name!r}: a residual needs the physics input")
    spec = replace(TABLE_I[base].spec, name=name, physics=physics, head=head, residual=residual,
                   physics_dropout=float(physics_dropout))
    HYBRID_SPECS[name] = spec
    return spec


# the physics estimate as a fourth key/value token beside the three views in TMCAlexPWMNet's cross-attention
# (Feature-pwm the query), LSTM over the sequence, output = physics force + learned residual, Gaussian head
register_hybrid("tmcalexpwmnet-token", "tmcalexpwmnet", physics="token", head="gaussian", residual=True,
                physics_dropout=0.1)
# TMCAlexPWMNet with a Gaussian-likelihood head only: fused with the physics outside the network
register_hybrid("tmcalexpwmnet-gauss", "tmcalexpwmnet", physics="none", head="gaussian")


def pack_physics(force: np.ndarray, covariance: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Physics estimates force (T,3) N, covariance (T,3,3) N^2, valid (T,) -> (T, 13) float32 network input.

    Frames that are not valid (or hold non-finite values) get zeros and the valid flag 0.
    """
    f = np.asarray(force, float).reshape(-1, 3)
    c = np.asarray(covariance, float).reshape(len(f), 9)
    v = np.asarray(valid, bool).reshape(len(f)) & np.all(np.isfinite(f), 1) & np.all(np.isfinite(c), 1)
    out = np.zeros((len(f), N_PHYSICS), np.float32)
    out[v, :3], out[v, 3:12], out[v, 12] = f[v], c[v], 1.0
    return out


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
            self.pwm_embed = nn.Linear(N_PWM, d) if cfg.pwm_query in ("image+signal", "signal") else None
            fused = d
        elif spec.fusion == "concat_pwm":
            fused = len(spec.views) * d + N_PWM
        else:
            fused = len(spec.views) * d
        if spec.physics == "token":
            # the physics estimate (standardised force, log std, correlations, valid) lifted to one token:
            # a fourth key/value of the cross-attention, or concatenated for the concat fusions
            self.physics_embed = nn.Sequential(nn.Linear(_PHYSICS_FEATURES, cfg.head_hidden), nn.ReLU(inplace=True),
                                               nn.Linear(cfg.head_hidden, d))
            self.physics_token = nn.Parameter(torch.zeros(d))
            if spec.fusion != "cross_attention":
                fused += d
        self.fused_dim = fused
        out = spec.out_dim * (2 if spec.head == "gaussian" else 1)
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
                                         nn.Linear(cfg.head_hidden, out))
        else:
            # decoder[0:2] is the feature_dim-wide decoder feature (Feature-pwm in the PWM net)
            self.decoder = nn.Sequential(nn.Linear(fused, d), nn.ReLU(inplace=True),
                                         nn.Dropout(cfg.dropout),
                                         nn.Linear(d, cfg.head_hidden), nn.ReLU(inplace=True),
                                         nn.Linear(cfg.head_hidden, out))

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
        elif view == "rgb" and x.numel() and not bool(((x >= 0) & (x <= 1)).all()):
            raise ValueError(f"rgb: float image values must lie in 0..1 (uint8 images 0..255), got "
                             f"{float(torch.nan_to_num(x).min()):g}..{float(torch.nan_to_num(x).max()):g}"
                             + (" with NaN" if bool(torch.isnan(x).any()) else ""))
        x = x.float()
        if view == "depth":
            x = torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        size = self.cfg.image_size
        if x.shape[-2:] != (size, size):
            x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True,
                              align_corners=False)
        mean, std = getattr(self, f"{view}_mean"), getattr(self, f"{view}_std")
        return (x - mean.view(1, -1, 1, 1)) / std.view(1, -1, 1, 1)

    def _check_inputs(self, rgb, depth, mask, pwm, physics=None) -> tuple[int, int]:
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
        if physics is not None:
            if self.spec.physics == "none":
                raise ValueError(f"{self.name} takes no physics input")
            if not isinstance(physics, torch.Tensor) or tuple(physics.shape) != (b, t, N_PHYSICS) \
                    or not bool(torch.isfinite(physics).all()):
                got = tuple(physics.shape) if isinstance(physics, torch.Tensor) else type(physics).__name__
                raise ValueError(f"physics must be a finite (B, T, {N_PHYSICS}) tensor with B={b}, T={t} "
                                 f"(learned.pack_physics), got {got}")
        return b, t

    @property
    def needs_pwm_net(self) -> bool:
        """True when the network queries with the pre-trained Feature-pwm (cross-attention, pwm_query not
        "signal"): training runs the PWM pre-training stage first."""
        return self.spec.needs_pretraining and self.cfg.pwm_query != "signal"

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

    def physics_features(self, physics: torch.Tensor) -> torch.Tensor:
        """Raw physics (N, 13) (learned.pack_physics) -> (N, 10): standardised force, log std and
        correlations, zero where not valid, and the valid flag."""
        valid = (physics[:, 12:13] > 0.5).to(physics.dtype)
        force = (physics[:, :3] - self.out_mean) / self.out_std
        cov = physics[:, 3:12].reshape(-1, 3, 3)
        var = torch.diagonal(cov, dim1=1, dim2=2).clamp_min(1e-12)
        log_sd = (0.5 * torch.log(var) - torch.log(self.out_std)).clamp(-10.0, 10.0)
        sd = var.sqrt()
        corr = torch.stack([cov[:, 0, 1] / (sd[:, 0] * sd[:, 1]), cov[:, 0, 2] / (sd[:, 0] * sd[:, 2]),
                            cov[:, 1, 2] / (sd[:, 1] * sd[:, 2])], dim=1).clamp(-1.0, 1.0)
        return torch.cat([torch.cat([force, log_sd, corr], dim=1) * valid, valid], dim=1)

    def _physics_token(self, physics: torch.Tensor | None, n: int, like: torch.Tensor) -> torch.Tensor:
        """(N, 13) raw physics or None (no estimate) -> (N, feature_dim) physics token."""
        if physics is None:
            physics = torch.zeros(n, N_PHYSICS, dtype=like.dtype, device=like.device)
        return self.physics_embed(self.physics_features(physics.to(like.dtype))) + self.physics_token

    def fuse(self, frames: Mapping[str, torch.Tensor], pwm: torch.Tensor,
             physics: torch.Tensor | None = None) -> torch.Tensor:
        """Raw views (N, C, H, W), pwm (N, 4) and, for a hybrid, physics (N, 13) -> (N, fused_dim) features."""
        query = None
        if self.spec.fusion == "cross_attention" and self.cfg.pwm_query in ("image", "image+signal"):
            with torch.no_grad():
                query = self.pwm_net.pwm_feature(frames)
        return self.fuse_features(self.view_features(frames), pwm, physics, query)

    def fuse_features(self, feats: list, pwm: torch.Tensor, physics: torch.Tensor | None = None,
                      query: torch.Tensor | None = None) -> torch.Tensor:
        """Encoder features (a list of (N, feature_dim), one per view), pwm (N, 4) [, physics (N, 13)] and,
        for an image-based Feature-pwm, its query (N, feature_dim) -> (N, fused_dim) fused features."""
        pwm_n = (pwm.float() - self.pwm_mean) / self.pwm_std
        token = self._physics_token(physics, pwm.shape[0], feats[0]) if self.spec.physics == "token" else None
        if self.spec.fusion == "concat":
            return torch.cat(feats + ([token] if token is not None else []), dim=1)
        if self.spec.fusion == "concat_pwm":
            signal = pwm_n if self.cfg.pwm_input == "standardised" else pwm.float()
            return torch.cat(feats + [signal] + ([token] if token is not None else []), dim=1)
        if self.cfg.pwm_query == "signal":                 # no Feature-pwm: a learned embedding of the PWM
            query = self.pwm_embed(pwm_n)
        elif query is None:
            if self.cfg.pwm_query != "elevated":
                raise ValueError(f"pwm_query {self.cfg.pwm_query!r} needs the images' Feature-pwm (query=)")
            with torch.no_grad():
                query = self.pwm_net.elevate(pwm)
        elif self.pwm_embed is not None:
            query = query + self.pwm_embed(pwm_n)
        n = query.shape[0]
        tokens = self.kv_norm(torch.cat(feats, dim=1)).view(n, len(feats), -1) + self.view_embed
        if token is not None:
            tokens = torch.cat([tokens, token[:, None]], dim=1)
        q = self.q_norm(query)
        attended, _ = self.attn(q[:, None], tokens, tokens, need_weights=False)   # (N, 1, D)
        return self.attn_norm(q + attended[:, 0])

    def decode(self, fused: torch.Tensor) -> torch.Tensor:
        """(B, T, fused_dim) -> (B, T, out_dim) standardised outputs (LSTM over T if temporal)."""
        if self.spec.temporal:
            hidden, _ = self.lstm(self.seq_norm(fused))
            return self.decoder(hidden)
        return self.decoder(fused)

    def head(self, decoded: torch.Tensor, physics: torch.Tensor | None = None) -> torch.Tensor:
        """Decoder output (..., out_dim or 2 out_dim) and raw physics (..., 13) -> standardised outputs:
        (..., out_dim) means, for a Gaussian head followed by (..., out_dim) log-variances; a residual network
        adds the standardised physics force on frames where it is valid."""
        k = self.spec.out_dim
        mean = decoded[..., :k]
        if self.spec.residual and physics is not None:
            valid = (physics[..., 12:13] > 0.5).to(mean.dtype)
            mean = mean + valid * (physics[..., :3].to(mean.dtype) - self.out_mean) / self.out_std
        if self.spec.head != "gaussian":
            return mean
        return torch.cat([mean, decoded[..., k:].clamp(*_LOGVAR_RANGE)], dim=-1)

    def _drop_physics(self, physics: torch.Tensor | None) -> torch.Tensor | None:
        """Training only: withhold the physics of a random spec.physics_dropout fraction of frames."""
        p = self.spec.physics_dropout
        if physics is None or not self.training or p <= 0:
            return physics
        keep = (torch.rand(physics.shape[:-1], device=physics.device) >= p).to(physics.dtype)
        return physics * keep[..., None]

    def forward_normalised(self, rgb, depth, mask, pwm, physics=None) -> torch.Tensor:
        """Raw (B,T,...) inputs (+ physics (B,T,13) for a hybrid) -> (B, T, out_dim) standardised predictions
        (the training output; a Gaussian head appends (B, T, out_dim) standardised log-variances)."""
        b, t = self._check_inputs(rgb, depth, mask, pwm, physics)
        frames = {"rgb": rgb.flatten(0, 1)}
        for label, x in (("depth", depth), ("mask", mask)):
            if label in self._all_views():
                frames[label] = x.flatten(0, 1)
        physics = self._drop_physics(physics)
        flat = None if physics is None else physics.reshape(b * t, N_PHYSICS)
        fused = self.fuse(frames, pwm.reshape(b * t, N_PWM), flat)
        return self.head(self.decode(fused.view(b, t, -1)), physics)

    def forward_features(self, feats: torch.Tensor, pwm: torch.Tensor, physics: torch.Tensor | None = None
                         ) -> torch.Tensor:
        """Encoder features (B,T,V,feature_dim), pwm (B,T,4) [, physics (B,T,13)] -> the standardised output of
        forward_normalised (the hybrids' heads train on a frozen encoder's features this way)."""
        b, t, v, d = feats.shape
        physics = self._drop_physics(physics)
        flat = None if physics is None else physics.reshape(b * t, N_PHYSICS)
        fused = self.fuse_features(list(feats.reshape(b * t, v, d).unbind(1)), pwm.reshape(b * t, N_PWM), flat)
        return self.head(self.decode(fused.view(b, t, -1)), physics)

    def forward(self, rgb, depth, mask, pwm, physics=None, normalised: bool = False) -> torch.Tensor:
        """Raw (B,T,3,H,W), (B,T,1,H,W), (B,T,1,H,W), (B,T,4) [, physics (B,T,13)] -> (B,T,out_dim) forces
        in N (``normalised``: the standardised training output of forward_normalised instead)."""
        out = self.forward_normalised(rgb, depth, mask, pwm, physics)
        if normalised:
            return out
        return out[..., :self.spec.out_dim] * self.out_std + self.out_mean

    def gaussian(self, normalised: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Gaussian head only: standardised (..., 2 out_dim) outputs -> (mean N, variance N^2), each (..., out_dim)."""
        if self.spec.head != "gaussian":
            raise ValueError(f"{self.name} has no Gaussian head")
        k = self.spec.out_dim
        return (normalised[..., :k] * self.out_std + self.out_mean,
                torch.exp(normalised[..., k:]) * self.out_std ** 2)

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
    """Table I (or hybrid) name + config ("paper" | "small" | NetConfig | dict) -> untrained ForceNet.

    Example: ``build_model("tmcalexpwmnet", config="small")``.
    """
    known = {**SPECS, **HYBRID_SPECS}
    if not isinstance(name, str) or name.lower() not in known:
        raise ValueError(f"name must be one of {', '.join(MODEL_NAMES)} (or a hybrid: {', '.join(HYBRID_SPECS)}); "
                         f"got {name!r}")
    return ForceNet(known[name.lower()], get_config(config, **overrides))


def build_pwm_net(config: Any = "paper", **overrides: Any) -> ForceNet:
    """The PWM pre-training network (images -> 4 PWM values) for a config -> ForceNet."""
    return ForceNet(PWM_NET, get_config(config, **overrides))
