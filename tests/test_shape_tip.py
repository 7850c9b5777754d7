"""The flat end face's outline fit (shape.tip.fit_end_face) on exact synthetic outlines."""

import numpy as np
import pytest

from shape import tip


def outline(centre, axis_angle, a, b, n_rim=80, tube=30.0):
    """Edge points (M, 2) px of an ellipse's far half (semi-axes b along the axis, a across) and the two straight
    tube sides behind it, at 0.5 px spacing."""
    d = np.array([np.cos(axis_angle), np.sin(axis_angle)])
    n = np.array([-d[1], d[0]])
    t = np.linspace(-np.pi / 2, np.pi / 2, n_rim)
    rim = np.outer(b * np.cos(t), d) + np.outer(a * np.sin(t), n)
    s = np.arange(0.5, tube, 0.5)
    sides = np.concatenate([np.outer(-s, d) + k * a * n for k in (-1.0, 1.0)])
    return np.asarray(centre, float) + np.concatenate([rim, sides])


@pytest.mark.parametrize("cos_view", [0.25, 0.5, 0.75, 0.95])
def test_the_fit_recovers_centre_and_tilt_of_an_exact_outline(cos_view):
    a = 15.0
    P = outline((120.0, 80.0), 0.7, a, cos_view * a)
    P = P[np.hypot(P[:, 0] - 118.0, P[:, 1] - 83.0) <= 2.0 * a]        # the window reconstruct passes
    face = tip.fit_end_face(P, (118.0, 83.0), (np.cos(0.9), np.sin(0.9)), 1.05 * a)
    assert face is not None
    assert np.linalg.norm(face.centre - (120.0, 80.0)) < 0.05
    assert abs(face.cos_view - cos_view) < 0.01
    assert abs(face.major - a) < 0.05
    assert face.axis @ (np.cos(0.7), np.sin(0.7)) > 0.999


def test_a_face_seen_nearly_edge_on_is_placed_within_its_visible_depth():
    a, b = 15.0, 1.5                          # |cos| 0.1: the rim's tilt is a pixel step, the centre known to ~b
    P = outline((120.0, 80.0), 0.7, a, b)
    for c0 in ((118.0, 83.0), (122.0, 81.0), (119.0, 80.5)):
        Q = P[np.hypot(P[:, 0] - c0[0], P[:, 1] - c0[1]) <= 2.0 * a]
        face = tip.fit_end_face(Q, c0, (np.cos(0.9), np.sin(0.9)), 1.05 * a)
        assert face is not None and np.linalg.norm(face.centre - (120.0, 80.0)) < b
        assert face.cos_view < 0.15


def test_a_head_on_face_is_found_from_a_tangent_ninety_degrees_off():
    a = 18.0
    P = outline((60.0, 60.0), -0.3, a, 0.97 * a)
    face = tip.fit_end_face(P, (63.0, 55.0), (np.cos(-0.3 + np.pi / 2), np.sin(-0.3 + np.pi / 2)), a)
    assert face is not None and np.linalg.norm(face.centre - (60.0, 60.0)) < 0.05


def test_no_outline_no_face():
    rng = np.random.default_rng(0)
    scattered = rng.uniform(0.0, 60.0, (200, 2))
    assert tip.fit_end_face(scattered, (30.0, 30.0), (1.0, 0.0), 15.0) is None
    small = outline((20.0, 20.0), 0.0, 0.5 * tip.FACE_MIN_PX, 2.0)
    assert tip.fit_end_face(small, (20.0, 20.0), (1.0, 0.0), 0.5 * tip.FACE_MIN_PX) is None


def test_outline_distance_derivatives_match_finite_differences():
    rng = np.random.default_rng(1)
    P = rng.uniform(0.0, 40.0, (400, 2))
    p = np.array([[20.0, 21.0, 0.4, 6.0, 11.0], [18.0, 17.0, -2.0, 10.0, 10.5]])
    r, J = tip.outline_distance(P, p, jacobian=True)
    h = 1e-6
    Jn = np.stack([(tip.outline_distance(P, p + h * np.eye(5)[j]) - r) / h for j in range(5)], axis=-1)
    assert np.abs(J - Jn).max() < 1e-3
    inside_ellipse = tip.EndFace(p[0, :2], np.array([np.cos(0.4), np.sin(0.4)]), 6.0, 11.0, 0.0).inside(P)
    assert np.all(r[0][inside_ellipse] < 0)                # inside the ellipse is inside the outline
