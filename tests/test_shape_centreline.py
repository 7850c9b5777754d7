"""Centreline reconstruction on analytic ray-cast tubes (tests/_shape_render.py) with known ground truth."""

import os
import sys

import numpy as np
import pytest
from scipy.interpolate import interp1d
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.dirname(__file__))
import _shape_render as R  # noqa: E402

import shape  # noqa: E402

SMALL = dict(f=330.0, width=320, height=240)


def curve_errors(points, truth):
    """Mean distance of points to the dense truth curve and the two end errors (m)."""
    f = interp1d(np.linspace(0, 1, len(truth)), truth, axis=0)
    dense = f(np.linspace(0, 1, 4000))
    d, _ = cKDTree(dense).query(points)
    return d.mean(), np.linalg.norm(points[0] - truth[0]), np.linalg.norm(points[-1] - truth[-1])


@pytest.fixture(scope="module")
def scenes():
    return {
        "straight": R.scene(curvature=0.0, **SMALL),
        "arc": R.scene(curvature=8.0, **SMALL),
        "arc3d": R.scene(curvature=9.0, azimuth=0.6, out_of_plane=0.01, **SMALL),
        "round": R.scene(curvature=6.0, cap="round", **SMALL),
    }


@pytest.mark.parametrize("name", ["straight", "arc", "arc3d"])
def test_accuracy_on_rendered_tubes(scenes, name):
    sc = scenes[name]
    pts = shape.reconstruct_centreline(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], rod_radius=0.01, n_points=50)
    assert pts.shape == (50, 3)
    mean, base, tip = curve_errors(pts, sc["truth_C"])
    assert mean < 1e-3
    assert base < 3e-3 and tip < 3e-3


def test_points_are_ordered_and_uniform_in_arc_length(scenes):
    sc = scenes["arc"]
    pts = shape.reconstruct_centreline(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], n_points=30)
    assert np.linalg.norm(pts[0] - sc["truth_C"][0]) < np.linalg.norm(pts[-1] - sc["truth_C"][0])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert seg.std() / seg.mean() < 0.02
    assert abs(seg.sum() - 0.15) < 0.006


def test_base_uv_far_end_reverses_order(scenes):
    sc = scenes["arc"]
    tip_uv = shape.project(sc["truth_C"][-1:], sc["K"])[0]
    pts = shape.reconstruct_centreline(sc["mask"], sc["depth"], sc["K"], tip_uv, n_points=20)
    assert np.linalg.norm(pts[0] - sc["truth_C"][-1]) < 5e-3


def test_radius_correction_moves_points_onto_the_axis(scenes):
    sc = scenes["straight"]
    with_r = shape.reconstruct_centreline(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], rod_radius=0.01)
    without = shape.reconstruct_centreline(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], rod_radius=0.0)
    m_with = curve_errors(with_r, sc["truth_C"])[0]
    m_without = curve_errors(without, sc["truth_C"])[0]
    assert m_without > 7e-3            # the visible surface is one radius in front of the axis
    assert m_with < 1e-3


def test_round_cap_option_finds_the_tip_centre(scenes):
    sc = scenes["round"]
    rnd = shape.reconstruct(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], tip_cap="round")
    flat = shape.reconstruct(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], tip_cap="flat")
    tip_round = np.linalg.norm(rnd.points[-1] - sc["truth_C"][-1])
    tip_flat = np.linalg.norm(flat.points[-1] - sc["truth_C"][-1])
    assert tip_round < 3e-3 < tip_flat


def test_camera_to_base_round_trip(scenes):
    sc = scenes["arc3d"]
    rec = shape.reconstruct(sc["mask"], sc["depth"], sc["K"], sc["base_uv"])
    pB = rec.to_base(sc["R"], sc["t"])
    assert np.allclose(shape.base_to_camera(pB, sc["R"], sc["t"]), rec.points)
    assert np.linalg.norm(pB[0]) < 3e-3                  # the base is the origin of B
    assert np.allclose(shape.base_pixel(sc["K"], sc["R"], sc["t"]), sc["base_uv"])


