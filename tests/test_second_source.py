"""Second source of test data: the splatting renderer's geometry against analytic answers, the generated
recorded-layout rigs against the physics and the loader, and shape.reconstruct on frames it did not make."""
import json
import math

import numpy as np
import pytest
from scipy import ndimage
from scipy.interpolate import interp1d
from scipy.spatial import cKDTree

import cosserat
import shape
import testbed
from testbed import second_source
from testbed.camera import Camera
from testbed.splat import Rect, SplatRenderer, SplatScene, box_faces, rod_surfels, splat_surfels

F, W, H, D, R_ROD, L = 600.0, 320, 240, 0.5, 0.01, 0.15
R_SIDE = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])   # looks along -y_B; image down = +z_B


def side_camera(cx=160.0, cy=120.0, z_mid=0.075, width=W, height=H):
    """Camera on +y_B at distance D from the rod axis, optical axis through (0, 0, z_mid)."""
    K = np.array([[F, 0, cx], [0, F, cy], [0, 0, 1.0]])
    return Camera(K, R_SIDE, np.array([0.0, -z_mid, D]), width, height)


def clean_scene(**kw):
    """No blur, noise or vignetting; a wall 0.3 m behind the rod."""
    base = dict(rod_radius=R_ROD, wall_point=(0, -0.3, 0), wall_normal=(0, 1, 0), blur_sigma=0.0,
                read_noise=0.0, shot_noise=0.0, vignetting=0.0)
    base.update(kw)
    return SplatScene(**base)


STRAIGHT = np.stack([np.zeros(41), np.zeros(41), np.linspace(0.0, L, 41)], axis=1)


def render(camera, scene, line=STRAIGHT):
    return SplatRenderer(camera, scene).render(line, np.random.default_rng(0))


# --- renderer geometry --------------------------------------------------------------------------------------
def test_side_on_silhouette_width_and_axis_depth():
    out = render(side_camera(), clean_scene())
    m, d = out["mask"], out["depth"]
    width = 2 * F * math.tan(math.asin(R_ROD / D))                  # tangent rays of the tube: ~2 f r / z
    for row in (70, 120, 170):
        cols = np.flatnonzero(m[row])
        assert abs(len(cols) - width) <= 1.0
        assert np.all(np.diff(cols) == 1)                           # one run: no holes
        assert abs(cols.mean() - 160.0) <= 0.5                       # centred on the axis column
    assert d[120, 160] == pytest.approx(D - R_ROD, abs=2e-5)         # front of the tube: axis depth - r
    assert np.isfinite(d).all() and (d > 0).all()
    assert d[5, 5] == pytest.approx(D + 0.3, abs=1e-6)               # the wall at its true depth


def _flat_end_row(camera):
    """Analytic last row of a flat end at s = L in the axis column: the end ring's nearest point."""
    y_tip = L - 0.075
    v_edge = camera.K[1, 2] + F * y_tip / (D - R_ROD)
    return math.ceil(v_edge) - 1                                     # row k is >50 % covered iff edge > k


def _round_end_row(camera):
    """Analytic last row of a hemispherical cap: tangent ray to the sphere of radius r about the tip."""
    y, z = L - 0.075, D
    v_edge = camera.K[1, 2] + F * math.tan(math.atan2(y, z) + math.asin(R_ROD / math.hypot(y, z)))
    return math.ceil(v_edge) - 1


def test_flat_tip_ends_at_end_face_and_round_cap_one_radius_beyond():
    cam = side_camera()
    last = {}
    for cap in ("flat", "round"):
        m = render(cam, clean_scene(tip_cap=cap))["mask"]
        last[cap] = np.flatnonzero(m[:, 160]).max()
    assert abs(last["flat"] - _flat_end_row(cam)) <= 1
    assert abs(last["round"] - _round_end_row(cam)) <= 1
    assert last["round"] - last["flat"] >= 0.8 * F * R_ROD / D       # a radius further


def test_visible_flat_end_face_has_the_plane_depth_of_the_face():
    # camera below the tip, looking up at the end face obliquely
    cam = testbed.look_at((0.0, 0.25, 0.32), (0.0, 0.0, 0.12), width=W, height=H, hfov=0.8)
    sc = clean_scene(wall_point=(0, -0.3, -0.3), wall_normal=(0, 1, 1))
    out = SplatRenderer(cam, sc).render(STRAIGHT, np.random.default_rng(0))
    # pixels whose ray meets the end disc (z_B = L, radius < 0.9 r) must show the disc's depth
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays_C = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], np.ones_like(u)], -1)
    n_C, p_C = cam.R_CB @ [0, 0, 1.0], cam.R_CB @ [0, 0, L] + cam.t_CB
    z = (p_C @ n_C) / (rays_C @ n_C)
    X_B = (z[..., None] * rays_C - cam.t_CB) @ cam.R_CB
    on_face = np.hypot(X_B[..., 0], X_B[..., 1]) < 0.9 * R_ROD
    assert on_face.sum() > 100
    assert out["mask"][on_face].all()
    np.testing.assert_allclose(out["depth"][on_face], z[on_face], atol=2e-6)


