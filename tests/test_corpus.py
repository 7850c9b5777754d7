"""The bad-input corpus of library calls: each case either raises a ValueError (or TypeError) whose message
names the argument, or gives a right result. Never a silent wrong answer, a numpy/OpenCV/torch message
without the field's name, or a resource failure. (Dataset folders, checkpoints and command lines have their
own corpora: test_fuzz_recorded.py, test_fuzz_testbed_files.py, test_fuzz_checkpoints.py,
test_fuzz_compare_cli.py.)
"""
import os
import sys
import warnings

import cv2
import numpy as np
import pytest

import cosserat
import learned
import shape
from cosserat import PWMTensionMap, TendonRobot, pcc, prbm
from shape import calibration as cal

sys.path.insert(0, os.path.dirname(__file__))
import _shape_render as R  # noqa: E402

ROBOT = TendonRobot()
TAU = [1.0, 0.0, 0.0, 0.0]
TRUTH = cosserat.solve_forward(ROBOT, TAU, tip_force=(0.05, 0.0, 0.0))
PTS = TRUTH.at(np.linspace(0, ROBOT.length, 30))
K = np.array([[300.0, 0, 15], [0, 300.0, 20], [0, 0, 1]])
ROD_MASK = np.zeros((40, 30), bool)
ROD_MASK[4:36, 13:18] = True
ROD_DEPTH = np.where(ROD_MASK, 0.5, np.nan)
RGB = np.full((40, 30, 3), 90, np.uint8)
RGB[4:36, 13:18] = (230, 120, 40)
BOARD = cal.charuco_board((5, 4), 0.03, 0.022)
ESTIMATORS = {"cosserat": cosserat.estimate_tip_force, "pcc": pcc.estimate_tip_force,
              "prbm": prbm.estimate_tip_force}
FORWARD = {"cosserat": cosserat.solve_forward, "pcc": pcc.solve_forward, "prbm": prbm.solve_forward}


def _ring_mask():
    yy, xx = np.mgrid[:120, :120]
    r = np.hypot(xx - 60, yy - 60)
    return (r > 30) & (r < 40)


def _square_mask():
    m = np.zeros((60, 60), bool)
    m[10:50, 10:50] = True
    return m


