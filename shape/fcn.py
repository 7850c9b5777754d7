"""A small fully-convolutional segmentation network (U-Net-like, PyTorch only) for the rod mask."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from cosserat.validation import as_count, as_image_uint8

from ._checks import as_rgb


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class FCN(nn.Module):
    """U-Net-like FCN: (B, 3, H, W) float images in [0, 1] -> (B, 1, H, W) rod logits; any H, W."""

    def __init__(self, width: int = 16, depth: int = 3):
        super().__init__()
        for name, v, hi in (("width", width, 512), ("depth", depth, 6)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= hi:
                raise ValueError(f"FCN {name} must be an integer from 1 to {hi}, got {v!r} (channels grow as "
                                 "width * 2**depth)")
        self.config = {"width": int(width), "depth": int(depth)}
        chans = [width * 2 ** i for i in range(depth)]
        self.down = nn.ModuleList()
        cin = 3
        for c in chans:
            self.down.append(_block(cin, c))
            cin = c
        self.bottom = _block(chans[-1], chans[-1] * 2)
        self.up = nn.ModuleList()
        cin = chans[-1] * 2
        for c in reversed(chans):
            self.up.append(_block(cin + c, c))
            cin = c
        self.head = nn.Conv2d(chans[0], 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return (B, 1, H, W) logits for (B, 3, H, W) images."""
        skips = []
        for blk in self.down:
            x = blk(x)
            skips.append(x)
            x = F.max_pool2d(x, 2, ceil_mode=True)
        x = self.bottom(x)
        for blk, skip in zip(self.up, reversed(skips)):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = blk(torch.cat([x, skip], dim=1))
        return self.head(x)


def to_tensor(rgb) -> torch.Tensor:
    """Return (B, 3, H, W) float32 in [0, 1] for an (H, W, 3) or (B, H, W, 3) image batch (uint8, or floats 0..1)."""
    arr = np.asarray(rgb)
    if arr.ndim == 3:
        arr = as_rgb("rgb", arr)[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(f"rgb must be (H, W, 3) or (B, H, W, 3), got shape {arr.shape}")
    arr = as_image_uint8("rgb", arr)
    return torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32) / 255.0).permute(0, 3, 1, 2)


def predict_mask(model: FCN, rgb, threshold: float = 0.5) -> np.ndarray:
    """Return the (H, W) bool mask (or (B, H, W) for a batch) predicted by `model` for uint8 RGB input."""
    single = np.asarray(rgb).ndim == 3
    model.eval()
    with torch.no_grad():
        prob = torch.sigmoid(model(to_tensor(rgb)))[:, 0].numpy()
    out = prob > threshold
    return out[0] if single else out


def train_fcn(images, masks, epochs: int = 10, batch_size: int = 8, lr: float = 1e-2, width: int = 16,
              depth: int = 3, seed: int = 0, model: FCN | None = None, log=None) -> FCN:
    """Train an FCN on (N, H, W, 3) uint8 images and (N, H, W) bool masks; returns the trained model.

    Loss: binary cross-entropy (positive class re-weighted) + soft Dice. Random horizontal flips.
    """
    images = np.asarray(images)
    masks = np.asarray(masks)
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"images must be (N, H, W, 3), got shape {images.shape}")
    if masks.shape != images.shape[:3]:
        raise ValueError(f"masks shape {masks.shape} does not match images {images.shape[:3]}")
    epochs = as_count("epochs", epochs)
    batch_size = as_count("batch_size", batch_size)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = model or FCN(width, depth)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    x_all = to_tensor(images)
    y_all = torch.from_numpy(masks.astype(np.float32))[:, None]
    pos = float(y_all.mean().clamp(min=1e-3))
    pos_weight = torch.tensor(min(0.5 / pos, 20.0))
    for epoch in range(epochs):
        model.train()
        order = rng.permutation(len(x_all))
        total = 0.0
        for start in range(0, len(order), batch_size):
            idx = torch.from_numpy(order[start:start + batch_size])
            x, y = x_all[idx], y_all[idx]
            if rng.random() < 0.5:
                x, y = x.flip(-1), y.flip(-1)
            logits = model(x)
            bce = F.binary_cross_entropy_with_logits(logits, y, pos_weight=pos_weight)
            p = torch.sigmoid(logits)
            dice = 1 - (2 * (p * y).sum() + 1) / (p.sum() + y.sum() + 1)
            loss = bce + dice
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        if log is not None:
            log(f"epoch {epoch + 1}/{epochs} loss {total / len(order):.4f}")
    model.eval()
    return model


def _weights_digest(state: dict) -> str:
    import hashlib
    h = hashlib.sha256()
    for k in sorted(state):
        t = state[k].detach().cpu().contiguous()
        h.update(f"{k}:{t.dtype}{tuple(t.shape)}:".encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def save_fcn(model: FCN, path) -> None:
    """Save an FCN's weights, configuration and the weights' SHA-256 to `path` (a .pt file)."""
    state = model.state_dict()
    torch.save({"config": model.config, "state_dict": state, "digest": _weights_digest(state)}, str(path))


def load_fcn(path) -> FCN:
    """Load an FCN saved with save_fcn from `path`; ValueError if it is missing, unsafe, damaged or not FCN weights.

    Read as plain data (``weights_only``: nothing in the file runs); the weights' SHA-256 is checked when the
    file carries one, and non-finite weights are refused.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"weights file not found: {p}")
    try:
        blob = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - unpickling or zip errors: not a safe, readable weights file
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)
        raise ValueError(f"{p} is not a readable, plain-data weights file (corrupt, or holds Python objects): "
                         f"{first[:200]}") from None
    if not isinstance(blob, dict) or "state_dict" not in blob or not isinstance(blob.get("config"), dict) \
            or not isinstance(blob["state_dict"], dict) \
            or not all(isinstance(v, torch.Tensor) for v in blob["state_dict"].values()):
        raise ValueError(f"{p} does not hold FCN weights saved by shape.fcn.save_fcn")
    state = blob["state_dict"]
    if "digest" in blob and blob["digest"] != _weights_digest(state):
        raise ValueError(f"{p} is corrupt: its weights do not match the SHA-256 stored with them")
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise ValueError(f"{p} holds non-finite weights in {bad[:3]}")
    try:
        model = FCN(**blob["config"])
        model.load_state_dict(state)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{p}: the weights do not fit an FCN of their config ({str(exc).splitlines()[0][:200]})"
                         ) from None
    model.eval()
    return model