def test_supersampled_coverage_has_no_holes_on_bent_rods():
    # strongly bent rods seen from below, end face or cap in view: every subpixel inside the rod is covered
    cam = testbed.look_at((0.05, 0.25, 0.30), (0.0, 0.0, 0.09), width=W, height=H, hfov=0.8)
    ren = SplatRenderer(cam, clean_scene(wall_point=(0, -0.3, -0.3), wall_normal=(0, 1, 1)))
    robot = cosserat.TendonRobot(length=L, radius=R_ROD, tendon_offset=0.007)
    for tau, cap in (([9.0, 0, 0, 0], "flat"), ([0, 5.0, 0, 5.0], "flat"), ([0, 0, 9.0, 0], "round")):
        line = cosserat.solve_forward(robot, tau).at(np.linspace(0, L, 41))
        sf = rod_surfels(line, R_ROD, ren.surfel_spacing(line), ren.eye_B, cap)
        R, t = cam.R_CB, cam.t_CB
        clips = [(R @ m, c + (R @ m) @ t, R @ centre + t, r2) for m, c, centre, r2 in sf.clips]
        z = np.full((ren.Hs, ren.Ws), 10.0)
        rod = splat_surfels(sf.position @ R.T + t, sf.normal @ R.T, sf.rho, ren.K_s, ren.Ws, ren.Hs, z,
                            sf.clip, clips) >= 0
        assert rod.sum() > 20000
        assert np.array_equal(ndimage.binary_fill_holes(rod), rod), (tau, cap)
        assert ndimage.label(rod)[1] == 1


def test_pixel_centres_at_integer_coordinates():
    # a small disc facing the camera, projecting to (u, v) = (10.4, 5.2), lands in column 10, row 5
    K = np.array([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 1.0]])
    zbuf = np.full((12, 16), 5.0)
    win = splat_surfels(np.array([[0.104, 0.052, 1.0]]), np.array([[0.0, 0, -1.0]]), 0.005, K, 16, 12, zbuf)
    assert np.argwhere(win == 0).tolist() == [[5, 10]]
    # a silhouette edge at u = 10.4 covers under half of column 10 (9.5 ... 10.5) and all of column 11
    cx = 10.4 + F * math.tan(math.asin(R_ROD / D))
    m = render(side_camera(cx=cx), clean_scene())["mask"]
    assert np.flatnonzero(m[120]).min() == 11


def test_plate_pixels_have_the_plane_ray_depth():
    n = np.array([0.0, 0.6, -0.8])                                  # plate below the tip facing camera/rod
    p = np.array([0.0, -0.02, 0.2])
    e1 = np.array([1.0, 0, 0])
    axes = np.stack([e1, np.cross(n, e1), n])
    plate = box_faces(p - 0.003 * n, axes, (0.05, 0.04, 0.003), (0.3, 0.3, 0.3))
    cam = side_camera(z_mid=0.11)
    out = render(cam, clean_scene(rects=plate))
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays_C = np.stack([(u - cam.K[0, 2]) / F, (v - cam.K[1, 2]) / F, np.ones_like(u)], -1)
    n_C, p_C = cam.R_CB @ n, cam.R_CB @ p + cam.t_CB
    z = (p_C @ n_C) / (rays_C @ n_C)
    X_B = (z[..., None] * rays_C - cam.t_CB) @ cam.R_CB - p
    inside = (np.abs(X_B @ axes[0]) < 0.05) & (np.abs(X_B @ axes[1]) < 0.04) & ~out["mask"]
    assert inside.sum() > 2000
    np.testing.assert_allclose(out["depth"][inside], z[inside], rtol=1e-6)