# (id, call, exception, regex the message must match: the argument's name and the reason)
ERRORS = [
    # --- cosserat: the robot
    ("robot tendon outside the rod", lambda: TendonRobot(tendon_offset=0.02, radius=0.01), ValueError,
     r"tendon_offset \(0.02 m\) must be smaller than radius"),
    ("robot length None", lambda: TendonRobot(length=None), ValueError, r"length must be a number"),
    ("robot length list", lambda: TendonRobot(length=[0.15]), ValueError, r"length must be a number"),
    ("robot length string", lambda: TendonRobot(length="0.15"), ValueError, r"length must be a number"),
    ("robot gravity string", lambda: TendonRobot(gravity="abc"), ValueError, r"gravity must be 3 finite numbers"),
    ("robot density complex", lambda: TendonRobot(density=1100 + 1j), ValueError, r"density must be a number"),
    ("robot poisson None", lambda: TendonRobot(poisson_ratio=None), ValueError, r"poisson_ratio must be a number"),
    # --- cosserat: the estimators and forward solvers
    *[(f"{m} tip_observed 'no'", lambda m=m: ESTIMATORS[m](ROBOT, TAU, PTS, tip_observed="no"), ValueError,
       r"tip_observed must be True or False") for m in ESTIMATORS],
    *[(f"{m} complex points", lambda m=m: ESTIMATORS[m](ROBOT, TAU, PTS + 1e-3j), ValueError,
       r"points must be real") for m in ESTIMATORS],
    *[(f"{m} string points", lambda m=m: ESTIMATORS[m](ROBOT, TAU, "points"), ValueError,
       r"points must be numeric") for m in ESTIMATORS],
    *[(f"{m} forward warm_start 'x'", lambda m=m: FORWARD[m](ROBOT, TAU, warm_start="x"), ValueError,
       r"warm_start") for m in FORWARD],
    ("complex tensions", lambda: cosserat.solve_forward(ROBOT, np.array(TAU) + 0j), ValueError,
     r"tensions must be real"),
    ("tip_force string", lambda: cosserat.solve_forward(ROBOT, TAU, tip_force="abc"), ValueError,
     r"tip_force must be numeric"),
    ("lag map on empty PWM", lambda: PWMTensionMap(np.zeros(4), np.ones(4), np.full(4, 10.0), time_constant=0.1)
     .tensions(np.zeros((0, 4)), time=np.zeros(0)), ValueError, r"pwm is empty"),
    # --- shape: segmentation
    ("segment 0x0 image", lambda: shape.segment(np.zeros((0, 0, 3), np.uint8)), ValueError, r"rgb is empty"),
    ("segment min_area -1", lambda: shape.segment(RGB, min_area=-1), ValueError, r"min_area must be >= 0"),
    ("segment open_px -3", lambda: shape.segment(RGB, open_px=-3), ValueError, r"open_px must be >= 0"),
    ("segment open_px 1e6", lambda: shape.segment(RGB, open_px=1e6), ValueError, r"open_px must be <= 40"),
    ("segment open_px 2.5", lambda: shape.segment(RGB, open_px=2.5), ValueError, r"open_px must be an integer"),
    ("segment colour NaN", lambda: shape.segment(RGB, color=(np.nan, 0, 0)), ValueError, r"color must be finite"),
    ("segment colour 300", lambda: shape.segment(RGB, color=(300, 0, 0)), ValueError, r"color must be an RGB triple"),
    ("segment colour of 2", lambda: shape.segment(RGB, color=(10, 20)), ValueError, r"color must have shape \(3,\)"),
    ("segment float 0..255", lambda: shape.segment(RGB.astype(float)), ValueError,
     r"rgb: float image values must lie in 0..1, got 40..230 \(0..255 floats\?"),
    ("segment float NaN", lambda: shape.segment(np.full((40, 30, 3), np.nan)), ValueError, r"rgb has non-finite"),
    ("segment uint16", lambda: shape.segment(RGB.astype(np.uint16) * 256), ValueError,
     r"rgb: integer image values must lie in 0..255"),
    # --- shape: reconstruction
    ("reconstruct ring mask", lambda: shape.reconstruct_centreline(_ring_mask(), np.full((120, 120), 0.5), K,
                                                                   (60, 100)), ValueError, r"mask encloses .* ring"),
    ("reconstruct filled square", lambda: shape.reconstruct_centreline(_square_mask(), np.full((60, 60), 0.5), K,
                                                                       (30, 55)), ValueError,
     r"mask does not look like a rod"),
    ("reconstruct K identity", lambda: shape.reconstruct_centreline(ROD_MASK, ROD_DEPTH, np.eye(3), (15, 35)),
     ValueError, r"K: a focal length of 1 px .* field of view"),
    ("reconstruct focal 1e12", lambda: shape.reconstruct_centreline(
        ROD_MASK, ROD_DEPTH, np.diag([1e12, 1e12, 1.0]), (15, 35)), ValueError, r"K: a focal length of 1e\+12 px"),
    ("reconstruct string K", lambda: shape.reconstruct_centreline(ROD_MASK, ROD_DEPTH, "K", (15, 35)), ValueError,
     r"K must be numeric"),
    ("reconstruct string base pixel", lambda: shape.reconstruct_centreline(ROD_MASK, ROD_DEPTH, K, "ab"),
     ValueError, r"base_uv must be numeric"),
    ("reconstruct base pixel None", lambda: shape.reconstruct_centreline(ROD_MASK, ROD_DEPTH, K, None),
     ValueError, r"base_uv must be numeric"),
    # --- shape: camera
    ("backproject z NaN", lambda: shape.backproject([[1.0, 2.0]], [np.nan], K), ValueError,
     r"z must be finite z-depths > 0 m \(in front of the camera\): z\[0\] = nan"),
    ("backproject z < 0", lambda: shape.backproject([[1.0, 2.0], [3, 4]], [0.5, -0.2], K), ValueError,
     r"z\[1\] = -0.2"),
    ("backproject shape mismatch", lambda: shape.backproject(np.zeros((3, 2)), [0.5, 0.5], K), ValueError,
     r"z must hold one depth per pixel: 3 pixels in uv, 2 depths"),
    ("backproject uv of 3 columns", lambda: shape.backproject(np.zeros((3, 3)), [0.5] * 3, K), ValueError,
     r"uv must be pixels of shape \(N, 2\)"),
    ("plane_depth zero normal", lambda: shape.plane_depth((4, 5), K, (0, 0, 1.0), (0, 0, 0)), ValueError,
     r"normal_C must be non-zero"),
    ("plane_depth bad shape", lambda: shape.plane_depth("ab", K, (0, 0, 1.0), (0, 0, 1)), ValueError,
     r"shape_hw must be numeric"),
    ("camera_to_base string t", lambda: shape.camera_to_base([[0, 0, 1.0]], np.eye(3), "abc"), ValueError,
     r"t_CB must be numeric"),
    # --- shape: calibration
    ("pose_from_points 6 identical", lambda: cal.pose_from_points(np.tile([[0.01, 0.02, 0.0]], (6, 1)),
                                                                  np.random.default_rng(0).uniform(0, 30, (6, 2)), K),
     ValueError, r"points_B are identical or collinear"),
    ("pose_from_points NaN", lambda: cal.pose_from_points(np.full((6, 3), np.nan), np.zeros((6, 2)), K),
     ValueError, r"points_B must be finite"),
    ("pose_from_points NaN pixels", lambda: cal.pose_from_points(np.random.default_rng(0).normal(size=(6, 3)),
                                                                 np.full((6, 2), np.nan), K),
     ValueError, r"pixels must be finite"),
    ("charuco_image 0 px per square", lambda: cal.charuco_image(BOARD, pixels_per_square=0), ValueError,
     r"pixels_per_square must be >= 8"),
    ("charuco_image -5 px per square", lambda: cal.charuco_image(BOARD, pixels_per_square=-5), ValueError,
     r"pixels_per_square must be >= 8"),
    ("charuco_board 0 squares", lambda: cal.charuco_board((0, 4), 0.03, 0.02), ValueError,
     r"squares must be at least 3x3"),
    ("charuco_board -5 squares", lambda: cal.charuco_board((-5, 4), 0.03, 0.02), ValueError,
     r"squares must be at least 3x3"),
    ("charuco_board more markers than the dictionary", lambda: cal.charuco_board((12, 12), 0.03, 0.02), ValueError,
     r"squares 12x12 need 72 markers"),
    ("charuco_image board None", lambda: cal.charuco_image(None), ValueError, r"board must be a ChArUco board"),
    ("calibrate_charuco board None", lambda: cal.calibrate_intrinsics_charuco([np.zeros((50, 50), np.uint8)] * 3,
                                                                               None), ValueError,
     r"board must be a ChArUco board"),
    ("marker_image id 9999", lambda: cal.marker_image(9999), ValueError, r"marker_id must be <= 49"),
    ("marker_image id -1", lambda: cal.marker_image(-1), ValueError, r"marker_id must be >= 0"),
    ("marker_image 0 pixels", lambda: cal.marker_image(3, pixels=0), ValueError, r"pixels must be >= 6"),
    ("calibrate_intrinsics images string", lambda: cal.calibrate_intrinsics("images", (4, 3), 0.02), ValueError,
     r"images must be a list of \(H, W\[, 3\]\) images, got str"),
    ("calibrate_intrinsics images None", lambda: cal.calibrate_intrinsics(None, (4, 3), 0.02), ValueError,
     r"images must be a list .* got NoneType"),
    ("calibrate_intrinsics images of None", lambda: cal.calibrate_intrinsics([None] * 3, (4, 3), 0.02), ValueError,
     r"images\[0\] must be an \(H, W\[, 3\]\) numeric image"),
    ("chessboard string board", lambda: cal.chessboard_points("ab", 0.02), ValueError, r"board \(inner corners\)"),
]


