"""Checkpoint files: save atomically, load safely and verified, rebuild the model they hold.

A checkpoint is a ``torch.save`` dict of plain data only (tensors, numbers, strings, lists, dicts), so it is
read with ``torch.load(weights_only=True)``: a file cannot run code when it is loaded. It carries a SHA-256
``digest`` over its whole content (every tensor's dtype, shape and bytes, every other value), checked on
every load, so a damaged file is refused instead of predicting nonsense. Weights that are not finite are
refused too, and the network's name, spec and config are checked against the model that is asked for.
Every failure is a :class:`CheckpointError` (a ValueError) that names the file.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import re
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import get_config
from .model import HYBRID_SPECS, MODEL_NAMES, PWM_NET, SPECS, ForceNet, ModelSpec, build_model, build_pwm_net

__all__ = ["FORMAT", "CheckpointError", "save_checkpoint", "load_checkpoint", "model_from_checkpoint",
           "verify_checkpoint", "payload_digest"]

FORMAT = "softforce-learned-v2"
_OLD_FORMATS = ("softforce-learned-v1",)
_REQUIRED = ("format", "name", "spec", "config", "state", "epoch", "normalisation", "digest")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unsafe, corrupt, non-finite or holds another network (the message names it)."""


# --------------------------------------------------------------------------- plain data and its digest
def _plain(obj: Any) -> Any:
    """obj with NumPy arrays/scalars turned into tensors/Python numbers (what weights_only loading accepts)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj).copy())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        kind = OrderedDict if isinstance(obj, OrderedDict) else dict     # a state_dict stays ordered
        return kind((k, _plain(v)) for k, v in obj.items())
    if isinstance(obj, (list, tuple)):
        return type(obj)(_plain(v) for v in obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _tensor_bytes(t: torch.Tensor) -> bytes | memoryview:
    t = t.detach().cpu().contiguous()
    if t.numel() == 0:
        return b""
    return memoryview(t.reshape(-1).view(torch.uint8).numpy())


def _feed(h, obj: Any) -> None:
    if isinstance(obj, torch.Tensor):
        h.update(f"T{obj.dtype}{tuple(obj.shape)}:".encode())
        h.update(_tensor_bytes(obj))
    elif isinstance(obj, dict):
        h.update(f"D{len(obj)}:".encode())
        for k in sorted(obj, key=repr):
            _feed(h, k)
            _feed(h, obj[k])
    elif isinstance(obj, (list, tuple)):
        h.update(f"{'L' if isinstance(obj, list) else 'U'}{len(obj)}:".encode())
        for v in obj:
            _feed(h, v)
    elif obj is None or isinstance(obj, (bool, int, float, str, bytes)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    else:
        raise TypeError(f"checkpoint values must be plain data or tensors, got {type(obj).__name__}")


def payload_digest(payload: dict[str, Any]) -> str:
    """SHA-256 (hex) over a checkpoint dict's content, its ``digest`` entry excluded."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in payload.items() if k != "digest"})
    return h.hexdigest()


# --------------------------------------------------------------------------- save / load
def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write a checkpoint dict to ``path`` atomically (temporary file + rename), with its digest -> the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = _plain({k: v for k, v in payload.items() if k not in ("format", "digest", "path")})
    data["format"] = FORMAT
    data["digest"] = payload_digest(data)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(data, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike, expected_name: str | None = None) -> dict[str, Any]:
    """Read and verify a checkpoint -> its dict; CheckpointError (a ValueError) naming the file otherwise.

    Verified: a plain-data file (``weights_only`` load: no code runs), the format, the required fields, the
    SHA-256 digest of the content, finite weights and normalisation, the network's name (``expected_name``),
    its spec and its config.
    """
    p = Path(path)
    where = f"checkpoint {str(p)!r}"
    if not p.is_file():
        raise CheckpointError(f"checkpoint_path {str(p)!r} does not exist or is not a file")
    why = _not_a_torch_file(p)
    if why:
        raise CheckpointError(f"checkpoint_path {str(p)!r} is not a readable torch checkpoint: {why}")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any read failure means "not a readable checkpoint"
        text = str(exc)
        unsafe = re.search(r"GLOBAL ([\w.]+)", text)
        if unsafe:
            raise CheckpointError(
                f"{where} is not a safe learned checkpoint: it asks to load the Python object "
                f"{unsafe.group(1)!r}, and checkpoints are read as plain data only (nothing in them is run). "
                f"Checkpoints written before format {FORMAT} must be trained again") from None
        first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
        if "Weights only load failed" in first:
            first = "not a torch.save file"
        if len(first) < 12:                   # a bare key or number says nothing: name the exception too
            first = f"{type(exc).__name__}({first})" if first else type(exc).__name__
        raise CheckpointError(f"checkpoint_path {str(p)!r} is not a readable torch checkpoint "
                              f"(corrupt or truncated?): {first[:200]}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") not in (FORMAT,) + _OLD_FORMATS:
        raise CheckpointError(f"checkpoint_path {str(p)!r} is not a learned checkpoint (format {FORMAT})")
    if ckpt["format"] != FORMAT:
        raise CheckpointError(f"{where} has the old format {ckpt['format']!r} without a checksum; "
                              f"train it again (this version writes {FORMAT})")
    missing = [k for k in _REQUIRED if k not in ckpt]
    if missing:
        raise CheckpointError(f"{where} lacks fields {missing}")
    try:
        digest = payload_digest(ckpt)
    except TypeError as exc:
        raise CheckpointError(f"{where}: {exc}") from None
    if digest != ckpt["digest"]:
        raise CheckpointError(f"{where} is corrupt or was changed after saving: its content does not match the SHA-256 "
                              "digest stored in it (edited by hand, or damaged on disk or in transfer); use an "
                              "intact copy or train again")
    verify_checkpoint(ckpt, str(p), expected_name)
    return ckpt


