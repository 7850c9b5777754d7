"""In-memory frame store for training and inference: resized views, PWM, targets, batches, stats."""
from __future__ import annotations

from collections import OrderedDict
from typing import Any, Iterable, Sequence as SequenceT

import numpy as np
import torch
import torch.nn.functional as F

from cosserat.validation import as_image_uint8

__all__ = ["prepare_sequence", "FrameStore", "compute_stats", "resize_views", "shared_views", "clear_shared_views"]

N_PWM = 4
_CHUNK = 64
MIN_IMAGE_SIDE = 8      # px: a smaller image holds no rod to see
#: how many (sequences, view, size) tensors the shared view store keeps (least recently used dropped first)
SHARED_ENTRIES = 8
_SHARED: "OrderedDict[tuple, tuple[list, torch.Tensor, dict]]" = OrderedDict()


def _array(seq: Any, key: str) -> np.ndarray:
    try:
        value = seq[key]
    except (KeyError, IndexError, TypeError) as exc:
        raise ValueError(f"sequence {getattr(seq, 'name', '?')!r} has no {key!r} array") from exc
    return np.asarray(value)


def _check_side(name, view: str, arr: np.ndarray) -> None:
    """Refuse images smaller than MIN_IMAGE_SIDE on a side (a 1x1 image still gives finite, meaningless forces)."""
    if arr.shape[1] < MIN_IMAGE_SIDE or arr.shape[2] < MIN_IMAGE_SIDE:
        raise ValueError(f"sequence {name!r}: {view} images of {arr.shape[1]}x{arr.shape[2]} pixels hold no rod to "
                         f"see (need at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE})")


def resize_views(x: torch.Tensor, size: int) -> torch.Tensor:
    """(N, C, H, W) float tensor -> (N, C, size, size), bilinear with antialiasing (the model's resize)."""
    if x.shape[-2:] == (size, size):
        return x
    out = [F.interpolate(x[i:i + _CHUNK], size=(size, size), mode="bilinear", antialias=True,
                         align_corners=False) for i in range(0, x.shape[0], _CHUNK)]
    return torch.cat(out, dim=0)


def prepare_sequence(seq: Any, views: Iterable[str], image_size: int,
                     targets: Iterable[str] = ("force",)) -> dict[str, torch.Tensor]:
    """A testbed Sequence (or mapping) -> dict of tensors at the network size.

    Returns "rgb" (T,3,S,S) uint8, "depth" (T,1,S,S) float32 m (non-finite -> 0),
    "mask" (T,1,S,S) float32 in [0, 1], "pwm" (T,4) float32 and each requested target
    ("force" (T,3) N, "pwm") as float32; only the requested views are loaded.
    """
    name = getattr(seq, "name", "?")
    pwm = _array(seq, "pwm").astype(np.float32)
    if pwm.ndim != 2 or pwm.shape[1] != N_PWM or pwm.shape[0] < 1:
        raise ValueError(f"sequence {name!r}: pwm must be (T, {N_PWM}), got {pwm.shape}")
    if not np.all(np.isfinite(pwm)):
        raise ValueError(f"sequence {name!r}: pwm has non-finite values (frame "
                         f"{int(np.flatnonzero(~np.isfinite(pwm).all(axis=1))[0])})")
    t = pwm.shape[0]
    out: dict[str, torch.Tensor] = {"pwm": torch.from_numpy(pwm)}
    for view in views:
        arr = _array(seq, view)
        if view == "rgb":
            if arr.ndim != 4 or arr.shape[-1] != 3 or arr.shape[0] != t:
                raise ValueError(f"sequence {name!r}: rgb must be (T={t}, H, W, 3), got {arr.shape}")
            _check_side(name, view, arr)
            arr = as_image_uint8(f"sequence {name!r}: rgb", arr)      # float images 0..1, integers 0..255
            x = torch.from_numpy(np.ascontiguousarray(arr)).permute(0, 3, 1, 2)
            x = x.float() / 255.0
            x = resize_views(x, image_size)
            out["rgb"] = (x * 255.0).round_().clamp_(0, 255).to(torch.uint8)
        elif view in ("depth", "mask"):
            if arr.ndim != 3 or arr.shape[0] != t:
                raise ValueError(f"sequence {name!r}: {view} must be (T={t}, H, W), got {arr.shape}")
            _check_side(name, view, arr)
            if view == "mask" and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise ValueError(f"sequence {name!r}: mask has non-finite values")
            x = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))[:, None]
            if view == "depth":
                x = torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
            out[view] = resize_views(x, image_size)
        else:
            raise ValueError(f"unknown view {view!r}; views are rgb, depth, mask")
    for key in targets:
        if key == "pwm":
            continue
        arr = _array(seq, key).astype(np.float32)
        if arr.ndim != 2 or arr.shape[0] != t:
            raise ValueError(f"sequence {name!r}: {key} must be (T={t}, k), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"sequence {name!r}: {key} has non-finite values")
        out[key] = torch.from_numpy(arr)
    return out


def shared_views(sequences: SequenceT[Any], view: str, image_size: int) -> torch.Tensor:
    """Sequences, one view name and the network size -> that view of all their frames, prepared
    (prepare_sequence) and concatenated: (N, C, S, S), built once and shared.

    The tensor is kept for the process, keyed by the identity of each sequence's source array, the view and
    the size, so every network of a run that trains on the same split reads the same tensor instead of
    resizing the images again. The source arrays are held with it (their identity stays valid) and treated
    as read-only; at most SHARED_ENTRIES tensors are kept. ``clear_shared_views()`` drops them.
    """
    arrays = [_array(s, view) for s in sequences]
    key = (view, int(image_size), tuple(id(a) for a in arrays))
    hit = _SHARED.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], arrays)):
        _SHARED.move_to_end(key)
        return hit[1]
    x = torch.cat([prepare_sequence(s, (view,), image_size, targets=())[view] for s in sequences], dim=0)
    _SHARED[key] = (arrays, x, {})
    while len(_SHARED) > SHARED_ENTRIES:
        _SHARED.popitem(last=False)
    return x


