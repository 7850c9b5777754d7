"""Recorded folders in the encodings real rigs store: relative depth (8-/16-bit PNG, float .npy), segment images
(0/255, 0/1, label, colour), the validation of a mismatched depth kind, and the export command."""
import json
import warnings

import cv2
import numpy as np
import pytest

import testbed
from testbed import DatasetError, load_dataset, write_recorded
from rigdata.encodings import COLOUR_ROD, LABEL_ROD, normalise_per_frame
from testbed.export import main as export_main


@pytest.fixture(scope="module")
def tb(make_tiny_testbed):
    return load_dataset(make_tiny_testbed(3, 6))


@pytest.mark.parametrize("enc, tol", [("relative8", 0.5 / 255), ("relative16", 0.5 / 65535), ("relative-npy", 0.0)])
def test_relative_depth_loads_as_stored_never_as_metres(tb, tmp_path, enc, tol):
    out = write_recorded(tb, tmp_path / enc, depth=enc)
    ds = load_dataset(out)
    assert ds.meta["depth_kind"] == "relative_inverse"
    for a, b in zip(tb, ds):
        assert "depth" not in b.keys() and "depth_relative" in b.keys()
        with pytest.raises(KeyError):
            b["depth"]
        want = a["depth_relative"] if enc == "relative-npy" else np.stack(
            [normalise_per_frame(r) for r in a["depth_relative"]])
        got = b["depth_relative"]
        assert got.dtype == np.float32 and got.shape == want.shape
        assert np.max(np.abs(got - want)) <= tol + 1e-6
        if enc != "relative-npy":
            assert got.min() == 0.0 and got.max() == 1.0          # per-frame min-max normalisation
    assert json.loads((out / "export.json").read_text())["depth"]["source"].startswith("the dataset's monocular")


def test_metric_folders_declare_metric(tb, tmp_path):
    out = write_recorded(tb, tmp_path / "m", depth="metric-png")
    ds = load_dataset(out)
    assert ds.meta["depth_kind"] == "metric" and "depth_relative" not in ds[0].keys()
    assert np.allclose(ds[0]["depth"], tb[0]["depth"], atol=6e-4)


@pytest.mark.parametrize("enc", ["255", "01", "label", "colour"])
def test_segment_images_of_every_encoding_give_the_mask(tb, tmp_path, enc):
    out = write_recorded(tb, tmp_path / enc, mask="noisy", mask_encoding=enc)
    calib = json.loads((out / "calibration.json").read_text())
    assert calib.get("mask_label") == {"label": LABEL_ROD, "colour": list(COLOUR_ROD)}.get(enc)
    img = cv2.imread(str(out / "sequences" / tb.names[0] / "mask" / "000000.png"), cv2.IMREAD_UNCHANGED)
    if enc == "label":
        assert set(np.unique(img)) == {0, 1, LABEL_ROD}           # a second class: not just "non-zero"
    ds = load_dataset(out)
    for a, b in zip(tb, ds):
        assert np.array_equal(b["mask"], a["mask_noisy"])


def test_palette_label_image_reads_its_indices(tb, tmp_path):
    from PIL import Image
    out = write_recorded(tb, tmp_path / "pal", mask_encoding="label")
    for path in (out / "sequences").glob("*/mask/*.png"):
        idx = np.asarray(Image.open(path))
        im = Image.fromarray(idx, mode="L").convert("P")
        im.putpalette([0, 0, 0, 9, 9, 9, 0, 0, 0, 255, 0, 0] + [0] * (256 * 3 - 12))
        im.save(path)
    ds = load_dataset(out)
    assert np.array_equal(ds[0]["mask"], tb[0]["mask"])


def test_label_image_without_mask_label_is_refused_saying_so(tb, tmp_path):
    out = write_recorded(tb, tmp_path / "lab", mask_encoding="label")
    calib = json.loads((out / "calibration.json").read_text())
    del calib["mask_label"]
    (out / "calibration.json").write_text(json.dumps(calib))
    with pytest.raises(DatasetError, match='label image: declare the rod.s label as "mask_label"'):
        load_dataset(out)
    calib["mask_label"] = 7                                       # a label no pixel carries
    (out / "calibration.json").write_text(json.dumps(calib))
    with pytest.raises(DatasetError, match="no pixel .* carries mask_label 7"):
        load_dataset(out)


def _problems(err: DatasetError) -> list:
    return [line for line in str(err).splitlines() if line.startswith("  - ")]


def test_relative_depth_declared_metric_is_refused_once_naming_the_kind(tb, tmp_path):
    for enc in ("relative8", "relative16"):
        out = write_recorded(tb, tmp_path / enc, depth=enc)
        calib = json.loads((out / "calibration.json").read_text())
        del calib["depth_kind"]                                   # the default: metric
        (out / "calibration.json").write_text(json.dumps(calib))
        with pytest.raises(DatasetError) as e:
            load_dataset(out)
        lines = _problems(e.value)
        assert len(lines) == 1, str(e.value)
        assert '"depth_kind": "relative_inverse"' in lines[0]
        if enc == "relative8":                                     # every frame's file: once, with the count
            assert f"{len(tb) * len(tb[0]) - 1} more alike: {len(tb) * len(tb[0])} in all, in {len(tb)} sequences" \
                in lines[0]