@pytest.mark.parametrize("case", ERRORS, ids=[c[0] for c in ERRORS])
def test_bad_input_is_refused_naming_the_field(case):
    _, call, exc, pattern = case
    with warnings.catch_warnings():
        warnings.simplefilter("error", np.exceptions.ComplexWarning)     # no lost imaginary part in passing
        with pytest.raises(exc, match=pattern):
            call()


# --- the relative-depth alignment: a negated map is refused, the right one aligns
@pytest.fixture(scope="module")
def rig():
    size = dict(f=330.0, width=320, height=240)
    Kc, Rm, t = R.side_camera(**size)
    n_B = np.array([-0.7, -0.3, -0.65])
    n_B /= np.linalg.norm(n_B)
    p_B = np.array([0.07, 0.0, 0.12])
    p_C, n_C = shape.plane_to_camera(p_B, n_B, Rm, t)
    img = R.render_tube(R.to_C(R.arc_B(0.15, 6.0, 0.0), Rm, t), 0.01, Kc, size["width"], size["height"],
                        plate=dict(point=p_C, normal=n_C, u_axis=Rm @ np.cross(n_B, [0.0, 1.0, 0.0]),
                                   half=(0.05, 0.05)), background_depth=0.8)
    return dict(img, K=Kc, R=Rm, t=t, plane=(p_C, n_C))


