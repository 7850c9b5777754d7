"""Fuzz corpus of hostile and damaged checkpoints: nothing in a checkpoint runs, damaged weights are refused
by their digest, non-finite weights and another network's checkpoint are refused, resume refuses a corrupt
checkpoint naming the file. A file either fails with a CheckpointError or loads exactly what was saved.
"""
import os
import re
import zipfile

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import learned
from learned.checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint, save_checkpoint
from learned.tiny import tiny_dataset

torch.set_num_threads(1)
TINY = dict(config="small", progress=False, batch_size=8)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("ck")
    ds = tiny_dataset(2, frames=6, height=16, width=16)
    path = learned.train_model("scalexnet", ds, epochs=1, out_dir=root / "run", **TINY)
    return {"path": path, "ds": ds, "ckpt": load_checkpoint(path), "bytes": path.read_bytes()}


def _edit(trained, tmp_path, change, name="scalexnet.pt"):
    """A copy of the checkpoint with ``change(dict)`` applied, written by save_checkpoint (a valid digest)."""
    ckpt = {k: v for k, v in load_checkpoint(trained["path"]).items()}
    change(ckpt)
    return save_checkpoint(tmp_path / name, ckpt)


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_checkpoint_cannot_run_code(trained, tmp_path):
    marker = tmp_path / "PWNED"
    evil = dict(trained["ckpt"], extra=_Payload(marker))
    torch.save(evil, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match=r"evil.pt.*not a safe.*system"):
        learned.load_predictor(tmp_path / "evil.pt")
    assert not marker.exists()


def test_corrupted_weight_bytes_are_refused_by_the_digest(trained, tmp_path):
    state = trained["ckpt"]["state"]
    key = max(state, key=lambda k: state[k].numel())               # the largest weight tensor
    raw = state[key].contiguous().numpy().tobytes()
    data = bytearray(trained["bytes"])
    i = data.index(raw[:64]) + 128                                 # inside its stored bytes
    data[i:i + 256] = bytes((b ^ 0xA5) for b in data[i:i + 256])
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"bad.pt.*(corrupt|not a readable)"):
        learned.load_predictor(bad)


def test_a_hand_edited_checkpoint_is_called_changed_not_only_damaged(trained, tmp_path):
    ckpt = {k: v for k, v in load_checkpoint(trained["path"]).items()}
    ckpt["epoch"] = int(ckpt["epoch"]) + 1                         # edited, digest left as it was
    torch.save(ckpt, tmp_path / "edited.pt")
    with pytest.raises(CheckpointError, match=r"edited.pt.*changed after saving.*edited by hand"):
        learned.load_predictor(tmp_path / "edited.pt")