def _not_a_torch_file(p: Path) -> str:
    """'' if the file starts like a torch.save file (a zip archive, or a legacy pickle), else what it is."""
    with open(p, "rb") as f:
        head = f.read(64)
    if not head:
        return "the file is empty (0 bytes): an interrupted save or copy?"
    if head.startswith(b"PK\x03\x04") or head[:1] == b"\x80":
        return ""
    printable = all(32 <= b < 127 or b in (9, 10, 13) for b in head)
    kind = "text" if printable else "binary data"
    return f"it holds {kind} starting {head[:24]!r}, not a torch.save archive"


def _non_finite(tensors: dict[str, Any]) -> list[str]:
    return [k for k, v in tensors.items()
            if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all())]


def verify_checkpoint(ckpt: dict[str, Any], source: str = "checkpoint", expected_name: str | None = None) -> None:
    """Check a loaded checkpoint's name, spec, config, weights and normalisation; CheckpointError otherwise."""
    where = f"checkpoint {source!r}"
    name = ckpt.get("name")
    if expected_name is not None and name != expected_name:
        raise CheckpointError(f"{where} holds model {name!r}, not {expected_name!r}")
    known = {**SPECS, **HYBRID_SPECS, PWM_NET.name: PWM_NET}
    if name not in known:
        raise CheckpointError(f"{where} holds unknown model {name!r} (known: {', '.join(known)})")
    spec = ckpt.get("spec")
    want = dataclasses.asdict(known[name])
    # fields added to ModelSpec later (the hybrid ones) read as their defaults in older checkpoints
    defaults = {f.name: f.default for f in dataclasses.fields(ModelSpec) if f.default is not dataclasses.MISSING}
    if isinstance(spec, dict):
        spec = {**{k: v for k, v in defaults.items() if k not in spec}, **spec}
    if not isinstance(spec, dict) or {k: (list(v) if isinstance(v, tuple) else v) for k, v in spec.items()} != \
            {k: (list(v) if isinstance(v, tuple) else v) for k, v in want.items()}:
        raise CheckpointError(f"{where} names model {name!r} but its spec {spec!r} is not that model's {want!r}")
    try:
        get_config(dict(ckpt["config"]) if isinstance(ckpt["config"], dict) else ckpt["config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{where} has an invalid config: {exc}") from None
    state = ckpt.get("state")
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{where}: 'state' must be a dict of tensors (a model state_dict)")
    bad = _non_finite(state)
    if bad:
        raise CheckpointError(f"{where} holds non-finite weights (NaN or inf) in {bad[:5]}"
                              f"{' and more' if len(bad) > 5 else ''}: a diverged training run; train again")
    norm = ckpt.get("normalisation")
    if not isinstance(norm, dict):
        raise CheckpointError(f"{where}: 'normalisation' must be a dict of statistics")
    for key, value in norm.items():
        arr = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(arr)) or (key.endswith("_std") and np.any(arr <= 0)):
            raise CheckpointError(f"{where}: normalisation {key!r} must be finite"
                                  f"{' and > 0' if key.endswith('_std') else ''}, got {arr.tolist()}")
    epoch = ckpt.get("epoch")
    if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
        raise CheckpointError(f"{where}: 'epoch' must be a non-negative integer, got {epoch!r}")
    best = ckpt.get("best_val", 0.0)
    if not isinstance(best, (int, float)) or math.isnan(best):
        raise CheckpointError(f"{where}: 'best_val' must be a number, got {best!r}")


def check_optimizer_state(ckpt: dict[str, Any], source: str) -> None:
    """Refuse a resume from an optimiser state with non-finite moments (it would train NaN)."""
    opt = ckpt.get("optimizer")
    if not isinstance(opt, dict) or "state" not in opt or "param_groups" not in opt:
        raise CheckpointError(f"checkpoint {source!r} has no optimiser state to resume from")
    bad = [f"{k}.{n}" for k, st in opt["state"].items() if isinstance(st, dict) for n in _non_finite(st)]
    if bad:
        raise CheckpointError(f"checkpoint {source!r} holds a non-finite optimiser state ({bad[:3]}); "
                              "it cannot be resumed: delete it or use another out_dir")


def model_from_checkpoint(ckpt: dict[str, Any], source: str = "checkpoint") -> ForceNet:
    """Checkpoint dict -> the ForceNet it holds, weights and normalisation loaded, in eval mode."""
    name = ckpt["name"]
    try:
        cfg = get_config(ckpt["config"])
    except ValueError as exc:
        raise CheckpointError(f"checkpoint {source!r} has an invalid config: {exc}") from None
    if name == PWM_NET.name:
        model = build_pwm_net(cfg)
    elif name in MODEL_NAMES or name in HYBRID_SPECS:
        model = build_model(name, cfg)
    else:
        raise CheckpointError(f"checkpoint {source!r} holds unknown model {name!r}")
    try:
        model.load_state_dict(ckpt["state"])
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise CheckpointError(f"checkpoint {source!r}: its weights do not fit the {name!r} network of its own "
                              f"config ({' '.join(first[:2])[:300]})") from None
    model.requires_grad_(False)
    return model.eval()