def test_tip_leaving_the_image_is_reported(scenes):
    sc = scenes["arc"]
    H = sc["mask"].shape[0]
    tip_v = int(shape.project(sc["truth_C"][-1:], sc["K"])[0, 1])
    cut = tip_v + (H - tip_v) // 2                           # the rod hangs upwards in the image
    top = int(shape.project(sc["truth_C"][[0, 20]], sc["K"])[1, 1])   # a row about a third of the way up
    mask, depth = sc["mask"][top - 40:].copy(), sc["depth"][top - 40:].copy()
    assert cut > 0
    K = sc["K"].copy()
    K[1, 2] -= top - 40
    rec = shape.reconstruct(mask[::-1][::-1], depth, K, sc["base_uv"] - (0, top - 40), rod_length=0.15)
    assert rec.tip_occluded and rec.partial
    uv_truth = shape.project(sc["truth_C"], sc["K"])
    seen = uv_truth[:, 1] >= top - 40 + 0.5                    # rows kept by the crop
    expected = np.argmin(seen) / (len(seen) - 1)                # the arc is uniform in arc length
    assert abs(rec.visible_fraction - expected) < 0.05
    truth = sc["truth_C"]
    d, _ = cKDTree(interp1d(np.linspace(0, 1, len(truth)), truth, axis=0)(np.linspace(0, 1, 3000))).query(rec.points)
    assert d.mean() < 1.5e-3                               # what is visible is still right


def test_occluder_at_the_tip_is_reported(scenes):
    sc = scenes["arc"]
    tip_uv = shape.project(sc["truth_C"][-12:-11], sc["K"])[0]
    occ = np.zeros_like(sc["mask"])
    occ[:, int(tip_uv[0]):] = True                         # the tip bends towards +u
    mask = sc["mask"] & ~occ
    full = shape.reconstruct(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], rod_length=0.15)
    part = shape.reconstruct(mask, sc["depth"], sc["K"], sc["base_uv"], rod_length=0.15, occluder=occ)
    assert not full.tip_occluded and full.visible_fraction > 0.95
    assert part.tip_occluded and part.length < full.length - 0.01


def test_noisy_depth_still_within_tolerance(scenes):
    sc = scenes["arc"]
    rng = np.random.default_rng(1)
    depth = sc["depth"] + rng.normal(0, 1e-3, sc["depth"].shape).astype(np.float32)
    pts = shape.reconstruct_centreline(sc["mask"], depth, sc["K"], sc["base_uv"])
    assert curve_errors(pts, sc["truth_C"])[0] < 1.5e-3


@pytest.mark.parametrize("case, match", [
    ("empty", "mask is empty"),
    ("border", "border only"),
    ("nan", "no finite"),
    ("K", "3x3"),
    ("mismatch", "does not match"),
    ("n_points", "n_points"),
    ("radius", "rod_radius"),
    ("mask_ndim", "2-D"),
])
def test_bad_input_raises_clear_errors(scenes, case, match):
    sc = scenes["straight"]
    mask, depth, K, n, r = sc["mask"], sc["depth"], sc["K"], 50, 0.01
    if case == "empty":
        mask = np.zeros_like(mask)
    elif case == "border":
        mask = np.zeros_like(mask)
        mask[0, :] = True
        mask[:, -1] = True
    elif case == "nan":
        depth = np.full_like(depth, np.nan)
    elif case == "K":
        K = np.eye(2)
    elif case == "mismatch":
        depth = depth[:-1]
    elif case == "n_points":
        n = 1
    elif case == "radius":
        r = -0.01
    elif case == "mask_ndim":
        mask = mask[..., None]
    with pytest.raises(ValueError, match=match):
        shape.reconstruct_centreline(mask, depth, K, sc["base_uv"], rod_radius=r, n_points=n)


