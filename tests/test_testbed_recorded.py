"""Recorded-real folder layout (docs/conventions.md): loader on a hand-written folder, exporter round trip."""
import csv
import json

import cv2
import numpy as np
import pytest

from testbed import DatasetError, generate_dataset, load_dataset, write_recorded
from rigdata.dataset import CONTACT_THRESHOLD

H, W = 12, 16
K = [[20.0, 0.0, 7.5], [0.0, 20.0, 5.5], [0.0, 0.0, 1.0]]
ROBOT = {"length": 0.15, "radius": 0.01, "youngs_modulus": 1e6, "n_tendons": 4}


def write_folder(root, names=("a", "b", "c", "d", "e"), frames=3, depth="npy", mask=True, contact_col=True,
                 tension=True, calib_extra=None):
    rng = np.random.default_rng(0)
    calib = {"K": K, "R_CB": np.eye(3).tolist(), "t_CB": [0.0, 0.0, 0.3], "robot": ROBOT}
    calib.update(calib_extra or {})
    root.mkdir(parents=True, exist_ok=True)
    (root / "calibration.json").write_text(json.dumps(calib))
    truth = {}
    for si, name in enumerate(names):
        folder = root / "sequences" / name
        for sub in ("rgb", "depth", "mask"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        pwm = rng.uniform(0, 200, (frames, 4))
        force = rng.normal(0, 0.3, (frames, 3))
        force[0] = 0.0
        tens = rng.uniform(0, 5, (frames, 4))
        header = ["frame", "time"] + [f"pwm_{i}" for i in range(4)] + ["fx", "fy", "fz"]
        header += [f"tension_{i}" for i in range(4)] if tension else []
        header += ["contact"] if contact_col else []
        rgbs, depths, masks = [], [], []
        with open(folder / "frames.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for k in range(frames):
                row = [k, 0.2 * k, *pwm[k], *force[k]] + (list(tens[k]) if tension else [])
                row += [int(k > 0)] if contact_col else []
                w.writerow(row)
                rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
                d = rng.uniform(0.2, 0.5, (H, W)).astype(np.float32)
                m = rng.random((H, W)) > 0.5
                cv2.imwrite(str(folder / "rgb" / f"{k:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                if depth == "npy":
                    np.save(folder / "depth" / f"{k:06d}.npy", d)
                elif depth == "png":
                    cv2.imwrite(str(folder / "depth" / f"{k:06d}.png"), np.round(d * 1000).astype(np.uint16))
                if mask:
                    cv2.imwrite(str(folder / "mask" / f"{k:06d}.png"), m.astype(np.uint8) * 255)
                rgbs.append(rgb), depths.append(d), masks.append(m)
        truth[name] = dict(pwm=pwm, force=force, tension=tens, rgb=np.stack(rgbs), depth=np.stack(depths),
                           mask=np.stack(masks))
    return truth


def test_hand_written_folder_loads(tmp_path):
    truth = write_folder(tmp_path / "rec")
    ds = load_dataset(tmp_path / "rec")
    assert ds.names == ["a", "b", "c", "d", "e"]
    assert ds.meta["camera"]["K"].shape == (3, 3) and (ds.meta["camera"]["width"], ds.meta["camera"]["height"]) == (W, H)
    assert ds.meta["robot"]["length"] == 0.15
    assert ds.meta["split"] == {"train": ["a", "b", "c", "d"], "test": ["e"]}      # 80/20 by sorted name
    assert ds.meta["pwm_max"] == pytest.approx(max(t["pwm"].max() for t in truth.values()), rel=1e-6)
    seq = ds["c"]
    assert len(seq) == 3 and seq._cache == {}
    t = truth["c"]
    assert np.allclose(seq["pwm"], t["pwm"]) and np.allclose(seq["force"], t["force"])
    assert np.allclose(seq["tension"], t["tension"])
    assert np.array_equal(seq["rgb"], t["rgb"]) and seq["rgb"].dtype == np.uint8
    assert np.array_equal(seq["depth"], t["depth"]) and seq["depth"].dtype == np.float32
    assert np.array_equal(seq["mask"], t["mask"])
    assert seq["contact"].tolist() == [False, True, True]
    assert np.allclose(seq["time"], [0.0, 0.2, 0.4])
    assert "centreline" not in seq


def test_optional_parts(tmp_path):
    truth = write_folder(tmp_path / "rec", names=("x", "y"), depth="png", mask=False, contact_col=False,
                         tension=False, calib_extra={"pwm_max": 255, "plane": {"point": [0, 0, 0.14],
                                                                               "normal": [0, 0, -1], "friction": 0.4}})
    (tmp_path / "rec" / "split.json").write_text(json.dumps({"train": ["y"], "test": ["x"]}))
    ds = load_dataset(tmp_path / "rec")
    assert ds.meta["split"] == {"train": ["y"], "test": ["x"]} and ds.meta["pwm_max"] == 255
    assert ds.meta["plane"]["normal"].shape == (3,)
    seq = ds["x"]
    assert np.allclose(seq["depth"], truth["x"]["depth"], atol=6e-4)           # 16-bit millimetres
    assert "mask" not in seq and "tension" not in seq
    with pytest.raises(KeyError):
        seq["mask"]
    expected = np.linalg.norm(truth["x"]["force"], axis=1) > CONTACT_THRESHOLD
    assert seq["contact"].tolist() == expected.tolist()
    # backends fill in what the folder lacks
    ds2 = load_dataset(tmp_path / "rec", mask_backend=lambda rgb: rgb[..., 0] > 128)
    m = ds2["x"]["mask"]
    assert m.shape == (3, H, W) and np.array_equal(m, truth["x"]["rgb"][..., 0] > 128)


def test_bad_folders_give_clear_errors(tmp_path):
    write_folder(tmp_path / "rec", names=("a",))
    csv_path = tmp_path / "rec" / "sequences" / "a" / "frames.csv"
    text = csv_path.read_text().splitlines()
    csv_path.write_text("\n".join([text[0].replace("fy,", "")] + [r for r in text[1:]]))
    with pytest.raises(DatasetError, match="frames.csv"):
        load_dataset(tmp_path / "rec")
    write_folder(tmp_path / "rec2", names=("a",))
    (tmp_path / "rec2" / "sequences" / "a" / "rgb" / "000002.png").unlink()
    with pytest.raises(DatasetError, match="000002.png"):
        load_dataset(tmp_path / "rec2")
    write_folder(tmp_path / "rec3", names=("a",))
    (tmp_path / "rec3" / "calibration.json").write_text(json.dumps({"K": K}))
    with pytest.raises(DatasetError, match="missing keys"):
        load_dataset(tmp_path / "rec3")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="neither"):
        load_dataset(tmp_path / "empty")


def test_export_round_trip(tmp_path):
    src = generate_dataset(tmp_path / "tb", n_sequences=2, n_frames=3, seed=2, width=32, height=24,
                           backend="serial", progress=False)
    ds = load_dataset(src)
    out = write_recorded(ds, tmp_path / "rec")
    back = load_dataset(out)
    assert back.names == ds.names and back.meta["split"] == ds.meta["split"]
    assert np.allclose(back.meta["camera"]["K"], ds.meta["camera"]["K"])
    assert np.allclose(back.meta["plane"]["normal"], ds.meta["plane"]["normal"])
    for a, b in zip(ds, back):
        for k in ("pwm", "force", "tension", "time"):
            assert np.allclose(a[k], b[k], rtol=1e-8, atol=1e-9), k
        assert np.array_equal(a["contact"], b["contact"])
        assert np.array_equal(a["rgb"], b["rgb"]) and np.array_equal(a["mask"], b["mask"])
        assert np.array_equal(a["depth"], b["depth"])