def test_negated_relative_depth_is_refused_and_the_right_one_aligns(rig):
    rel = 2.7 / rig["depth"] - 0.4
    anchors = dict(plane=rig["plane"], R_CB=rig["R"], t_CB=rig["t"])
    z = shape.align_relative_depth(rel, rig["mask"], rig["K"], **anchors)
    assert np.nanmedian(np.abs(z - rig["depth"])[rig["mask"]]) < 2e-3
    for wrong in (-rel, 255.0 - rel):                     # negated, or inverted as an 8-bit image
        with pytest.raises(ValueError, match=r"rel_inv_depth must grow towards the camera .* it falls"):
            shape.align_relative_depth(wrong, rig["mask"], rig["K"], **anchors)


# --- one convention for float images: 0..1 floats read like the uint8 image, everywhere
def test_float_images_in_0_1_read_like_uint8_in_segment_and_the_networks():
    assert np.array_equal(shape.segment(RGB / 255.0), shape.segment(RGB))
    seq = {"rgb": RGB[None].repeat(2, 0), "pwm": np.zeros((2, 4))}
    a = learned.data.prepare_sequence(seq, ("rgb",), 16, targets=())["rgb"]
    b = learned.data.prepare_sequence({**seq, "rgb": seq["rgb"] / 255.0}, ("rgb",), 16, targets=())["rgb"]
    assert bool((a.int() - b.int()).abs().max() <= 1)
    with pytest.raises(ValueError, match=r"rgb: float image values must lie in 0..1"):
        learned.data.prepare_sequence({**seq, "rgb": seq["rgb"].astype(float)}, ("rgb",), 16, targets=())


# --- the networks: images they cannot see, devices this machine lacks
@pytest.fixture(scope="module")
def predictor():
    import torch
    torch.manual_seed(0)
    return learned.Predictor(learned.build_model("scalexnet", config="small"))


@pytest.mark.parametrize("images, pattern", [
    (np.full((2, 32, 32, 3), np.nan), r"rgb has non-finite values"),
    (np.zeros((2, 1, 1, 3), np.uint8), r"rgb images of 1x1 pixels hold no rod"),
    (np.full((2, 32, 32, 3), 98.0), r"float image values must lie in 0..1"),
])
def test_predict_arrays_refuses_images_it_cannot_see(predictor, images, pattern):
    with pytest.raises(ValueError, match=pattern):
        predictor.predict_arrays(images, None, None, np.zeros((2, 4)))