def test_bad_inputs_raise_value_errors():
    with pytest.raises(ValueError, match="tip_cap"):
        SplatScene(rod_radius=0.01, tip_cap="pointy")
    with pytest.raises(ValueError, match="supersample"):
        SplatScene(rod_radius=0.01, supersample=2)
    with pytest.raises(ValueError, match="wall"):
        SplatRenderer(side_camera(), clean_scene(wall_normal=(1, 0, 0), wall_point=(0.5, 0, 0)))
    with pytest.raises(ValueError, match="centreline_B"):
        SplatRenderer(side_camera(), clean_scene()).render(np.zeros((3, 2)), np.random.default_rng(0))
    with pytest.raises(ValueError, match="half"):
        Rect((0, 0, 0), (1, 0, 0), (0, 1, 0), (0.0, 0.1), (0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="rig_name"):
        second_source.write_rig("/nonexistent", "no-such-rig", 1, 1, 0)


# --- generated rigs ------------------------------------------------------------------------------------------
SIZES = {"flat320": (3, 5), "round480": (2, 4), "free400": (2, 4), "flat640": (1, 2)}
SLOW_FIXTURES = ("rigs",)        # every rig simulated and rendered end to end (deselect: -m 'not slow')


@pytest.fixture(scope="module")
def rigs(tmp_path_factory):
    out = {}
    for name, (n_seq, n_frames) in SIZES.items():
        folder = tmp_path_factory.mktemp(name)
        if name == "flat320":                                       # through the command line once
            assert second_source.main(["--out", str(folder), "--rig", name, "--sequences", str(n_seq),
                                       "--frames", str(n_frames), "--seed", "3"]) == 0
        else:
            second_source.write_rig(folder, name, n_seq, n_frames, seed=3)
        out[name] = folder
    return out


def test_loader_reads_the_rigs_with_their_declared_and_true_robots(rigs):
    for name, folder in rigs.items():
        spec = second_source.RIGS[name]
        ds = testbed.load_dataset(folder)
        m = ds.meta
        assert m["format"] == "recorded"
        assert m["tip_cap"] == spec.tip_cap
        assert (m["camera"]["width"], m["camera"]["height"]) == (spec.width, spec.height)
        dec, true = m["robot"], m["true_robot"]
        assert dec["youngs_modulus"] == spec.robot["youngs_modulus"]
        assert true != dec
        assert abs(true["youngs_modulus"] / dec["youngs_modulus"] - 1) <= 0.10
        assert abs(true["tendon_offset"] - dec["tendon_offset"]) <= 0.5e-3
        assert ("plane" in m) == (spec.plate is not None)
        n_seq, n_frames = SIZES[name]
        assert len(ds.names) == n_seq and sorted(m["split"]["train"] + m["split"]["test"]) == ds.names
        seq = ds[ds.names[0]]
        assert len(seq) == n_frames
        assert seq["rgb"].shape == (n_frames, spec.height, spec.width, 3) and seq["rgb"].dtype == np.uint8
        assert seq["depth"].dtype == np.float32 and np.isfinite(seq["depth"]).all()
        assert seq["mask"].dtype == bool and seq["centreline"].shape == (n_frames, 41, 3)
        assert seq["tension"].shape == (n_frames, 4) and seq["pwm"].max() <= m["pwm_max"]


def test_contact_rigs_obey_the_plate_and_coulomb(rigs):
    contact = []
    for name in ("flat320", "round480", "flat640"):
        ds = testbed.load_dataset(rigs[name])
        pl = ds.meta["plane"]
        p, n, mu = np.asarray(pl["point"]), np.asarray(pl["normal"]), float(pl["friction"])
        assert 0.3 <= mu <= 0.6
        for seq in ds:
            c, f = seq["contact"], seq["force"]
            gap = (seq["centreline"][:, -1] - p) @ n
            assert np.all(np.abs(gap[c]) < 1e-6)                      # tip centre on the plate
            assert np.all(gap[~c] > -1e-9)                             # free tips on the robot's side
            assert np.all(np.linalg.norm(f[~c], axis=1) == 0.0)
            fn = f[c] @ n
            ft = np.linalg.norm(f[c] - fn[:, None] * n, axis=1)
            assert np.all(fn > 0) and np.all(ft <= mu * fn * (1 + 1e-6) + 1e-9)
            contact.append(c)
    assert np.concatenate(contact).mean() >= 0.4                       # most frames press on the plate


def test_free_space_rig_is_the_forward_model_under_its_tip_force(rigs):
    ds = testbed.load_dataset(rigs["free400"])
    true = ds.meta["true_robot"]
    robot = cosserat.TendonRobot.from_dict(true)
    for seq in ds:
        assert not seq["contact"].any()
        assert np.all(np.linalg.norm(seq["force"], axis=1) <= 0.5 + 1e-9)
        for k in range(len(seq)):
            sh = cosserat.solve_forward(robot, seq["tension"][k], tip_force=seq["force"][k])
            assert sh.converged
            np.testing.assert_allclose(sh.at(np.linspace(0, robot.length, 41)), seq["centreline"][k], atol=1e-6)


def test_stored_mask_and_depth_agree_with_each_other_and_the_centreline(rigs):
    for name in ("flat320", "round480"):
        spec = second_source.RIGS[name]
        ds = testbed.load_dataset(rigs[name])
        cam = second_source.build_camera(spec)
        ren = SplatRenderer(cam, second_source.build_scene(spec, ds.meta["true_robot"]))
        bg = ren.background_depth()
        seq = ds[ds.names[0]]
        for k in range(2):
            m, d = seq["mask"][k], seq["depth"][k]
            again = ren.render(seq["centreline"][k], np.random.default_rng(1))
            assert np.array_equal(again["mask"], m) and np.array_equal(again["depth"], d)
            assert np.array_equal(d[~m], bg[~m])                       # not rod: the static scene
            assert np.all(d[m] < bg[m])                                # rod: in front of it
            zc = seq["centreline"][k] @ cam.R_CB.T + cam.t_CB
            r = ds.meta["true_robot"]["radius"]
            assert d[m].min() >= zc[:, 2].min() - r - 1e-4 and d[m].max() <= zc[:, 2].max() + r + 1e-4
            lab, n_comp = ndimage.label(m)
            assert n_comp == 1 and np.array_equal(ndimage.binary_fill_holes(m), m)
            # the projected centreline lies on the mask (except where the plate hides the tip)
            uv = np.rint(cam.project(seq["centreline"][k][:-6])).astype(int)
            assert m[uv[:, 1], uv[:, 0]].mean() > 0.97


def test_generation_is_deterministic(tmp_path):
    a = second_source.write_rig(tmp_path / "a", "flat320", 1, 2, seed=5)
    b = second_source.write_rig(tmp_path / "b", "flat320", 1, 2, seed=5)
    assert a["true"] == b["true"]
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) == 2 + 2 + 3 * 2                  # calibration, split; frames.csv, centreline; 3 x 2 frames
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    c = json.loads((tmp_path / "a" / "calibration.json").read_text())
    assert c["tip_cap"] == "flat" and set(c["plane"]) == {"point", "normal", "friction"}


