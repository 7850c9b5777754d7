"""The robustness study's perturbations, in one table: what the estimators are *told* about the rig, or what
they are fed at test time — never the data's truth.

Each :class:`Perturbation` has a name, a unit, its magnitudes (default and ``--quick``), the families of
methods it applies to and one function applying it:

* ``kind="declared"``: ``apply(meta, m) -> meta'`` changes the rig declaration that
  :meth:`softforce.rig.Rig.from_meta` and the depth alignment read (camera K and R_CB, robot modulus and
  tendon offset, tip cap, the actuation datasheet's gain). The whole pipeline runs on it: calibration on the
  training split included, so a wrong modulus or gain may be absorbed there (docs/studies.md). Networks never
  read the declaration (only through the depth alignment, and they are not retrained per cell), so these rows
  are physics only.
* ``kind="input"``: ``apply(array, m, key, rng) -> array'`` changes what every method is fed on the **test**
  split only (methods calibrated and trained on the unchanged training split): depth noise is added to the
  metric depth the views deliver (after alignment), an image shift moves every image array of a test
  sequence (RGB, masks, depths) by m pixels along the image's u axis, as if the camera had moved after
  calibration.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Perturbation", "PERTURBATIONS", "perturbation", "apply_declared", "IMAGE_KEYS", "BASELINE"]

BASELINE = "baseline"
#: the raw image arrays an image shift moves
IMAGE_KEYS = ("rgb", "mask", "mask_noisy", "depth", "depth_relative")


@dataclass(frozen=True)
class Perturbation:
    """One perturbation: name, unit, magnitudes (default, quick), kind ("declared" | "input"), families it
    applies to, and ``apply`` (see the module docstring); ``label`` and ``what`` describe it in words."""

    name: str
    unit: str
    magnitudes: tuple
    quick: tuple
    kind: str
    families: tuple
    apply: Callable
    label: str
    what: str

    def magnitudes_for(self, quick: bool) -> tuple:
        """The magnitudes of a default (quick=False) or quick study."""
        return self.quick if quick else self.magnitudes


def _camera(meta: dict) -> dict:
    out = copy.deepcopy(meta)
    cam = out["camera"]
    for k in ("K", "R_CB", "t_CB"):
        cam[k] = np.array(cam[k], dtype=float)
    return out


def _principal_point(meta: dict, m: float) -> dict:
    """Declared principal point (cx, cy) shifted by m px along both image axes."""
    out = _camera(meta)
    out["camera"]["K"][0, 2] += m
    out["camera"]["K"][1, 2] += m
    return out


def _focal(meta: dict, m: float) -> dict:
    """Declared focal lengths (fx, fy) scaled by 1 + m/100."""
    out = _camera(meta)
    out["camera"]["K"][0, 0] *= 1 + m / 100
    out["camera"]["K"][1, 1] *= 1 + m / 100
    return out


def rotation_x(angle: float) -> np.ndarray:
    """Rotation matrix (3,3) by ``angle`` rad about the camera's x axis (a tilt of the line of sight)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation(meta: dict, m: float) -> dict:
    """Declared camera orientation tilted by m degrees about its own x axis (camera centre unchanged)."""
    out = _camera(meta)
    dR = rotation_x(np.deg2rad(m))
    cam = out["camera"]
    cam["R_CB"] = dR @ cam["R_CB"]
    cam["t_CB"] = dR @ cam["t_CB"].reshape(3)
    return out


def _robot(meta: dict, key: str, value) -> dict:
    out = copy.deepcopy(meta)
    out["robot"] = dict(out["robot"], **{key: value})
    return out


def _modulus(meta: dict, m: float) -> dict:
    """Declared Young's modulus scaled by 1 + m/100."""
    return _robot(meta, "youngs_modulus", float(meta["robot"]["youngs_modulus"]) * (1 + m / 100))


def _tendon_offset(meta: dict, m: float) -> dict:
    """Declared tendon offset changed by m millimetres."""
    return _robot(meta, "tendon_offset", float(meta["robot"]["tendon_offset"]) + m * 1e-3)


def _tip_cap(meta: dict, m) -> dict:
    """The other tip cap declared ("flat" <-> "round"); m is ignored (one magnitude: "swapped")."""
    out = copy.deepcopy(meta)
    out["tip_cap"] = "flat" if meta.get("tip_cap", "flat") == "round" else "round"
    return out


