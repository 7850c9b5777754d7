"""Geometry shared by the renderers and the reconstruction: the rod's end geometry (its tip cap) and the
ray–capsule intersection that draws the rod as capsules and, in :mod:`shape.alignment`, predicts the depth of
its straight base.

Rays start at the camera's origin; points and lengths are metres in the camera frame C.
"""
from __future__ import annotations

import numpy as np

__all__ = ["TIP_CAPS", "DEFAULT_TIP_CAP", "as_tip_cap", "ray_sphere", "ray_capsule"]

#: the end geometries of the rod's free tip: a flat end face (a disc) or a hemispherical cap of the rod's radius
TIP_CAPS = ("flat", "round")
#: the tip cap of a rig that does not declare one (a recorded folder; a testbed HDF5 folder's is "round")
DEFAULT_TIP_CAP = "flat"

_INF = np.float64(np.inf)


def as_tip_cap(value, name: str = "tip_cap") -> str:
    """A tip cap name checked against TIP_CAPS -> the name; ValueError naming ``name`` otherwise."""
    if not isinstance(value, str) or value not in TIP_CAPS:
        raise ValueError(f"{name} must be 'flat' or 'round', got {value!r}")
    return value


def ray_sphere(d, C, r):
    """Nearest hit t (N,) m of unit rays d (N, 3) from the origin on spheres of radius r (m) centred at C
    ((3,) or (N, 3), m); inf where a ray misses."""
    oc = -np.broadcast_to(C, d.shape)
    b = np.einsum("ij,ij->i", d, oc)
    h = b * b - (np.einsum("ij,ij->i", oc, oc) - r * r)
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(h)
    return np.where((h >= 0) & (t > 0), t, _INF)


def ray_capsule(d, A, B, r, ends: bool = True):
    """Nearest hit t (N,) m of unit rays d (N, 3) from the origin on capsules of radius r (m) from A to B
    ((3,) or (N, 3), m): the cylinder between A and B and, with ``ends``, the spheres at both ends (without
    them, a finite open cylinder); inf where a ray misses. The point hit is t d; its z-depth t d_z."""
    A, B = np.broadcast_to(A, d.shape), np.broadcast_to(B, d.shape)
    ba = B - A
    oa = -A
    baba = np.einsum("ij,ij->i", ba, ba)
    bard = np.einsum("ij,ij->i", ba, d)
    baoa = np.einsum("ij,ij->i", ba, oa)
    rdoa = np.einsum("ij,ij->i", d, oa)
    oaoa = np.einsum("ij,ij->i", oa, oa)
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r * r * baba
    h = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_cyl = (-b - np.sqrt(h)) / a
        y = baoa + t_cyl * bard
    ok = (h >= 0) & (a > 1e-14) & (y > 0) & (y < baba) & (t_cyl > 0)
    t = np.where(ok, t_cyl, _INF)
    if ends:
        for centre in (A, B):
            t = np.minimum(t, ray_sphere(d, centre, r))
    return t
