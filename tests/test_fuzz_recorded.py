"""Fuzz corpus of damaged recorded dataset folders: each is refused before any compute with a DatasetError
naming the file, the field and the frame, or loads with the right numbers. Never a silent wrong result,
never a traceback from inside numpy/cv2/json.
"""
import csv
import json
import shutil
import struct
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigdata import DatasetError, load_dataset
from rigdata.validate import CALIBRATION_SCHEMA

H, W = 12, 16
FRAMES = 4
K = [[20.0, 0.0, 7.5], [0.0, 20.0, 5.5], [0.0, 0.0, 1.0]]
ROBOT = {"length": 0.15, "radius": 0.01, "youngs_modulus": 1e6, "n_tendons": 4}
PLANE = {"point": [0.0, 0.0, 0.14], "normal": [0.0, 0.0, -1.0], "friction": 0.4}
HEADER = ["frame", "time", "pwm_0", "pwm_1", "pwm_2", "pwm_3", "fx", "fy", "fz",
          "tension_0", "tension_1", "tension_2", "tension_3", "contact"]


def _write(root, names=("a", "b", "c")):
    rng = np.random.default_rng(0)
    root.mkdir(parents=True)
    calib = {"K": K, "R_CB": np.eye(3).tolist(), "t_CB": [0.0, 0.0, 0.3], "robot": ROBOT, "plane": PLANE,
             "pwm_max": 255}
    (root / "calibration.json").write_text(json.dumps(calib))
    (root / "split.json").write_text(json.dumps({"train": list(names[:-1]), "test": [names[-1]]}))
    for name in names:
        folder = root / "sequences" / name
        for sub in ("rgb", "depth", "mask"):
            (folder / sub).mkdir(parents=True)
        with open(folder / "frames.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(HEADER)
            for k in range(FRAMES):
                w.writerow([k, 0.2 * k, *rng.uniform(0, 200, 4), *rng.normal(0, 0.3, 3), *rng.uniform(0, 5, 4),
                            int(k > 0)])
                cv2.imwrite(str(folder / "rgb" / f"{k:06d}.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
                np.save(folder / "depth" / f"{k:06d}.npy", rng.uniform(0.2, 0.5, (H, W)).astype(np.float32))
                cv2.imwrite(str(folder / "mask" / f"{k:06d}.png"), (rng.random((H, W)) > 0.5).astype(np.uint8) * 255)
        np.save(folder / "centreline.npy", rng.normal(0, 0.01, (FRAMES, 5, 3)))


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "base"
    _write(root)
    load_dataset(root)                                  # the intact folder loads
    return root


@pytest.fixture
def folder(base, tmp_path):
    d = tmp_path / "rec"
    shutil.copytree(base, d)
    return d


# ------------------------------------------------------------------ helpers that damage a folder
def calib(d, **changes):
    c = json.loads((d / "calibration.json").read_text())
    for k, v in changes.items():
        if v is None:
            c.pop(k, None)
        else:
            c[k] = v
    (d / "calibration.json").write_text(json.dumps(c))


def rows(d, seq="a"):
    with open(d / "sequences" / seq / "frames.csv", newline="") as f:
        return list(csv.reader(f))


def write_rows(d, table, seq="a"):
    with open(d / "sequences" / seq / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows(table)


def set_cell(d, line, column, value, seq="a"):
    t = rows(d, seq)
    t[line][t[0].index(column)] = value
    write_rows(d, t, seq)


def png_with_header(path, w, h, bits=8, colour=2):
    """A syntactically complete PNG claiming w x h (IHDR + empty IDAT + IEND)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", w, h, bits, colour, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) +
                     chunk(b"IEND", b""))


SEQ = "sequences/a"
CASES = {
    # calibration.json: geometry
    "R_CB scaled": (lambda d: calib(d, R_CB=(2 * np.eye(3)).tolist()), [r"calibration.json", r"R_CB", r"not a rotation"]),
    "R_CB reflection": (lambda d: calib(d, R_CB=np.diag([1.0, 1.0, -1.0]).tolist()), ["R_CB", r"det = -1", "reflection"]),
    "R_CB NaN": (lambda d: calib(d, R_CB=[[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]]), [r"R_CB\[0\]\[0\]", "finite"]),
    "K NaN": (lambda d: calib(d, K=[[float("nan"), 0, 7.5], [0, 20, 5.5], [0, 0, 1]]), [r"K\[0\]\[0\]", "finite"]),
    "K inf": (lambda d: calib(d, K=[[20, 0, float("inf")], [0, 20, 5.5], [0, 0, 1]]), [r"K\[0\]\[2\]", "finite"]),
    "negative focal length": (lambda d: calib(d, K=[[-20, 0, 7.5], [0, 20, 5.5], [0, 0, 1]]), ["K", "focal lengths"]),
    "K last row": (lambda d: calib(d, K=[[20, 0, 7.5], [0, 20, 5.5], [0, 1, 1]]), ["K", "pinhole"]),
    "K 2x3": (lambda d: calib(d, K=[[20, 0, 7.5], [0, 20, 5.5]]), [r"calibration.json: K", "too short"]),
    "K strings": (lambda d: calib(d, K=[["a", 0, 7.5], [0, 20, 5.5], [0, 0, 1]]), [r"K\[0\]\[0\]", "not of type"]),
    "principal point off image": (lambda d: calib(d, K=[[20, 0, 320], [0, 20, 240], [0, 0, 1]]),
                                  ["K", "principal point", "16x12"]),
    "base behind camera": (lambda d: calib(d, t_CB=[0, 0, -0.3]), ["t_CB", "in front of the camera"]),
    "t_CB millimetres": (lambda d: calib(d, t_CB=[0, 0, 300.0]), ["t_CB", "millimetres"]),
    "plane normal zero": (lambda d: calib(d, plane={**PLANE, "normal": [0, 0, 0]}), ["plane.normal", "normalised"]),
    "plane without point": (lambda d: calib(d, plane={"normal": [0, 0, -1], "friction": 0.4}),
                            ["plane", r"missing keys \['point'\]"]),
    "plane without friction": (lambda d: calib(d, plane={"point": [0, 0, 0.14], "normal": [0, 0, -1]}),
                               ["plane", "friction"]),
    "plane normal away": (lambda d: calib(d, plane={**PLANE, "normal": [0, 0, 1]}), ["plane.normal", "points away"]),
    "negative friction": (lambda d: calib(d, plane={**PLANE, "friction": -0.1}), ["plane.friction", ">= 0"]),
    "plane typo key": (lambda d: calib(d, plane={**PLANE, "nromal": [0, 0, -1]}), ["plane", "nromal"]),
    "pwm_max 0": (lambda d: calib(d, pwm_max=0), ["pwm_max", "> 0"]),
    "pwm_max negative": (lambda d: calib(d, pwm_max=-255), ["pwm_max", "> 0"]),
    "pwm_max string": (lambda d: calib(d, pwm_max="255"), ["pwm_max", "not of type"]),
    "tip_cap unknown": (lambda d: calib(d, tip_cap="pointy"), ["tip_cap", "pointy"]),
    "misspelt key": (lambda d: calib(d, pwm_maximum=255), ["unknown key 'pwm_maximum'", "did you mean 'pwm_max'"]),
    "misspelt plane": (lambda d: calib(d, plane=None, plan=PLANE), ["unknown key 'plan'", "did you mean 'plane'"]),
    "misspelt R_CB": (lambda d: calib(d, r_cb=np.eye(3).tolist()), ["unknown key 'r_cb'", "did you mean 'R_CB'"]),
    "robot missing": (lambda d: calib(d, robot=None), [r"missing keys \['robot'\]"]),
    "robot typo": (lambda d: calib(d, robot={**ROBOT, "lenght": 0.15}), ["robot", "lenght"]),
    "robot millimetres": (lambda d: calib(d, robot={**ROBOT, "length": 150.0, "radius": 10.0}),
                          ["robot.length", "millimetres"]),
    "robot negative radius": (lambda d: calib(d, robot={**ROBOT, "radius": -0.01}), ["robot", "radius"]),
    "robot n_tendons float": (lambda d: calib(d, robot={**ROBOT, "n_tendons": 3.5}), ["robot.n_tendons", "integer"]),
    "true_robot bad": (lambda d: calib(d, true_robot={**ROBOT, "youngs_modulus": 0}), ["true_robot", "youngs_modulus"]),
    "true_robot tendons": (lambda d: calib(d, true_robot={**ROBOT, "n_tendons": 3}), ["true_robot.n_tendons"]),
    "n_tendons 3 beside 4 PWM columns": (lambda d: calib(d, robot={**ROBOT, "n_tendons": 3}),
                                         [f"{SEQ}/frames.csv", "4 PWM columns", "n_tendons is 3"]),
    "calibration truncated": (lambda d: (d / "calibration.json").write_text('{"K": [[20, 0'),
                              ["calibration.json", "corrupt or truncated JSON"]),
    "calibration a list": (lambda d: (d / "calibration.json").write_text("[1, 2]"),
                           ["calibration.json", "JSON object"]),
    "calibration missing": (lambda d: (d / "calibration.json").unlink(), ["neither"]),
    # frames.csv
    "time backwards": (lambda d: set_cell(d, 3, "time", "0.1"), [f"{SEQ}/frames.csv", r"frame 000002", "time",
                                                                  "does not increase"]),
    "time repeated": (lambda d: set_cell(d, 2, "time", "0.0"), ["frame 000001", "does not increase"]),
    "duplicate frame numbers": (lambda d: set_cell(d, 3, "frame", "1"), [f"{SEQ}/frames.csv", "frame 000001",
                                                                          "appears 2 times"]),
    "frame not integer": (lambda d: set_cell(d, 2, "frame", "1.5"), ["line 3", "frame must be an integer"]),
    "frame negative": (lambda d: set_cell(d, 2, "frame", "-1"), ["frame must be an integer"]),
    "NaN force cell": (lambda d: set_cell(d, 2, "fz", "nan"), [f"{SEQ}/frames.csv", "line 3", "frame 000001",
                                                               "fz is not finite", "exclude"]),
    "inf pwm cell": (lambda d: set_cell(d, 4, "pwm_2", "inf"), ["frame 000003", "pwm_2 is not finite"]),
    "NaN time cell": (lambda d: set_cell(d, 1, "time", "nan"), ["frame 000000", "time is not finite"]),
    "non-numeric cell": (lambda d: set_cell(d, 2, "fx", "abc"), ["line 3", "'fx'", "not a number"]),
    "empty cell": (lambda d: set_cell(d, 2, "fy", ""), ["line 3", "'fy'", "not a number"]),
    "short row": (lambda d: write_rows(d, rows(d)[:2] + [rows(d)[2][:-3]] + rows(d)[3:]),
                  ["line 3", "the header has 14"]),
    "contact 2": (lambda d: set_cell(d, 2, "contact", "2"), ["frame 000001", "contact must be 0 or 1"]),
    "negative tension": (lambda d: set_cell(d, 2, "tension_1", "-0.5"), ["frame 000001", "tensions must be >= 0"]),
    "PWM -500 (full scale 255)": (lambda d: set_cell(d, 2, "pwm_1", "-500"),
                                  [f"{SEQ}/frames.csv", "line 3", "column pwm_1", "0 … 255", "-500"]),
    "PWM above pwm_max": (lambda d: set_cell(d, 3, "pwm_0", "300"), ["line 4", "column pwm_0", "0 … 255", "300"]),
    "negative PWM without pwm_max": (lambda d: (calib(d, pwm_max=None), set_cell(d, 2, "pwm_3", "-1")),
                                     ["line 3", "column pwm_3", "PWM must be >= 0"]),
    "force 1e30 N": (lambda d: set_cell(d, 2, "fy", "1e30"), ["line 3", "column fy", "±1000 N", r"1e\+30"]),
    "tendon outside the rod": (lambda d: calib(d, robot={**ROBOT, "tendon_offset": 0.02}), ["tendon_offset"]),
    "partial tension columns": (lambda d: write_rows(d, [r[:10] + r[13:] for r in rows(d)]),
                                ["tension columns", "tension_0"]),
    "missing force column": (lambda d: write_rows(d, [r[:7] + r[8:] for r in rows(d)]),
                             ["frames.csv", r"missing columns \['fy'\]"]),
    "duplicate column": (lambda d: write_rows(d, [r + [r[6]] for r in rows(d)]), ["duplicate columns", "fx"]),
    "only header": (lambda d: write_rows(d, rows(d)[:1]), ["frames.csv", "at least one frame"]),
    "frames.csv missing": (lambda d: (d / "sequences" / "a" / "frames.csv").unlink(), ["sequences/a/frames.csv", "file not found"]),
    "frames.csv binary": (lambda d: (d / "sequences" / "a" / "frames.csv").write_bytes(b"\xff\xfe\x00garbage\x9c"),
                          ["frames.csv"]),
    "exclude 3": (lambda d: write_rows(d, [r + (["exclude"] if i == 0 else ["3"]) for i, r in enumerate(rows(d))]),
                  ["exclude must be 0 or 1"]),
    "every frame excluded": (lambda d: write_rows(d, [r + (["exclude"] if i == 0 else ["1"])
                                                      for i, r in enumerate(rows(d))]), ["every frame is excluded"]),
    "all PWM zero without pwm_max": (lambda d: (calib(d, pwm_max=None), [write_rows(d, [r if i == 0 else
                                     r[:2] + ["0"] * 4 + r[6:] for i, r in enumerate(rows(d, s))], s)
                                     for s in "abc"]), ["pwm_max is not given", "every PWM value"]),
    "no sequences": (lambda d: shutil.rmtree(d / "sequences"), ["no sequence folders"]),
    # images
    "missing rgb frame": (lambda d: (d / SEQ / "rgb" / "000002.png").unlink(), [f"{SEQ}/rgb/000002.png", "missing"]),
    "rgb not a PNG": (lambda d: (d / SEQ / "rgb" / "000001.png").write_bytes(b"GIF89a" + bytes(60)),
                      ["rgb/000001.png", "not a PNG"]),
    "rgb truncated": (lambda d: (d / SEQ / "rgb" / "000001.png").write_bytes(
        (d / SEQ / "rgb" / "000001.png").read_bytes()[:-30]), ["rgb/000001.png", "truncated"]),
    "rgb other size": (lambda d: cv2.imwrite(str(d / SEQ / "rgb" / "000003.png"), np.zeros((H + 2, W, 3), np.uint8)),
                       ["rgb/000003.png", "16x14 pixels", "16x12"]),
    "rgb grayscale": (lambda d: cv2.imwrite(str(d / SEQ / "rgb" / "000000.png"), np.zeros((H, W), np.uint8)),
                      ["rgb/000000.png", "grayscale", "8-bit RGB"]),
    "rgb 16-bit": (lambda d: cv2.imwrite(str(d / SEQ / "rgb" / "000000.png"), np.zeros((H, W, 3), np.uint16)),
                   ["rgb/000000.png", "16-bit", "8-bit RGB"]),
    "rgb huge header": (lambda d: png_with_header(d / SEQ / "rgb" / "000001.png", 100_000, 50_000),
                        ["rgb/000001.png", "100000x50000", "at most 8192"]),
    "depth of another size": (lambda d: np.save(d / SEQ / "depth" / "000001.npy", np.full((H, W + 4), 0.3, np.float32)),
                              ["depth/000001.npy", "20x12 pixels"]),
    "one depth file missing": (lambda d: (d / SEQ / "depth" / "000002.npy").unlink(),
                               ["depth", "missing for 1 of 4 frames", "000002"]),
    "depth both npy and png": (lambda d: cv2.imwrite(str(d / SEQ / "depth" / "000001.png"),
                                                     np.full((H, W), 300, np.uint16)), ["000001", "both"]),
    "depth integer npy": (lambda d: np.save(d / SEQ / "depth" / "000001.npy", np.full((H, W), 350, np.uint16)),
                          ["depth/000001.npy", "uint16", "not float metres", "millimetres"]),
    "depth millimetres as float": (lambda d: [np.save(d / SEQ / "depth" / f"{k:06d}.npy",
                                                      np.full((H, W), 351.5, np.float32)) for k in range(FRAMES)],
                                   ["depth/000000.npy", "millimetres", "divide by 1000"]),
    "depth all NaN": (lambda d: np.save(d / SEQ / "depth" / "000000.npy", np.full((H, W), np.nan, np.float32)),
                      ["depth/000000.npy", "no finite positive depth"]),
    "depth npy truncated": (lambda d: (d / SEQ / "depth" / "000001.npy").write_bytes(
        (d / SEQ / "depth" / "000001.npy").read_bytes()[:200]), ["depth/000001.npy", "truncated"]),
    "depth npy pickled objects": (lambda d: np.save(d / SEQ / "depth" / "000001.npy",
                                                    np.array([{"a": 1}], dtype=object), allow_pickle=True),
                                  ["depth/000001.npy", "Python objects"]),
    "depth npy stack": (lambda d: np.save(d / SEQ / "depth" / "000001.npy", np.full((2, H, W), 0.3, np.float32)),
                        ["depth/000001.npy", "one \\(H, W\\) image"]),
    "depth png 8-bit": (lambda d: [((d / SEQ / "depth" / f"{k:06d}.npy").unlink(),
                                    cv2.imwrite(str(d / SEQ / "depth" / f"{k:06d}.png"), np.full((H, W), 30, np.uint8)))
                                   for k in range(FRAMES)], ["depth/000000.png", "8-bit", "16-bit"]),
    "depth_kind unknown": (lambda d: calib(d, depth_kind="disparity"), ["calibration.json", "depth_kind",
                                                                        "relative_inverse"]),
    "depth_kind misspelt": (lambda d: calib(d, depthkind="metric"), ["did you mean 'depth_kind'"]),
    "relative depth as RGB PNG": (lambda d: (calib(d, depth_kind="relative_inverse"),
                                             [((d / SEQ / "depth" / f"{k:06d}.npy").unlink(),
                                               cv2.imwrite(str(d / SEQ / "depth" / f"{k:06d}.png"),
                                                           np.full((H, W, 3), 30, np.uint8))) for k in range(FRAMES)]),
                                  ["depth/000000.png", "8-bit RGB", "8- or 16-bit grayscale relative depth",
                                   "and 3 more alike: 4 in all"]),
    "relative depth integer npy": (lambda d: (calib(d, depth_kind="relative_inverse"),
                                              np.save(d / SEQ / "depth" / "000001.npy", np.full((H, W), 3, np.int32))),
                                   ["depth/000001.npy", "int32", "not float"]),
    "relative depth constant": (lambda d: (calib(d, depth_kind="relative_inverse"),
                                           np.save(d / SEQ / "depth" / "000000.npy", np.zeros((H, W), np.float32))),
                                ["depth/000000.npy", "constant"]),
    "mask_label not a label": (lambda d: calib(d, mask_label="rod"), ["calibration.json", "mask_label"]),
    "mask_label colour of two": (lambda d: calib(d, mask_label=[255, 0]), ["calibration.json", "mask_label"]),
    "mask_label colour on grayscale masks": (lambda d: calib(d, mask_label=[255, 0, 0]),
                                             ["mask/000000.png", "not a colour image"]),
    "mask_label never found": (lambda d: calib(d, mask_label=7), ["mask", "carries mask_label 7"]),
    "label masks undeclared": (lambda d: [cv2.imwrite(str(d / SEQ / "mask" / f"{k:06d}.png"),
                                                      (np.arange(H * W).reshape(H, W) % 4).astype(np.uint8))
                                          for k in range(FRAMES)], ["mask/000000.png", "label image", "mask_label"]),
    "colour masks undeclared": (lambda d: [cv2.imwrite(str(d / SEQ / "mask" / f"{k:06d}.png"),
                                                       np.dstack([np.full((H, W), v, np.uint8) for v in (0, 90, 200)]))
                                           for k in range(FRAMES)], ["mask/000000.png", "colour segment", "[R, G, B]"]),
    "one mask missing": (lambda d: (d / SEQ / "mask" / "000003.png").unlink(), ["mask", "missing for 1 of 4", "000003"]),
    "mask other size": (lambda d: cv2.imwrite(str(d / SEQ / "mask" / "000002.png"), np.zeros((H, W + 1), np.uint8)),
                        ["mask/000002.png", "17x12"]),
    "centreline wrong shape": (lambda d: np.save(d / SEQ / "centreline.npy", np.zeros((FRAMES, 5, 2))),
                               ["centreline.npy", r"\(T=4, K>=2, 3\)"]),
    "centreline NaN": (lambda d: np.save(d / SEQ / "centreline.npy", np.full((FRAMES, 5, 3), np.nan)),
                       ["centreline.npy", "not finite"]),
    "centreline integer": (lambda d: np.save(d / SEQ / "centreline.npy", np.zeros((FRAMES, 5, 3), int)),
                           ["centreline.npy", "float"]),
    # split.json
    "train/test overlap": (lambda d: (d / "split.json").write_text(json.dumps({"train": ["a", "b"], "test": ["b", "c"]})),
                           ["split.json", "more than one part", "b", "leak"]),
    "split duplicates": (lambda d: (d / "split.json").write_text(json.dumps({"train": ["a", "a"], "test": ["c"]})),
                         ["split.json", "train", "more than once"]),
    "split unknown name": (lambda d: (d / "split.json").write_text(json.dumps({"train": ["a", "zz"], "test": ["c"]})),
                           ["split.json", "do not exist", "zz"]),
    "split without test": (lambda d: (d / "split.json").write_text(json.dumps({"train": ["a"]})),
                           ["split.json", r"missing keys \['test'\]"]),
    "split names not strings": (lambda d: (d / "split.json").write_text(json.dumps({"train": [1], "test": ["c"]})),
                                ["split.json", "not of type"]),
    "split truncated": (lambda d: (d / "split.json").write_text('{"train": ["a"'), ["split.json", "corrupt"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_damaged_folder_is_refused_naming_the_problem(folder, case):
    damage, fragments = CASES[case]
    damage(folder)
    with pytest.raises(DatasetError) as e:
        load_dataset(folder)
    msg = str(e.value)
    for frag in fragments:
        assert __import__("re").search(frag, msg), (case, frag, msg)


def test_every_problem_is_listed_at_once(folder):
    calib(folder, pwm_max=0)
    set_cell(folder, 2, "fz", "nan")
    (folder / "sequences" / "b" / "rgb" / "000002.png").unlink()
    with pytest.raises(DatasetError, match="3 problems") as e:
        load_dataset(folder)
    assert "pwm_max" in str(e.value) and "fz" in str(e.value) and "sequences/b/rgb/000002.png" in str(e.value)


# ------------------------------------------------------------------ right results
def test_masks_saved_as_0_1_read_like_0_255(folder):
    truth = [load_dataset(folder)["a"]["mask"]]
    for k in range(FRAMES):
        p = folder / SEQ / "mask" / f"{k:06d}.png"
        cv2.imwrite(str(p), (cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 127).astype(np.uint8))
    got = load_dataset(folder)["a"]["mask"]
    assert got.any() and np.array_equal(got, truth[0])


def test_non_unit_plane_normal_and_rounded_rotation_are_normalised(folder):
    R = (np.eye(3) + 2e-5 * np.random.default_rng(1).normal(size=(3, 3))).tolist()
    calib(folder, plane={**PLANE, "normal": [0, 0, -3.0]}, R_CB=R)
    meta = load_dataset(folder).meta
    np.testing.assert_allclose(meta["plane"]["normal"], [0, 0, -1.0])
    Rm = meta["camera"]["R_CB"]
    np.testing.assert_allclose(Rm @ Rm.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(Rm) == pytest.approx(1.0) and np.abs(Rm - np.asarray(R)).max() < 1e-4


def test_excluded_frames_are_dropped_counted_and_reported(folder):
    t = rows(folder)
    t = [r + (["exclude"] if i == 0 else ["1" if i == 2 else "0"]) for i, r in enumerate(t)]
    t[2][t[0].index("fz")] = "nan"                    # a bad cell in the excluded frame is fine
    write_rows(folder, t)
    (folder / SEQ / "rgb" / "000001.png").unlink()    # and its images need not exist
    full = np.load(folder / SEQ / "centreline.npy")
    with pytest.warns(UserWarning, match="1 frame"):
        ds = load_dataset(folder)
    seq = ds["a"]
    assert len(seq) == FRAMES - 1 and ds.meta["excluded_frames"] == {"a": ["000001"]}
    assert ds.meta["n_excluded_frames"] == 1 and seq.attrs["excluded_frames"] == ["000001"]
    np.testing.assert_allclose(seq["time"], [0.0, 0.4, 0.6])
    np.testing.assert_allclose(seq["centreline"], full[[0, 2, 3]])
    assert seq["rgb"].shape == (FRAMES - 1, H, W, 3)


def test_millimetre_png_depth_reads_as_metres(folder):
    for k in range(FRAMES):
        d = np.load(folder / SEQ / "depth" / f"{k:06d}.npy")
        (folder / SEQ / "depth" / f"{k:06d}.npy").unlink()
        cv2.imwrite(str(folder / SEQ / "depth" / f"{k:06d}.png"), np.round(d * 1000).astype(np.uint16))
    depth = load_dataset(folder)["a"]["depth"]
    assert depth.dtype == np.float32 and 0.19 < depth.min() and depth.max() < 0.51


def test_a_file_changed_after_validation_fails_when_read(folder):
    ds = load_dataset(folder)
    seq = ds["a"]
    np.save(folder / SEQ / "depth" / "000002.npy", np.full((H, W), 300.0, np.float32))
    with pytest.raises(DatasetError, match=r"depth/000002.npy.*millimetres"):
        seq["depth"]
    cv2.imwrite(str(folder / SEQ / "rgb" / "000001.png"), np.zeros((H + 1, W, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"rgb/000001.png.*16x13"):
        seq["rgb"]


def test_full_validation_decodes_every_image(folder):
    p = folder / SEQ / "rgb" / "000002.png"
    data = bytearray(p.read_bytes())
    i = data.index(b"IDAT") + 8                       # damage the compressed pixels, keep header and IEND
    data[i:i + 8] = bytes(255 - b for b in data[i:i + 8])
    p.write_bytes(bytes(data))
    load_dataset(folder)                              # headers are intact: the cheap pass accepts it ...
    with pytest.raises(DatasetError, match=r"rgb/000002.png.*does not decode"):
        load_dataset(folder, validate="full")         # ... the full pass does not
    with pytest.raises(DatasetError, match=r"rgb/000002.png"):
        load_dataset(folder)["a"]["rgb"]              # and reading it fails loudly


def test_other_extra_keys_are_ignored_with_a_warning(folder):
    calib(folder, provenance={"rig": "lab 2", "date": "2024-05-01"})
    with pytest.warns(UserWarning, match=r"\['provenance'\].*ignored"):
        load_dataset(folder)


def test_schema_is_valid_json_schema():
    import jsonschema
    jsonschema.Draft202012Validator.check_schema(CALIBRATION_SCHEMA)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(line=st.integers(1, FRAMES), column=st.sampled_from(HEADER),
       value=st.sampled_from(["nan", "inf", "-inf", "x", "", "1e400", "0x10", "--1"]))
def test_any_bad_cell_is_refused_naming_line_and_column(base, tmp_path_factory, line, column, value):
    d = tmp_path_factory.mktemp("cell") / "rec"
    shutil.copytree(base, d)
    set_cell(d, line, column, value)
    with pytest.raises(DatasetError) as e:
        load_dataset(d)
    msg = str(e.value)
    assert "sequences/a/frames.csv" in msg and (f"line {line + 1}" in msg or "frame must be" in msg)
    assert column in msg or "frame" in msg


def test_validate_command_line(folder, capsys):
    from rigdata.validate import main
    assert main([str(folder), "--full"]) == 0 and "valid, 3 sequences, 12 frames" in capsys.readouterr().out
    set_cell(folder, 2, "fz", "nan")
    assert main([str(folder)]) == 1 and "fz is not finite" in capsys.readouterr().out


@pytest.mark.parametrize("which, out, match", [
    ("depth", lambda rgb: np.zeros((5, 5), np.float32), r"depth_backend returned ndarray of shape \(5, 5\)"),
    ("depth", lambda rgb: None, r"depth_backend returned NoneType"),
    ("depth", lambda rgb: np.zeros(rgb.shape[:2], np.uint16), r"depth_backend must return float z-depth"),
    ("mask", lambda rgb: np.zeros((5, 5), bool), r"mask_backend returned ndarray of shape \(5, 5\)"),
    ("mask", lambda rgb: np.full(rgb.shape[:2], 0.7), r"mask_backend must return a bool"),
])
def test_a_backend_output_that_is_no_image_of_the_dataset_is_refused(folder, which, out, match):
    for s in "abc":
        shutil.rmtree(folder / "sequences" / s / which)
    ds = load_dataset(folder, **{f"{which}_backend": out})
    with pytest.raises(DatasetError, match=rf"frame 000000: {match}"):
        ds[0][which]


def test_a_good_backend_output_is_used(folder):
    for s in "abc":
        shutil.rmtree(folder / "sequences" / s / "depth")
    ds = load_dataset(folder, depth_backend=lambda rgb: np.full(rgb.shape[:2], 0.4))
    d = ds[0]["depth"]
    assert d.shape == (FRAMES, H, W) and d.dtype == np.float32 and np.all(d == np.float32(0.4))


def test_the_checks_return_normalised_copies_and_leave_their_input_alone(folder, tiny_testbed):
    import copy

    from rigdata.validate import Problems, check_calibration, validate_testbed_meta
    R = (np.eye(3) + 2e-5 * np.random.default_rng(1).normal(size=(3, 3))).tolist()
    c = {**json.loads((folder / "calibration.json").read_text()), "R_CB": R,
         "plane": {**PLANE, "normal": [0, 0, -3.0]}}
    before = copy.deepcopy(c)
    out = check_calibration(c, folder / "calibration.json", Problems(folder))
    assert c == before                                    # the input is untouched
    np.testing.assert_allclose(out["plane"]["normal"], [0, 0, -1.0])
    Rn = np.asarray(out["R_CB"])
    np.testing.assert_allclose(Rn @ Rn.T, np.eye(3), atol=1e-12)
    meta = json.loads((tiny_testbed / "meta.json").read_text())
    meta["plane"]["normal"] = (3.0 * np.asarray(meta["plane"]["normal"])).tolist()
    before = copy.deepcopy(meta)
    checked = validate_testbed_meta(meta, tiny_testbed / "meta.json")
    assert meta == before
    assert np.linalg.norm(checked["plane"]["normal"]) == pytest.approx(1.0)


def test_a_second_source_record_in_the_calibration_is_declared_not_warned_about(folder):
    import warnings
    calib(folder, second_source={"rig": "flat320", "seed": 3, "renderer": "testbed.splat"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_dataset(folder)
    calib(folder, second_sauce={"rig": "flat320"})           # a misspelt key is still refused
    with pytest.raises(DatasetError, match="did you mean 'second_source'"):
        load_dataset(folder)


def test_validate_runs_as_a_module(folder):
    """``python -m rigdata.validate DIR``: exit status 0 and the counts, 1 and the problem."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]

    def run():
        return subprocess.run([sys.executable, "-m", "rigdata.validate", str(folder)], capture_output=True,
                              text=True, cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
    r = run()
    assert r.returncode == 0 and "valid, 3 sequences, 12 frames" in r.stdout, r.stdout + r.stderr
    set_cell(folder, 2, "fz", "nan")
    r = run()
    assert r.returncode == 1 and "fz is not finite" in r.stdout
