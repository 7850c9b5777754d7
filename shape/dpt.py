"""DPT monocular depth through `transformers` (DPTForDepthEstimation + its image processor), offline.

The network predicts relative inverse depth (larger = nearer), affine-invariant: align it to metric
depth with shape.alignment. Weights are read from a local folder only (no downloads).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from ._checks import as_rgb


def _processor_class():
    try:
        from transformers import DPTImageProcessorPil as cls   # no torchvision needed
    except ImportError:                                        # older transformers
        from transformers import DPTImageProcessor as cls
    return cls


def load_dpt(folder):
    """Return (model, processor) loaded from a local folder saved with save_pretrained (no network access)."""
    from transformers import DPTForDepthEstimation
    p = Path(folder)
    if not p.is_dir() or not (p / "config.json").is_file():
        raise ValueError(f"DPT weights folder not found or has no config.json: {p}")
    model = DPTForDepthEstimation.from_pretrained(str(p), local_files_only=True)
    model.eval()
    cls = _processor_class()
    if (p / "preprocessor_config.json").is_file():
        processor = cls.from_pretrained(str(p), local_files_only=True)
    else:
        size = int(getattr(model.config, "image_size", 384))
        processor = cls(size={"height": size, "width": size}, keep_aspect_ratio=False)
    return model, processor


def tiny_dpt(image_size: int = 64, seed: int = 0):
    """Return (model, processor) of a tiny randomly initialised DPT (for tests and offline plumbing checks)."""
    from transformers import DPTConfig, DPTForDepthEstimation
    torch.manual_seed(seed)
    cfg = DPTConfig(hidden_size=32, num_hidden_layers=4, num_attention_heads=4, intermediate_size=64,
                    image_size=image_size, patch_size=16, neck_hidden_sizes=[16, 32, 32, 32],
                    fusion_hidden_size=16, head_hidden_size=16, backbone_out_indices=[0, 1, 2, 3])
    model = DPTForDepthEstimation(cfg).eval()
    processor = _processor_class()(size={"height": image_size, "width": image_size}, keep_aspect_ratio=False)
    return model, processor


def predict_relative_depth(rgb, model, processor) -> np.ndarray:
    """Return the (H, W) float32 relative inverse depth predicted for an (H, W, 3) uint8 image."""
    rgb = as_rgb("rgb", rgb)
    inputs = processor(images=rgb, return_tensors="pt")
    with torch.no_grad():
        pred = model(**inputs).predicted_depth
    if pred.ndim == 3:
        pred = pred[:, None]
    out = F.interpolate(pred, size=rgb.shape[:2], mode="bicubic", align_corners=False)
    return out[0, 0].numpy().astype(np.float32)
