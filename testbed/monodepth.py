"""A second model of what a monocular depth network writes, independent of ``testbed.degrade.RelativeDepth``.

The testbed's own model is an affine map of Gaussian-blurred inverse depth with a multiplicative bicubic
noise field. This one errs differently, as a DPT-style network seen through its viewer does:

* **edge blur across the rod's silhouette**: inside a band about the silhouette's edge the inverse depth is
  a mix of the rod's and the background's (a box filter weighted by the distance to the edge), while the
  image elsewhere stays sharp;
* **a non-linear monotone map of inverse depth**, drawn per sequence: a power law mixed with a logistic step
  (larger = nearer is kept, affinity is not);
* **a smooth warp**: a few low-frequency plane waves (at most 1.5 cycles per image) that drift slowly from
  frame to frame, multiplying the mapped value;
* **per-frame min-max normalisation** to 0 … 1 (an 8- or 16-bit PNG is then its quantisation).

``MonocularDepthModel(rng, height, width)(depth, mask)`` -> relative inverse depth (H, W) float 0 … 1.
"""
from __future__ import annotations

import zlib

import cv2
import numpy as np

from rigdata.encodings import normalise_per_frame

__all__ = ["MonocularDepthModel"]


class MonocularDepthModel:
    """Metric z-depth (H, W) m and rod mask -> relative inverse depth in 0 … 1; one instance per sequence."""

    def __init__(self, rng: np.random.Generator, height: int, width: int):
        self.rng = rng
        self.height, self.width = int(height), int(width)
        self.gamma = float(rng.uniform(0.65, 1.5))           # power of the normalised inverse depth
        self.step = float(rng.uniform(0.0, 0.25))            # weight of the logistic part
        self.centre = float(rng.uniform(0.3, 0.7))
        self.steep = float(rng.uniform(3.0, 8.0))
        self.band_px = max(1.5, 3.0 * width / 640.0)          # half-width of the blurred band at the edge
        self.box_px = max(3, int(round(7 * width / 640.0)) | 1)
        self.amp = float(rng.uniform(0.02, 0.05))             # relative amplitude of the warp
        self.waves = [(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(0, 2 * np.pi))
                      for _ in range(3)]
        self.noise = 0.002
        self.range = None                                     # the sequence's inverse-depth range (1/m)

    @classmethod
    def for_sequence(cls, seed: int, name: str, height: int, width: int) -> "MonocularDepthModel":
        """The model of sequence ``name`` under ``seed`` (the same draws wherever it is built)."""
        return cls(np.random.default_rng([int(seed), zlib.crc32(str(name).encode()), 7]), height, width)

    def _map(self, q: np.ndarray) -> np.ndarray:
        """The sequence's monotone map of normalised inverse depth q (0 … 1, clipped)."""
        q = np.clip(q, 0.0, 1.0)
        logistic = 1.0 / (1.0 + np.exp(-self.steep * (q - self.centre)))
        lo = 1.0 / (1.0 + np.exp(self.steep * self.centre))
        hi = 1.0 / (1.0 + np.exp(-self.steep * (1.0 - self.centre)))
        return (1.0 - self.step) * q ** self.gamma + self.step * (logistic - lo) / (hi - lo)

    def _warp(self) -> np.ndarray:
        """The multiplicative low-frequency field (H, W) of this frame (its phases drift)."""
        H, W = self.height, self.width
        y, x = np.mgrid[0:H, 0:W]
        field = np.zeros((H, W))
        for i, (fx, fy, ph) in enumerate(self.waves):
            field += np.cos(2 * np.pi * (fx * x / W + fy * y / H) + ph)
            self.waves[i] = (fx, fy, ph + float(self.rng.normal(0.0, 0.05)))
        return 1.0 + self.amp * field / len(self.waves)

    def __call__(self, depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Depth (H, W) m (NaN / <= 0: nothing seen) and rod mask (H, W) bool -> relative depth (H, W) 0 … 1."""
        d = np.asarray(depth, float)
        if d.shape != (self.height, self.width) or np.shape(mask) != d.shape:
            raise ValueError(f"depth {d.shape} and mask {np.shape(mask)} must be ({self.height}, {self.width})")
        ok = np.isfinite(d) & (d > 0)
        inv = np.where(ok, 1.0 / np.where(ok, d, 1.0), 0.0)
        if ok.any() and self.range is None:                   # fixed per sequence: the map does not renormalise
            lo, hi = np.percentile(inv[ok], [0.5, 99.5])
            self.range = (float(lo) * 0.95, float(hi) * 1.05)
        m = np.asarray(mask, bool).astype(np.uint8)
        # edge blur: mix in a box-filtered image within band_px of the silhouette's edge (both sides)
        dist = np.minimum(cv2.distanceTransform(1 - m, cv2.DIST_L2, 3), cv2.distanceTransform(m, cv2.DIST_L2, 3))
        wmix = np.clip(1.0 - dist / (2.0 * self.band_px), 0.0, 1.0)
        boxed = cv2.blur(inv.astype(np.float32), (self.box_px, self.box_px)).astype(float)
        inv = (1.0 - wmix) * inv + wmix * boxed
        lo, hi = self.range if self.range is not None else (0.0, 1.0)
        v = self._map((inv - lo) / max(hi - lo, 1e-12)) * self._warp()
        v = v + self.noise * self.rng.standard_normal(v.shape)
        return normalise_per_frame(v).astype(np.float32)