# --- shape.reconstruct on second-source frames --------------------------------------------------------------
def _errors_mm(points_B, truth_B):
    """(mean distance of the points to the true curve, tip distance) in mm."""
    f = interp1d(np.linspace(0, 1, len(truth_B)), truth_B, axis=0)
    d, _ = cKDTree(f(np.linspace(0, 1, 4000))).query(points_B)
    return 1e3 * d.mean(), 1e3 * np.linalg.norm(points_B[-1] - truth_B[-1])


@pytest.fixture(scope="module")
def reconstruction_errors(rigs):
    out = {}
    for name, folder in rigs.items():
        ds = testbed.load_dataset(folder)
        m = ds.meta
        K, R, t = (np.asarray(m["camera"][k], float) for k in ("K", "R_CB", "t_CB"))
        plane = None                       # the rig's plate, declared in its calibration.json, as compare uses it
        if m.get("plane"):
            plane = shape.plane_to_camera(np.asarray(m["plane"]["point"], float),
                                          np.asarray(m["plane"]["normal"], float), R, t)
        errs = []
        for seq in ds:
            for k in range(len(seq)):
                rec = shape.reconstruct(seq["mask"][k], seq["depth"][k], K, shape.base_pixel(K, R, t),
                                        float(m["robot"]["radius"]), rod_length=float(m["robot"]["length"]),
                                        tip_cap=m["tip_cap"], plane=plane)
                errs.append(_errors_mm(rec.to_base(R, t), seq["centreline"][k]))
        out[name] = np.asarray(errs)
    for name, e in out.items():
        print(f"shape.reconstruct on {name}: mean {e[:, 0].mean():.2f} mm (worst frame {e[:, 0].max():.2f}), "
              f"tip {e[:, 1].mean():.2f} mm (worst {e[:, 1].max():.2f})")
    return out


def test_shape_reconstruct_recovers_the_centreline_to_a_millimetre(reconstruction_errors):
    for name, e in reconstruction_errors.items():
        assert e[:, 0].mean() < 1.0, (name, e[:, 0])
        assert np.median(e[:, 0]) < 1.0, (name, e[:, 0])


@pytest.mark.parametrize("name", ["flat640", "round480", "free400", "flat320"])
def test_shape_reconstruct_tip_within_a_millimetre_and_a_half(reconstruction_errors, name):
    e = reconstruction_errors[name]
    assert e[:, 1].mean() < 1.5, (name, e[:, 1])
