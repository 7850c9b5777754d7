"""compare.run refuses bad --out, --threads, --epochs and --checkpoint before any compute (the dataset
given here does not even exist: every case must fail before it is looked at), with a message, not a traceback.
"""
import os

import numpy as np
import pytest
import torch

import learned
from compare.run import _OutLock, main
from learned.checkpoint import load_checkpoint, save_checkpoint
from learned.tiny import tiny_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    root = tmp_path_factory.mktemp("cmp")
    ds = tiny_dataset(2, frames=6, height=16, width=16)
    return learned.train_model("scalexnet", ds, epochs=1, out_dir=root, config="small", progress=False, batch_size=8)


def _fails(capsys, argv, *fragments):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2, err
    for f in fragments:
        assert f in err, (f, err)
    assert "Traceback" not in err


def _args(tmp_path, *extra, methods="scalexnet"):
    return ["--methods", methods, "--data", str(tmp_path / "no-such-dataset"), "--no-progress",
            "--out", str(tmp_path / "out"), *extra]


def test_checkpoint_of_another_network_is_refused(ckpt, tmp_path, capsys):
    _fails(capsys, _args(tmp_path, "--checkpoint", f"mcalexnet={ckpt}", methods="mcalexnet"),
           "--checkpoint mcalexnet=", "holds model 'scalexnet', not 'mcalexnet'")


def test_corrupt_or_nan_checkpoints_are_refused(ckpt, tmp_path, capsys):
    data = bytearray(ckpt.read_bytes())
    data[len(data) // 2:len(data) // 2 + 256] = bytes(256)
    (tmp_path / "bad.pt").write_bytes(bytes(data))
    _fails(capsys, _args(tmp_path, "--checkpoint", str(tmp_path / "bad.pt")), "bad.pt")
    c = load_checkpoint(ckpt)
    first = next(iter(c["state"]))
    c["state"][first] = c["state"][first] * np.nan
    save_checkpoint(tmp_path / "nan.pt", c)
    _fails(capsys, _args(tmp_path, "--checkpoint", f"scalexnet={tmp_path / 'nan.pt'}"), "non-finite weights")


@pytest.mark.parametrize("extra, fragment", [(["--threads", "0"], "--threads"), (["--threads", "100000"], "--threads"),
                                             (["--epochs", "0"], "--epochs"), (["--seed", "-1"], "--seed"),
                                             (["--patience", "-1"], "--patience"),
                                             (["--train-workers", "-1"], "--train-workers"),
                                             (["--threads", "2", "--train-workers", "3"], "--train-workers")])
def test_bad_numbers_are_refused(tmp_path, capsys, extra, fragment):
    _fails(capsys, _args(tmp_path, *extra), fragment)


def test_out_that_is_a_file_or_cannot_be_created_is_refused(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    _fails(capsys, ["--methods", "pcc", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "file")],
           "not a folder")
    _fails(capsys, ["--methods", "pcc", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "file" / "sub")],
           "cannot be written")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_is_refused(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        _fails(capsys, ["--methods", "pcc", "--data", str(tmp_path / "none"), "--out", str(ro)], "cannot be written")
    finally:
        ro.chmod(0o755)


def test_out_in_use_by_another_run_is_refused_and_released_after(tmp_path, capsys):
    out = tmp_path / "out"
    held = _OutLock(out)
    try:
        _fails(capsys, ["--methods", "pcc", "--data", str(tmp_path / "none"), "--out", str(out)],
               "in use by another compare.run", f"pid {os.getpid()}")
    finally:
        held.release()
    # a failing run releases the folder: the next claim succeeds
    _fails(capsys, ["--methods", "pcc", "--data", str(tmp_path / "none"), "--out", str(out)], "--data")
    _OutLock(out).release()


def test_a_stale_lock_file_of_a_dead_run_does_not_block(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / _OutLock.NAME).write_text("pid 999999, started 2000-01-01T00:00:00\n")
    lock = _OutLock(out)
    assert str(os.getpid()) in (out / _OutLock.NAME).read_text()
    lock.release()


@pytest.mark.parametrize("module, argv, fragment", [
    ("learned.train", ["--model", "scalexnet", "--out", "OUT", "--threads", "0"], "--threads"),
    ("learned.train", ["--model", "scalexnet", "--out", "OUT", "--batch-size", "0"], "--batch-size"),
    ("learned.train", ["--model", "scalexnet", "--out", "OUT", "--epochs", "-1"], "--epochs"),
    ("learned.evaluate", ["--out", "OUT", "--threads", "0"], "--threads"),
    ("compare.ablation", ["--out", "OUT", "--seeds", "-1"], "--seeds"),
    ("compare.ablation", ["--out", "OUT", "--patience", "-1"], "--patience"),
    ("shape.train_segmentation", ["--threads", "0"], "--threads"),
    ("shape.train_segmentation", ["--lr", "nan"], "--lr"),
])
def test_other_command_lines_refuse_zero_threads_and_counts(tmp_path, capsys, module, argv, fragment):
    import importlib
    mod = importlib.import_module(module)
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    with pytest.raises(SystemExit) as e:
        mod.main(argv)
    assert e.value.code == 2 and fragment in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_out_inside_the_dataset_is_refused(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    for out in (data, data / "results"):
        _fails(capsys, ["--methods", "pcc", "--data", str(data), "--out", str(out)], "inside --data")
    assert list(data.iterdir()) == []
