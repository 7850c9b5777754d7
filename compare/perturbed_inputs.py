"""Test inputs passed through a study's input perturbation: a Sequence whose arrays are perturbed (e.g. every
image shifted) and Views whose test sequences' aligned depth (m) gets the depth perturbation."""
from __future__ import annotations

import zlib

import numpy as np

from rigdata.dataset import Sequence

from softforce.views import Views

__all__ = ["InputPerturbed", "NoisyDepthViews"]


class InputPerturbed(Sequence):
    """A test sequence whose arrays pass through an input perturbation (e.g. every image shifted)."""

    def __init__(self, base, apply, magnitude, seed: int):
        super().__init__(base.name, len(base), base.keys(), getattr(base, "attrs", {}))
        self.base, self.apply, self.magnitude = base, apply, magnitude
        self.rng_seed = seed
        self._full: dict = {}

    def _load(self, key, frames=slice(None)):
        if key not in self._full:
            rng = np.random.default_rng([self.rng_seed, zlib.crc32(f"{self.name}/{key}".encode())])
            self._full[key] = self.apply(np.asarray(self.base[key]), self.magnitude, key, rng)
        return self._full[key][frames]


class NoisyDepthViews(Views):
    """Views whose test sequences' depth (after alignment, m) passes through the depth perturbation."""

    def __init__(self, spec, meta, train, *, apply, magnitude, targets, noise_seed: int, **kw):
        super().__init__(spec, meta, train, **kw)
        self.apply, self.magnitude, self.targets, self.noise_seed = apply, magnitude, set(targets), noise_seed
        self._noisy: dict = {}

    def arrays(self, seq):
        masks, depths = super().arrays(seq)
        name = getattr(seq, "name", None)
        if name not in self.targets:
            return masks, depths
        if name not in self._noisy:
            rng = np.random.default_rng([self.noise_seed, zlib.crc32(str(name).encode())])
            self._noisy[name] = self.apply(depths, self.magnitude, "depth", rng)
        return masks, self._noisy[name]