def test_tip_pressing_on_a_plate_is_put_on_the_plane():
    K, Rm, t = R.side_camera(**SMALL)
    truth_B = R.arc_B(0.15, 6.0, 0.3)
    tan = truth_B[-1] - truth_B[-2]
    n_B = -tan / np.linalg.norm(tan) + np.array([0.0, -0.4, -0.3])      # facing the rod and the camera
    n_B /= np.linalg.norm(n_B)
    p_C, n_C = shape.plane_to_camera(truth_B[-1], n_B, Rm, t)            # the tip centre lies on the plane
    truth_C = R.to_C(truth_B, Rm, t)
    plate = dict(point=p_C, normal=n_C, u_axis=Rm @ np.cross(n_B, [0.0, 1.0, 0.0]), half=(0.05, 0.05))
    img = R.render_tube(truth_C, 0.01, K, SMALL["width"], SMALL["height"], plate=plate, background_depth=0.8,
                        cap="round")
    base_uv = shape.base_pixel(K, Rm, t)
    free = shape.reconstruct(img["mask"], img["depth"], K, base_uv, tip_cap="round")
    touch = shape.reconstruct(img["mask"], img["depth"], K, base_uv, tip_cap="round", plane=(p_C, n_C))
    assert touch.tip_on_plane and not free.tip_on_plane
    err_free = np.linalg.norm(free.points[-1] - truth_C[-1])
    err_touch = np.linalg.norm(touch.points[-1] - truth_C[-1])
    assert err_touch < 2e-3 and err_touch < err_free
    assert curve_errors(touch.points, truth_C)[0] < 1e-3


def test_valid_flags_and_full_view(scenes):
    sc = scenes["arc"]
    rec = shape.reconstruct(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], rod_length=0.15)
    assert rec.valid.all() and not rec.partial
    assert 0.95 < rec.visible_fraction <= 1.0
    assert rec.depth_rms < 1e-3
    assert np.allclose(shape.project(rec.points, sc["K"]), rec.uv, atol=0.05)


@pytest.mark.parametrize("azimuth, curvature", [(-1.2, 8.0), (-1.4, 10.0), (-1.57, 8.0)])
def test_a_flat_end_face_turned_to_the_camera_places_the_tip(azimuth, curvature):
    # the rod bends towards the camera: its end face is seen nearly head-on (|cos| 0.8-0.97), the silhouette's
    # skeleton runs through the disc (the cap model alone missed the tip by 4-7 mm here) and the face's outline
    # and its own depth place the centre
    sc = R.scene(curvature=curvature, azimuth=azimuth)
    truth = sc["truth_C"]
    rec = shape.reconstruct(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], rod_radius=0.01, n_points=50,
                            rod_length=0.15)
    t = (truth[-1] - truth[-2]) / np.linalg.norm(truth[-1] - truth[-2])
    assert rec.end_face is not None
    assert abs(rec.end_face.cos_view - abs(t @ truth[-1]) / np.linalg.norm(truth[-1])) < 0.1
    assert rec.valid[-1] and np.linalg.norm(rec.points[-1] - truth[-1]) < 1.5e-3


def test_an_end_face_turned_away_leaves_the_tip_unmeasured():
    # pointing away, the face's far rim is the outline but the tube hides its centre: the depth there would be an
    # extrapolation along the curve (9-29 mm off on such tubes), so the tip point is not reported as supported
    sc = R.scene(curvature=10.0, azimuth=1.57)
    rec = shape.reconstruct(sc["mask"], sc["depth"], sc["K"], sc["base_uv"], rod_radius=0.01, n_points=50,
                            rod_length=0.15)
    assert rec.end_face is not None and not rec.valid[-1]
    uv_true = shape.project(sc["truth_C"][-1:], sc["K"])[0]
    assert np.linalg.norm(rec.uv[-1] - uv_true) < 2.0         # where it is in the image is still read (face: 20 px)
