"""Depth backends: oracle metric depth, DPT (transformers) or a given relative inverse depth, aligned to metric."""

from __future__ import annotations

import numpy as np

from ._checks import as_depth, as_rgb
from .alignment import align_relative_depth

BACKENDS = ("oracle", "dpt", "relative")


def estimate_depth(rgb, backend: str = "oracle", *, depth=None, relative=None, model=None, processor=None,
                   weights=None, align: dict | None = None) -> np.ndarray:
    """Return metric z-depth (H, W) in metres for an RGB frame (H, W, 3) with the chosen backend.

    oracle: depth= the true metric depth (validated, non-finite -> NaN). dpt: model=/processor= (or
    weights= a local folder) predict relative inverse depth, relative: relative= a given relative inverse
    depth (e.g. the testbed's depth_relative); both are aligned with align_relative_depth(**align), where
    align holds mask, K and the anchors (plane, R_CB, t_CB, rod_radius ...), e.g.
    ``estimate_depth(rgb, "relative", relative=rel, align=dict(mask=m, K=K, plane=pl, R_CB=R, t_CB=t))``.

    >>> rgb = np.zeros((4, 6, 3), np.uint8)
    >>> depth = np.full((4, 6), 0.5); depth[0, 0] = np.inf
    >>> z = estimate_depth(rgb, "oracle", depth=depth)
    >>> z.shape, float(z[1, 1]), bool(np.isnan(z[0, 0]))
    ((4, 6), 0.5, True)
    """
    rgb = as_rgb("rgb", rgb)
    if backend == "oracle":
        if depth is None:
            raise ValueError("the oracle backend needs depth= (metric z-depth in metres)")
        return as_depth("depth", depth, rgb.shape[:2])
    if backend == "dpt":
        from .dpt import load_dpt, predict_relative_depth
        if model is None:
            if weights is None:
                raise ValueError("the dpt backend needs model=/processor= or weights= (a local DPT folder)")
            model, processor = load_dpt(weights)
        if processor is None:
            raise ValueError("the dpt backend needs the image processor with the model (processor=)")
        rel = predict_relative_depth(rgb, model, processor)
    elif backend == "relative":
        if relative is None:
            raise ValueError("the relative backend needs relative= (relative inverse depth, larger = nearer)")
        rel = np.asarray(relative, dtype=float)
        if rel.shape != rgb.shape[:2]:
            raise ValueError(f"relative shape {rel.shape} does not match rgb shape {rgb.shape[:2]}")
    else:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if align is None:
        raise ValueError(f"the {backend} backend gives relative depth: pass align=dict(mask=..., K=..., plane=..., "
                         "R_CB=..., t_CB=...) to make it metric")
    return align_relative_depth(rel, **align)