def test_predict_arrays_on_a_good_image_gives_finite_forces(predictor):
    out = predictor.predict_arrays(np.zeros((2, 32, 32, 3), np.uint8), None, None, np.zeros((2, 4)))
    assert out.shape == (2, 3) and np.all(np.isfinite(out))


@pytest.mark.parametrize("device, pattern", [("bogus", r"device must name a torch device"),
                                             (123.5, r"device must name a torch device")]
                         + ([] if __import__("torch").cuda.is_available() else
                            [("cuda", r"device 'cuda' requested but CUDA is not available"),
                             ("cuda:3", r"CUDA is not available")]))
def test_unknown_or_missing_devices_are_named(device, pattern):
    with pytest.raises(ValueError, match=pattern):
        learned.Predictor(learned.build_model("scalexnet", config="small"), device=device)


# --- right results: what the single validation layer accepts means the same everywhere
def test_integral_float_counts_and_column_vectors_are_read_as_meant():
    a = shape.reconstruct_centreline(ROD_MASK, ROD_DEPTH, K, (15, 35), rod_radius=0.004, n_points=5)
    b = shape.reconstruct_centreline(ROD_MASK, ROD_DEPTH, K, np.array([[15.0], [35.0]]), rod_radius=0.004,
                                     n_points=5.0)
    np.testing.assert_array_equal(a, b)
    t = np.array([[0.0], [0.0], [0.5]])                                   # OpenCV's (3, 1) tvec
    np.testing.assert_allclose(shape.camera_to_base([[0.0, 0.0, 0.5]], np.eye(3), t), [[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"t_CB must have shape \(3,\)"):
        shape.camera_to_base([[0.0, 0.0, 0.5]], np.eye(3), np.zeros((3, 3)))


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_tip_observed_as_a_numpy_bool_is_the_same_as_true(name):
    a = ESTIMATORS[name](ROBOT, TAU, PTS, tip_observed=True)
    b = ESTIMATORS[name](ROBOT, TAU, PTS, tip_observed=np.bool_(True))
    np.testing.assert_array_equal(a.force, b.force)


def test_a_tendon_just_inside_the_rod_solves():
    robot = TendonRobot(radius=0.01, tendon_offset=0.0099)
    s = cosserat.solve_forward(robot, TAU)
    assert s.converged and s.tip_position[0] > 0            # pulling tendon 0 bends toward +x


def test_a_pcc_warm_start_of_another_segment_count_is_a_cold_start():
    other = pcc.solve_forward(ROBOT, TAU, n_segments=3)
    a = pcc.solve_forward(ROBOT, TAU, n_segments=5, warm_start=other)
    b = pcc.solve_forward(ROBOT, TAU, n_segments=5)
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-9)


def test_cv2_is_never_reached_with_a_bad_marker_id():
    img = cal.marker_image(49, pixels=60)
    assert img.shape == (60, 60) and img.dtype == np.uint8 and cv2.countNonZero(img) > 0


def test_the_network_forward_refuses_float_rgb_outside_0_1():
    import torch
    model = learned.build_model("scalexnet", config="small").eval()
    rgb = torch.full((1, 1, 3, 32, 32), 98.0)
    with pytest.raises(ValueError, match=r"rgb: float image values must lie in 0..1"):
        model(rgb, None, None, torch.zeros(1, 1, 4))
    with torch.no_grad():
        a = model(torch.full((1, 1, 3, 32, 32), 98, dtype=torch.uint8), None, None, torch.zeros(1, 1, 4))
        b = model(torch.full((1, 1, 3, 32, 32), 98 / 255.0), None, None, torch.zeros(1, 1, 4))
    torch.testing.assert_close(a, b)