def clear_shared_views() -> None:
    """Forget every tensor of the shared view store (shared_views)."""
    _SHARED.clear()


def _shared_stats(x: torch.Tensor) -> dict | None:
    """The statistics cache of a tensor made by shared_views (None for any other tensor)."""
    return next((entry[2] for entry in _SHARED.values() if entry[1] is x), None)


class FrameStore:
    """All frames of some sequences, resized, concatenated, with frame and window batching.

    Example: ``store = FrameStore(ds.split("train"), ("rgb",), 96); store.batch(idx, 1)``.
    """

    def __init__(self, sequences: SequenceT[Any], views: Iterable[str], image_size: int,
                 target: str = "force", physics: dict | None = None, loss_weight: dict | None = None):
        sequences = list(sequences)
        if not sequences:
            raise ValueError("sequences is empty: no frames to train or evaluate on")
        if target not in ("force", "pwm"):
            raise ValueError(f"target must be 'force' or 'pwm', got {target!r}")
        self.views, self.target, self.image_size = tuple(views), target, image_size
        self.names = [str(getattr(s, "name", i)) for i, s in enumerate(sequences)]
        parts = [prepare_sequence(s, (), image_size, targets=(target,)) for s in sequences]
        self.lengths = np.array([p["pwm"].shape[0] for p in parts], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)
        self.data = {k: torch.cat([p[k] for p in parts], dim=0) for k in parts[0]}
        for view in self.views:              # the images: resized once per split and view, shared by all networks
            x = shared_views(sequences, view, image_size)
            if x.shape[0] != len(self):
                raise ValueError(f"view {view!r} has {x.shape[0]} frames, the sequences' pwm {len(self)}")
            self.data[view] = x
        # hybrid networks: per-frame physics inputs (T, 13) and loss weights (T,), by sequence name
        for key, arrays, width in (("physics", physics, 13), ("weight", loss_weight, None)):
            if arrays is not None:
                self.data[key] = torch.cat([self._per_frame(arrays, n, int(t), key, width)
                                            for n, t in zip(self.names, self.lengths)], dim=0)

    @staticmethod
    def _per_frame(arrays: dict, name: str, t: int, key: str, width: int | None) -> torch.Tensor:
        """arrays[name] checked to be (t, width) (or (t,)) finite values -> float32 tensor."""
        if name not in arrays:
            raise ValueError(f"{key} has no entry for sequence {name!r}")
        a = np.asarray(arrays[name], dtype=np.float32)
        shape = (t, width) if width else (t,)
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise ValueError(f"{key} of sequence {name!r} must be finite with shape {shape}, got {a.shape}")
        return torch.from_numpy(a)

    def __len__(self) -> int:
        return int(self.lengths.sum())

    def frame_samples(self) -> np.ndarray:
        """(N, 2) [start, length=1] samples, one per frame."""
        return np.stack([np.arange(len(self)), np.ones(len(self), dtype=np.int64)], axis=1)

    def window_samples(self, length: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """(M, 2) [global start, length] windows tiling every sequence once, random phase per sequence.

        Each sequence is cut into windows of ``length`` frames starting at a phase drawn from
        ``rng`` (0 when None); the frames before the phase form one shorter first window.
        """
        out = []
        for off, n in zip(self.offsets, self.lengths):
            phase = int(rng.integers(0, length)) if rng is not None else 0
            phase = min(phase, int(n))
            if phase:
                out.append((off, phase))
            for s in range(phase, int(n), length):
                out.append((off + s, min(length, int(n) - s)))
        return np.asarray(out, dtype=np.int64)

    def batch(self, samples: np.ndarray, length: int) -> tuple[dict[str, torch.Tensor],
                                                                torch.Tensor, torch.Tensor]:
        """(B, 2) [start, n] samples -> (inputs {view: (B,L,C,S,S), "pwm": (B,L,4)}, target (B,L,k), valid (B,L)).

        Windows shorter than ``length`` are padded at the end (repeating their last frame)
        and marked invalid, so causal models see the same history.
        """
        samples = np.asarray(samples, dtype=np.int64).reshape(-1, 2)
        steps = np.arange(length)[None, :]
        valid = steps < samples[:, 1:2]
        idx = samples[:, :1] + np.minimum(steps, samples[:, 1:2] - 1)
        index = torch.from_numpy(idx.reshape(-1))
        b = samples.shape[0]
        keys = (*self.views, "pwm") + (("physics",) if "physics" in self.data else ())
        inputs = {k: self.data[k].index_select(0, index).view(b, length, *self.data[k].shape[1:])
                  for k in keys}
        target = self.data[self.target].index_select(0, index).view(b, length, -1)
        valid = torch.from_numpy(valid)
        if "weight" in self.data:            # frames excluded from the loss (weight 0) are not valid steps
            valid = valid & (self.data["weight"].index_select(0, index).view(b, length) > 0)
        return inputs, target, valid


def compute_stats(store: FrameStore) -> dict[str, np.ndarray]:
    """Normalisation statistics (means and stds of views, PWM and the target) of a FrameStore."""
    def mean_std(x: torch.Tensor, dims: tuple[int, ...], scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        cache = _shared_stats(x)                 # a shared view's statistics are computed once too
        if cache is not None and (dims, scale) in cache:
            return cache[(dims, scale)][0].copy(), cache[(dims, scale)][1].copy()
        result = _mean_std((x.float() / scale).double() if scale != 1.0 else x.double(), dims)
        if cache is not None:
            cache[(dims, scale)] = result
        return result[0].copy(), result[1].copy()

    def _mean_std(x: torch.Tensor, dims: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        mean = x.mean(dim=dims)
        std = x.std(dim=dims, unbiased=False)
        std = torch.where(std > 1e-8, std, torch.ones_like(std))
        return mean.reshape(-1).numpy(), std.reshape(-1).numpy()

    stats: dict[str, np.ndarray] = {}
    if "rgb" in store.data:
        stats["rgb_mean"], stats["rgb_std"] = mean_std(store.data["rgb"], (0, 2, 3), 255.0)
    else:
        stats["rgb_mean"], stats["rgb_std"] = np.full(3, 0.5), np.full(3, 0.25)
    for view, default in (("depth", (0.0, 1.0)), ("mask", (0.5, 0.5))):
        if view in store.data:
            stats[f"{view}_mean"], stats[f"{view}_std"] = mean_std(store.data[view], (0, 1, 2, 3))
        else:
            stats[f"{view}_mean"], stats[f"{view}_std"] = np.array([default[0]]), np.array([default[1]])
    stats["pwm_mean"], stats["pwm_std"] = mean_std(store.data["pwm"], (0,))
    stats["out_mean"], stats["out_std"] = mean_std(store.data[store.target], (0,))
    return stats
