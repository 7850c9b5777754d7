"""calibration.json of a recorded folder (and the rig a testbed meta.json declares): its JSON schema, then
its geometry and units.

Schema: the keys, their types, 3x3 matrices and 3-vectors, the enumerations (tip_cap, pwm_hold, depth_kind,
mask_label); an unknown key close to a known one is refused (a misspelt key must not silently switch a feature
off), any other unknown key is warned about and ignored. Geometry: K a pinhole with positive focal lengths and
its principal point in the image; R_CB orthonormal with det +1; the base in front of the camera; a plate
whose normal can be normalised and faces the robot, friction >= 0; pwm_max > 0; the robot (and true_robot)
valid TendonRobot arguments in metres; every number finite.
"""
from __future__ import annotations

import copy
import difflib
import math
import re
import warnings
from pathlib import Path

import numpy as np

from ..encodings import DEPTH_KINDS
from ..geometry import TIP_CAPS
from .problems import Problems, schema_errors

__all__ = ["CALIBRATION_SCHEMA", "MAX_LENGTH_M", "check_calibration", "check_principal_point", "calib_value"]

MAX_LENGTH_M = 10.0            # m: longer robots, camera offsets or plates farther away are a units error

_NUMBER = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3}
_MAT3 = {"type": "array", "items": _VEC3, "minItems": 3, "maxItems": 3}
_ROBOT = {"type": "object", "required": ["length", "radius", "youngs_modulus"],
          "properties": {"length": _NUMBER, "radius": _NUMBER, "youngs_modulus": _NUMBER, "poisson_ratio": _NUMBER,
                         "density": _NUMBER, "tendon_offset": _NUMBER, "n_tendons": {"type": "integer"},
                         "gravity": _VEC3},
          "additionalProperties": False}
#: JSON schema of calibration.json (structure and types; the geometry is checked in code)
CALIBRATION_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "calibration.json of a recorded softforce dataset",
    "type": "object",
    "required": ["K", "R_CB", "t_CB", "robot"],
    "properties": {
        "K": _MAT3, "R_CB": _MAT3, "t_CB": _VEC3, "robot": _ROBOT, "true_robot": _ROBOT,
        "plane": {"type": "object", "required": ["point", "normal", "friction"],
                  "properties": {"point": _VEC3, "normal": _VEC3, "friction": _NUMBER},
                  "additionalProperties": False},
        "pwm_max": {"type": ["number", "null"]},
        "tip_cap": {"enum": list(TIP_CAPS)},
        "pwm_hold": {"enum": ["linear", "previous", "current"]},
        "depth_kind": {"enum": list(DEPTH_KINDS)},
        "mask_label": {"oneOf": [{"type": "integer", "minimum": 0, "maximum": 65535},
                                 {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255},
                                  "minItems": 3, "maxItems": 3}]},
        "notes": {},
        # a simulated rig's record of how it was made (rig, seed, renderer, sizes): diagnostics, not read
        "second_source": {"type": "object"},
    },
}


