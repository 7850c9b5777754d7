"""One sequence of the synthetic rig, simulated and rendered: deterministic in (seed, sequence index, rig,
frames), its physics drawn on the dataset's true (manufactured) robot, redrawn when the physics fails."""
from __future__ import annotations

import json

import numpy as np

from .degrade import NoisyMask, RelativeDepth
from .render import Renderer
from .rig import Rig
from .simulate import SequenceFailed, simulate_sequence
from .version import GENERATOR_VERSION

__all__ = ["sequence_name", "true_robot", "make_sequence"]

_MAX_ATTEMPTS = 6
_TEXTURE_KEY = (1 << 30) + 1  # seed-sequence key of the rig's wall texture (the same for all sequences)
_ROBOT_KEY = (1 << 30) + 2    # seed-sequence key of the manufactured (true) robot, drawn once per dataset
_renderers: dict = {}


def sequence_name(index: int) -> str:
    """File/sequence name of sequence index (e.g. 'seq_00007')."""
    return f"seq_{index:05d}"


def _renderer(rig: Rig, seed: int) -> Renderer:
    key = (json.dumps(rig.as_dict(), sort_keys=True), seed)
    if key not in _renderers:
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_TEXTURE_KEY,)))
        _renderers.clear()
        _renderers[key] = Renderer(rig.camera, rig.scene(), rig.robot["radius"], rng)
    return _renderers[key]


def true_robot(rig: Rig, seed: int) -> dict:
    """The dataset's manufactured robot (TendonRobot keyword arguments): the declared one within tolerance."""
    return rig.true_robot(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_ROBOT_KEY,))))


def make_sequence(rig: Rig, index: int, seed: int, n_frames: int, degraded: bool = True, robot=None):
    """Simulate and render sequence ``index``; returns (arrays dict, attrs dict), deterministic in the seed.

    The physics uses the dataset's true robot (:func:`true_robot`) unless ``robot`` (a TendonRobot) is given.
    A sequence whose physics cannot be solved is redrawn with the next attempt number (counted in
    attrs["attempt"] and attrs["failures"]).
    """
    robot = rig.tendon_robot(true_robot(rig, seed)) if robot is None else robot
    failures = []
    for attempt in range(_MAX_ATTEMPTS):
        ss = np.random.SeedSequence(seed, spawn_key=(index, attempt))
        phys_ss, render_ss, degrade_ss = ss.spawn(3)
        try:
            phys = simulate_sequence(rig, n_frames, np.random.default_rng(phys_ss), robot)
        except SequenceFailed as e:
            failures.append(str(e))
            continue
        break
    else:
        raise RuntimeError(f"sequence {index}: physics failed in {_MAX_ATTEMPTS} attempts: {failures[-1]}")
    arrays = dict(phys.arrays)
    renderer = _renderer(rig, seed)
    rng = np.random.default_rng(render_ss)
    H, W = rig.camera.height, rig.camera.width
    rgb = np.empty((n_frames, H, W, 3), np.uint8)
    depth = np.empty((n_frames, H, W), np.float32)
    mask = np.empty((n_frames, H, W), bool)
    for k in range(n_frames):
        rgb[k], depth[k], mask[k] = renderer.render(arrays["centreline"][k], rng)
    arrays.update(rgb=rgb, depth=depth, mask=mask)
    if degraded:
        drng = np.random.default_rng(degrade_ss)
        rel, noisy = RelativeDepth(drng, H, W), NoisyMask(drng, H, W)
        arrays["depth_relative"] = np.stack([rel(d) for d in depth]).astype(np.float16)
        arrays["mask_noisy"] = np.stack([noisy(m) for m in mask])
    attrs = {"name": sequence_name(index), "index": int(index), "seed": int(seed), "attempt": attempt,
             "failures": failures, "generator_version": GENERATOR_VERSION, "n_frames": int(n_frames),
             **{k: int(v) for k, v in phys.stats.items()}}
    return arrays, attrs