def _pwm_gain(meta: dict, m: float) -> dict:
    """Declared actuation datasheet gain (tension at full PWM) scaled by 1 + m/100.

    A dataset without an actuation datasheet has its initial gain scanned, not declared: ValueError.
    """
    act = meta.get("actuation") or {}
    if "tension_max" not in act:
        raise ValueError("pwm_gain: the dataset declares no actuation datasheet (meta['actuation']['tension_max'])")
    out = copy.deepcopy(meta)
    out["actuation"] = dict(act, tension_max=float(act["tension_max"]) * (1 + m / 100))
    return out


def _depth_noise(depth: np.ndarray, m: float, key: str, rng: np.random.Generator) -> np.ndarray:
    """Metric depth (T,H,W) m with iid Gaussian noise of σ = m millimetres added to every pixel."""
    if key != "depth":
        return depth
    return (np.asarray(depth, np.float32) + rng.normal(0.0, m * 1e-3, np.shape(depth))).astype(np.float32)


def shift_images(a: np.ndarray, m: float) -> np.ndarray:
    """Frames (T,H,W[,C]) shifted by m pixels along u (columns; bilinear, edges repeated); bool stays bool."""
    from scipy.ndimage import shift
    a = np.asarray(a)
    vec = (0.0, 0.0, float(m)) + (0.0,) * (a.ndim - 3)
    out = shift(a.astype(np.float32), vec, order=1, mode="nearest")
    if a.dtype == bool:
        return out > 0.5
    if np.issubdtype(a.dtype, np.integer):
        return np.clip(np.rint(out), np.iinfo(a.dtype).min, np.iinfo(a.dtype).max).astype(a.dtype)
    return out.astype(a.dtype)


def _image_shift(a: np.ndarray, m: float, key: str, rng) -> np.ndarray:
    """Any image array (IMAGE_KEYS) of a test sequence shifted by m px along u; other arrays unchanged."""
    return shift_images(a, m) if key in IMAGE_KEYS else a


_P = Perturbation
PHYSICS, ALL = ("physics",), ("physics", "learned")
#: the perturbation table: every robustness cell is (one row, one magnitude), plus the unperturbed baseline
PERTURBATIONS = (
    _P("principal_point", "px", (-1.0, -0.5, 0.5, 1.0), (-1.0, 1.0), "declared", PHYSICS, _principal_point,
       "principal point", "declared (cx, cy) both shifted by m px"),
    _P("focal_length", "%", (-2.0, -1.0, 1.0, 2.0), (-2.0, 2.0), "declared", PHYSICS, _focal,
       "focal length", "declared fx, fy scaled by 1 + m/100"),
    _P("camera_rotation", "deg", (-0.5, 0.5), (0.5,), "declared", PHYSICS, _rotation,
       "camera rotation", "declared R_CB tilted by m degrees about the camera x axis"),
    _P("youngs_modulus", "%", (-10.0, -5.0, 5.0, 10.0), (-10.0, 10.0), "declared", PHYSICS, _modulus,
       "Young's modulus", "declared E scaled by 1 + m/100 (the calibration's prior and start)"),
    _P("tendon_offset", "mm", (-0.5, -0.25, 0.25, 0.5), (-0.5, 0.5), "declared", PHYSICS, _tendon_offset,
       "tendon offset", "declared tendon offset changed by m mm (kept fixed by the calibration)"),
    _P("tip_cap", "", ("swapped",), ("swapped",), "declared", PHYSICS, _tip_cap,
       "tip cap", "the wrong tip shape declared (flat <-> round)"),
    _P("pwm_gain", "%", (-10.0, 10.0), (10.0,), "declared", PHYSICS, _pwm_gain,
       "PWM gain", "actuation datasheet gain (tension_max) scaled by 1 + m/100 (the calibration's start)"),
    _P("depth_noise", "mm", (0.5, 1.0), (1.0,), "input", ALL, _depth_noise,
       "depth noise", "iid Gaussian noise of σ = m mm added to the test split's metric depth (after alignment)"),
    _P("image_shift", "px", (0.5, 1.0), (1.0,), "input", ALL, _image_shift,
       "image shift", "every test image (RGB, masks, depth) shifted by m px along u: the camera moved"),
)


def perturbation(name: str) -> Perturbation:
    """The Perturbation called ``name``; ValueError lists the known names."""
    for p in PERTURBATIONS:
        if p.name == name:
            return p
    raise ValueError(f"unknown perturbation {name!r}; known: {', '.join(p.name for p in PERTURBATIONS)}")


def apply_declared(meta: dict, name: str, magnitude) -> dict:
    """A copy of the dataset meta with the declared-rig perturbation ``name`` at ``magnitude`` applied
    (baseline and input perturbations: an unchanged copy)."""
    if name == BASELINE:
        return copy.deepcopy(meta)
    p = perturbation(name)
    if p.kind != "declared":
        return copy.deepcopy(meta)
    return p.apply(meta, magnitude)