def test_metric_depth_declared_relative_is_refused_once_naming_the_kind(tb, tmp_path):
    out = write_recorded(tb, tmp_path / "m", depth="metric")
    calib = json.loads((out / "calibration.json").read_text())
    calib["depth_kind"] = "relative_inverse"
    (out / "calibration.json").write_text(json.dumps(calib))
    with pytest.raises(DatasetError) as e:
        load_dataset(out)
    lines = _problems(e.value)
    assert len(lines) == 1 and '"depth_kind": "metric"' in lines[0] and "plate's distance in metres" in lines[0]


def test_export_command_writes_and_says_what(tb, tmp_path, capsys):
    src = tb.root
    assert export_main(["--data", str(src), "--out", str(tmp_path / "e"), "--depth", "relative16",
                        "--mask", "noisy", "--mask-encoding", "01", "--no-centreline"]) == 0
    said = capsys.readouterr().out
    assert "relative16 (depth_kind relative_inverse)" in said and "FCN-like noisy masks" in said
    rep = json.loads((tmp_path / "e" / "export.json").read_text())
    assert rep["depth"]["encoding"] == "relative16" and rep["mask"]["view"] == "noisy" and not rep["centreline"]
    ds = load_dataset(tmp_path / "e")
    assert "centreline" not in ds[0].keys() and np.array_equal(ds[0]["mask"], tb[0]["mask_noisy"])
    # a relative folder cannot be exported as metric depth; the model turns metric depth into relative
    assert export_main(["--data", str(tmp_path / "e"), "--out", str(tmp_path / "f"), "--depth", "metric"]) == 2
    assert "no metric depth" in capsys.readouterr().err
    assert export_main(["--data", str(src), "--out", str(tmp_path / "g"), "--depth", "relative8",
                        "--relative-from", "model", "--seed", "4"]) == 0
    assert "MonocularDepthModel" in capsys.readouterr().out
    assert export_main(["--data", str(src), "--out", str(tmp_path / "g"), "--depth", "metric"]) == 2


def test_second_source_relative_depth_aligns_to_metres_on_the_rod(tmp_path):
    """The second-source depth-network model (edge blur, non-linear monotone map, smooth warp, per-frame
    normalisation to 8 bits) aligned by shape.align_relative_depth on the rig's plate and base recovers the
    rod's metric depth: median error on the rod's interior under 3 mm in every frame (0.25-0.3 m away)."""
    import shape
    from softforce.reconstruction import alignment_anchors
    from testbed.second_source import write_rig
    write_rig(tmp_path / "m", "flat320", n_sequences=1, n_frames=3, seed=3)
    write_rig(tmp_path / "r", "flat320", n_sequences=1, n_frames=3, seed=3, depth="relative8")
    with warnings.catch_warnings():
        warnings.simplefilter("error")         # second_source is a declared calibration key: no warning
        met, rel = load_dataset(tmp_path / "m"), load_dataset(tmp_path / "r")
    assert rel.meta["depth_kind"] == "relative_inverse"
    anchors = alignment_anchors(rel.meta)
    z, m, r = met[0]["depth"], met[0]["mask"], rel[0]["depth_relative"]
    assert np.array_equal(rel[0]["mask"], m)
    for k in range(len(r)):
        za = shape.align_relative_depth(r[k], m[k], **anchors)
        inner = cv2.erode(m[k].astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        err = np.abs(za - z[k])[inner]
        assert np.median(err) < 3e-3, np.median(err)


@pytest.mark.slow                 # a second-source rig written and compare.run on it, end to end
def test_compare_runs_on_a_relative_depth_rig(tmp_path):
    """compare.run on a second-source rig written with 8-bit relative depth: the default views align it (no
    metric depth anywhere), Cosserat estimates every test frame, the metric-depth diagnostic is skipped with
    the reason. (Tiny: 5 x 6 frames at 320x240, so the calibration is rough; the error bound is loose.)"""
    from compare.run import main
    from testbed.second_source import write_rig
    write_rig(tmp_path / "r", "flat320", n_sequences=5, n_frames=6, seed=5, depth="relative8")
    out = tmp_path / "out"
    assert main(["--methods", "cosserat,cosserat-metric", "--data", str(tmp_path / "r"), "--quick", "--out",
                 str(out), "--no-progress"]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["records"]["cosserat"]["views"]["label"] == "stored+relative"
    assert "relative inverse depth" in man["methods"]["cosserat-metric"]["skipped"]
    assert man["methods"]["cosserat"]["n_valid"] == man["methods"]["cosserat"]["n_frames_total"] == 6
    import csv
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [r["method"] for r in rows] == ["cosserat"]
    assert float(rows[0]["mre_fc"]) < 30.0              # measured 13.0 % (the same rig in metric depth: 14.6 %)