def test_truncated_junk_and_empty_files_are_refused(trained, tmp_path):
    for name, content, why in (("half.pt", trained["bytes"][: len(trained["bytes"]) // 2], "corrupt or truncated"),
                               ("junk.pt", b"\x80\x04junk", "corrupt or truncated"),
                               ("empty.pt", b"", "empty \\(0 bytes\\)"),
                               ("text.pt", b"hello", "holds text starting b'hello'"),
                               ("numbers.pt", b"101\n", "holds text starting"),
                               ("zeros.pt", bytes(100), "holds binary data")):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(CheckpointError, match=name) as e:
            learned.load_checkpoint(tmp_path / name)
        assert re.search(why, str(e.value)), str(e.value)
        assert not re.search(r": (\d+|EOFError)$", str(e.value)), str(e.value)   # never a bare key or class
    with pytest.raises(CheckpointError, match="does not exist"):
        learned.load_checkpoint(tmp_path)                         # a folder


@pytest.mark.parametrize("change, match", [
    (lambda c: c["state"].__setitem__(next(iter(c["state"])), c["state"][next(iter(c["state"]))] * np.nan),
     "non-finite weights"),
    (lambda c: c["state"].__setitem__(next(iter(c["state"])), c["state"][next(iter(c["state"]))] + np.inf),
     "non-finite weights"),
    (lambda c: c.update(name="mcalexnet"), "spec"),
    (lambda c: c.update(name="alexnet"), "unknown model"),
    (lambda c: c["spec"].update(views=["rgb", "depth"]), "spec"),
    (lambda c: c.update(config={**c["config"], "image_size": 0}), "invalid config"),
    (lambda c: c.update(config={**c["config"], "no_such_field": 1}), "invalid config"),
    (lambda c: c["normalisation"].update(out_std=[0.0, 1.0, 1.0]), "normalisation 'out_std'"),
    (lambda c: c["normalisation"].update(rgb_mean=[np.nan] * 3), "normalisation 'rgb_mean'"),
    (lambda c: c.update(epoch=-1), "epoch"),
    (lambda c: c.pop("normalisation"), "lacks fields"),
    (lambda c: c.update(state={"a": "not a tensor"}), "dict of tensors"),
])
def test_inconsistent_checkpoints_are_refused(trained, tmp_path, change, match):
    path = _edit(trained, tmp_path, change)
    with pytest.raises(CheckpointError, match=match) as e:
        learned.load_predictor(path)
    assert str(path) in str(e.value)


def test_weights_that_do_not_fit_the_network_are_refused(trained, tmp_path):
    def drop(c):
        c["state"].pop(next(iter(c["state"])))
    path = _edit(trained, tmp_path, drop)
    with pytest.raises(CheckpointError, match=r"do not fit the 'scalexnet' network"):
        learned.load_predictor(path)


def test_old_format_and_foreign_dicts_are_refused(trained, tmp_path):
    old = {k: v for k, v in trained["ckpt"].items() if k != "digest"}
    old["format"] = "softforce-learned-v1"
    torch.save(old, tmp_path / "v1.pt")
    with pytest.raises(CheckpointError, match="old format"):
        learned.load_checkpoint(tmp_path / "v1.pt")
    torch.save({"hello": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a learned checkpoint"):
        learned.load_checkpoint(tmp_path / "other.pt")
    torch.save(dict(trained["ckpt"], digest="0" * 64), tmp_path / "digest.pt")
    with pytest.raises(CheckpointError, match="corrupt"):
        learned.load_checkpoint(tmp_path / "digest.pt")


def test_another_networks_checkpoint_is_refused(trained):
    with pytest.raises(CheckpointError, match="holds model 'scalexnet', not 'mcalexnet'"):
        learned.load_predictor(trained["path"], expected_name="mcalexnet")


def test_resume_refuses_a_corrupt_checkpoint_naming_it(trained, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    data = bytearray(trained["bytes"])
    data[len(data) // 2:len(data) // 2 + 256] = bytes(256)
    (run / "scalexnet.pt").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"scalexnet.pt"):
        learned.train_model("scalexnet", trained["ds"], epochs=2, out_dir=run, **TINY)


def test_resume_refuses_a_non_finite_optimiser_state(trained, tmp_path):
    def poison(c):
        st_ = next(iter(c["optimizer"]["state"].values()))
        st_["exp_avg"] = st_["exp_avg"] * np.nan
    _edit(trained, tmp_path / "run", poison)
    with pytest.raises(CheckpointError, match="non-finite optimiser state"):
        learned.train_model("scalexnet", trained["ds"], epochs=2, out_dir=tmp_path / "run", **TINY)


def test_training_that_diverges_stops_with_a_message(tmp_path):
    ds = tiny_dataset(3, frames=12, height=16, width=16)
    with pytest.raises(ValueError, match=r"training loss became (nan|inf) in epoch"):
        learned.train_model("scalexnet", ds, epochs=3, out_dir=tmp_path, lr=1e3, **TINY)
    with pytest.raises(ValueError, match="non-finite values"):
        ds[0]._arrays["force"] = ds[0]["force"] * np.nan          # NaN targets are refused before training
        learned.train_model("scalexnet", ds, epochs=1, out_dir=tmp_path / "nan", **TINY)


def test_a_saved_checkpoint_round_trips_exactly(trained, tmp_path):
    path = _edit(trained, tmp_path, lambda c: None)
    again = load_checkpoint(path)
    for k, v in trained["ckpt"]["state"].items():
        assert torch.equal(again["state"][k], v)
    model = model_from_checkpoint(again)
    assert zipfile.is_zipfile(path) and model.name == "scalexnet"


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 0.999), length=st.integers(1, 256), seed=st.integers(0, 2**32 - 1))
def test_random_damage_is_refused_or_changes_nothing(trained, tmp_path_factory, where, length, seed):
    data = bytearray(trained["bytes"])
    i = int(where * len(data))
    data[i:i + length] = np.random.default_rng(seed).integers(0, 256, len(data[i:i + length]),
                                                               dtype=np.uint8).tobytes()
    path = tmp_path_factory.mktemp("dmg") / "c.pt"
    path.write_bytes(bytes(data))
    try:
        got = load_checkpoint(path)
    except CheckpointError as e:
        assert str(path) in str(e)
        return
    assert got["digest"] == trained["ckpt"]["digest"]              # only padding was hit: the same content
    for k, v in trained["ckpt"]["state"].items():
        assert torch.equal(got["state"][k], v)


def test_out_dir_that_cannot_be_written_is_refused_before_training(trained, tmp_path):
    (tmp_path / "file").write_text("x")
    for bad in (tmp_path / "file", tmp_path / "file" / "sub"):
        with pytest.raises(ValueError, match="out_dir"):
            learned.train_model("scalexnet", trained["ds"], epochs=1, out_dir=bad, **TINY)


def test_segmentation_weights_are_verified(tmp_path):
    from shape.fcn import FCN, load_fcn, save_fcn
    torch.manual_seed(0)
    model = FCN(width=4, depth=2)
    save_fcn(model, tmp_path / "w.pt")
    assert all(torch.equal(a, b) for a, b in zip(load_fcn(tmp_path / "w.pt").state_dict().values(),
                                                  model.state_dict().values()))
    blob = torch.load(tmp_path / "w.pt", weights_only=True)
    key = next(iter(blob["state_dict"]))
    blob["state_dict"][key] = blob["state_dict"][key] + 1e-3                 # damaged weights, old digest
    torch.save(blob, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="corrupt"):
        load_fcn(tmp_path / "bad.pt")
    blob["state_dict"][key] = blob["state_dict"][key] * np.nan
    blob.pop("digest")
    torch.save(blob, tmp_path / "nan.pt")
    with pytest.raises(ValueError, match="non-finite"):
        load_fcn(tmp_path / "nan.pt")
    torch.save({"config": {"width": 10**6, "depth": 40}, "state_dict": {}}, tmp_path / "huge.pt")
    with pytest.raises(ValueError, match="width"):
        load_fcn(tmp_path / "huge.pt")
    torch.save({"config": {"width": 4}, "state_dict": {}, "x": _Payload(tmp_path / "PWNED")}, tmp_path / "evil.pt")
    with pytest.raises(ValueError, match="plain-data"):
        load_fcn(tmp_path / "evil.pt")
    assert not (tmp_path / "PWNED").exists()


def test_network_inputs_in_user_terms():
    model = learned.build_model("mcalexpwmnet", config="small")
    B, T, S = 1, 2, 32
    ok = dict(rgb=torch.rand(B, T, 3, S, S), depth=torch.rand(B, T, 1, S, S), mask=torch.rand(B, T, 1, S, S),
              pwm=torch.rand(B, T, 4))
    for change, match in ((dict(rgb=ok["rgb"].numpy()), "torch.Tensor"), (dict(rgb=None), "rgb must be"),
                          (dict(pwm=torch.full((B, T, 4), float("nan"))), "pwm must be finite"),
                          (dict(depth=torch.rand(B, T + 1, 1, S, S)), "depth must be")):
        with pytest.raises(ValueError, match=match):
            model(**{**ok, **change})
    for cfg, match in (({"image_size": 10**6}, "image_size must be from 32 to 2048"), ({"lr": float("nan")}, "lr"),
                       ({"lr": 1e9}, "lr"), ({"dropout": 1.5}, "dropout")):
        with pytest.raises(ValueError, match=match):
            learned.build_model("scalexnet", config={**learned.CONFIGS["small"].to_dict(), **cfg})