def _walk_numbers(obj, path=""):
    if isinstance(obj, bool):
        return
    if isinstance(obj, (int, float)):
        yield path, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _walk_numbers(v, f"{path}.{k}" if path else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _walk_numbers(v, f"{path}[{i}]")


def _robot_problems(robot: dict, key: str) -> list[str]:
    from cosserat import TendonRobot
    out = []
    try:
        r = TendonRobot.from_dict(robot)
    except (TypeError, ValueError) as e:
        return [f"{key}: {e}"]
    if r.length > MAX_LENGTH_M:
        out.append(f"{key}.length is {r.length:g} m: lengths are metres (millimetres? divide by 1000)")
    if r.radius >= r.length:
        out.append(f"{key}.radius ({r.radius:g} m) is not smaller than its length ({r.length:g} m)")
    return out


def check_calibration(calib: dict, path: Path, problems: Problems) -> dict | None:
    """Schema and geometry of calibration.json -> a normalised copy (R_CB the nearest rotation, the plane
    normal of unit length), or None when its structure is unusable for checking the rest of the folder.

    Geometry problems are recorded in ``problems`` either way; ``calib`` itself is never changed."""
    errors = schema_errors(calib, CALIBRATION_SCHEMA)
    known = sorted(CALIBRATION_SCHEMA["properties"])
    extra = [k for k in calib if k not in CALIBRATION_SCHEMA["properties"]]
    for k in extra:             # a misspelt key must not silently switch a feature off
        close = [c for c in known if c.lower() == str(k).lower()] or \
            difflib.get_close_matches(str(k), known, n=1, cutoff=0.7)
        if close:
            errors.append(f"top level: unknown key {k!r}: did you mean {close[0]!r}? "
                          f"(known keys: {', '.join(known)})")
    for e in errors:
        problems.add(path, e)
    if errors:
        return None
    calib = copy.deepcopy(calib)
    others = list(extra)                  # none of them close to a known key (else refused above)
    if others:
        warnings.warn(f"{path}: keys {others} are not part of the recorded-dataset layout and are ignored",
                      stacklevel=4)
    bad = [p for p, v in _walk_numbers({k: v for k, v in calib.items() if k != "notes"}) if not math.isfinite(v)]
    for p in bad:
        problems.add(path, f"{p}: must be a finite number, got {calib_value(calib, p)}")
    if bad:
        return None
    K = np.asarray(calib["K"], float)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        problems.add(path, f"K: focal lengths must be positive pixels, got fx = {K[0, 0]:g}, fy = {K[1, 1]:g}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-9) or abs(K[1, 0]) > 1e-9:
        problems.add(path, f"K: must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    R = np.asarray(calib["R_CB"], float)
    dev = float(np.max(np.abs(R @ R.T - np.eye(3))))
    det = float(np.linalg.det(R))
    if dev > 1e-3:
        problems.add(path, f"R_CB: not a rotation matrix (max |R R^T - I| = {dev:.3g}, det = {det:.4g})")
    elif det < 0:
        problems.add(path, f"R_CB: det = {det:.4g}: a reflection, not a rotation (det must be +1)")
    else:
        U, _, Vt = np.linalg.svd(R)                     # the nearest rotation: removes JSON rounding
        calib["R_CB"] = (U @ Vt).tolist()
    t = np.asarray(calib["t_CB"], float)
    if t[2] <= 0:
        problems.add(path, f"t_CB: the base (t_CB = {t.tolist()} m in the camera frame) must lie in front of the "
                           "camera (z > 0)")
    if np.linalg.norm(t) > MAX_LENGTH_M:
        problems.add(path, f"t_CB: {np.linalg.norm(t):.4g} m from the camera: lengths are metres "
                           "(millimetres? divide by 1000)")
    for key in ("robot", "true_robot"):
        if key in calib:
            for e in _robot_problems(calib[key], key):
                problems.add(path, e)
    if "true_robot" in calib and int(calib["true_robot"].get("n_tendons", 4)) != int(calib["robot"].get(
            "n_tendons", 4)):
        problems.add(path, "true_robot.n_tendons differs from robot.n_tendons (the same rig has the same tendons)")
    if "plane" in calib:
        pl = calib["plane"]
        p, n = np.asarray(pl["point"], float), np.asarray(pl["normal"], float)
        nn = float(np.linalg.norm(n))
        if nn < 1e-9:
            problems.add(path, f"plane.normal: {n.tolist()} cannot be normalised (zero vector)")
        else:
            n = n / nn
            pl["normal"] = n.tolist()
            if float(n @ -p) <= 0:
                problems.add(path, f"plane.normal {n.round(4).tolist()} points away from the robot: the base lies "
                                   "behind the plate (the normal points from the plate towards the robot; flip it?)")
        if np.linalg.norm(p) > MAX_LENGTH_M:
            problems.add(path, f"plane.point is {np.linalg.norm(p):.4g} m from the base: lengths are metres")
        if pl["friction"] < 0:
            problems.add(path, f"plane.friction must be a Coulomb coefficient >= 0, got {pl['friction']!r}")
    pwm_max = calib.get("pwm_max")
    if pwm_max is not None and pwm_max <= 0:
        problems.add(path, f"pwm_max must be > 0 (the PWM full scale), got {pwm_max!r}")
    return calib


def calib_value(calib, dotted: str):
    """The value at a dotted path such as 'plane.normal[2]' of a calibration dict."""
    obj = calib
    for part in re.findall(r"[^.\[\]]+", dotted):
        obj = obj[int(part)] if isinstance(obj, list) else obj[part]
    return obj


def check_principal_point(calib: dict, width: int, height: int, path: Path, problems: Problems) -> None:
    """Adds a problem when K's principal point lies outside images of width x height pixels."""
    K = np.asarray(calib["K"], float)
    cx, cy = K[0, 2], K[1, 2]
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        problems.add(path, f"K: principal point ({cx:g}, {cy:g}) px lies outside the {width}x{height} images "
                           "(intrinsics of another resolution?)")
