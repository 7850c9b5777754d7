"""Dataset files: interface, determinism, resume after interruption, corrupt files, bad input, default."""
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import rigdata
import testbed
from testbed import DatasetError, generate_dataset, load_dataset
from testbed.generate import main as generate_main

SIZE = dict(width=32, height=24)
KEYS = ("rgb", "depth", "mask", "pwm", "tension", "force", "contact", "centreline", "time")


def _gen(path, n=3, frames=4, seed=0, **kw):
    kw.setdefault("backend", "serial")
    return generate_dataset(path, n_sequences=n, n_frames=frames, seed=seed, progress=False, **SIZE, **kw)


def _arrays(ds):
    return {(s.name, k): s[k] for s in ds for k in s.keys()}


def _same(a, b):
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return _gen(tmp_path_factory.mktemp("tb") / "small", n=5, frames=4, seed=11)


def test_interface_and_meta(small):
    ds = load_dataset(small)
    assert len(ds) == 5 and ds.names == sorted(ds.names)
    m = ds.meta
    robot = testbed.Rig().tendon_robot().__class__(**m["robot"])          # TendonRobot kwargs
    assert robot.length == pytest.approx(0.15) and robot.gravity == (0.0, 0.0, 9.81)
    assert m["camera"]["K"].shape == (3, 3) and m["camera"]["R_CB"].shape == (3, 3)
    assert m["camera"]["t_CB"].shape == (3,) and (m["camera"]["width"], m["camera"]["height"]) == (32, 24)
    assert np.linalg.norm(m["plane"]["normal"]) == pytest.approx(1.0) and m["plane"]["friction"] >= 0
    assert m["pwm_max"] > 0 and m["seed"] == 11 and m["generator_version"] == testbed.GENERATOR_VERSION
    assert "capstan_mu" in m["actuation"]
    train, test = m["split"]["train"], m["split"]["test"]
    assert len(test) == 1 and len(train) == 4 and sorted(train + test) == ds.names
    assert [s.name for s in ds.split("test")] == test
    seq = ds[0]
    assert seq.name == ds.names[0] and ds[seq.name].name == seq.name and len(seq) == 4
    for k in KEYS:
        assert seq[k].shape[0] == 4
    assert seq["rgb"].shape == (4, 24, 32, 3) and seq["rgb"].dtype == np.uint8
    assert seq["depth"].dtype == np.float32 and seq["mask"].dtype == bool
    assert seq["centreline"].shape == (4, 41, 3) and seq["force"].shape == (4, 3)
    assert seq["depth_relative"].dtype == np.float32 and seq["mask_noisy"].dtype == bool
    assert [s.name for s in ds] == ds.names
    with pytest.raises(KeyError):
        ds["nope"]
    with pytest.raises(ValueError):
        ds.split("validation")


def test_sequences_are_read_lazily(small):
    seq = load_dataset(small)[1]
    assert seq._cache == {}
    f = seq["force"]
    assert list(seq._cache) == ["force"]
    assert seq["force"] is f
    one = seq.read("rgb", 2)
    assert one.shape == (24, 32, 3) and "rgb" not in seq._cache
    assert np.array_equal(one, seq["rgb"][2])


def test_deterministic_from_seed(small, tmp_path):
    again = _arrays(load_dataset(_gen(tmp_path / "again", n=5, frames=4, seed=11)))
    assert _same(_arrays(load_dataset(small)), again)
    other = _arrays(load_dataset(_gen(tmp_path / "other", n=2, frames=4, seed=12)))
    assert not np.array_equal(other[("seq_00000", "pwm")], again[("seq_00000", "pwm")])


def test_multiprocessing_matches_serial(small, tmp_path):
    par = _gen(tmp_path / "par", n=5, frames=4, seed=11, backend="multiprocessing", workers=2)
    assert _same(_arrays(load_dataset(small)), _arrays(load_dataset(par)))


def test_resume_after_kill_loses_at_most_one_sequence(tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "testbed.generate", "--out", str(out), "--sequences", "12", "--frames", "3",
           "--seed", "4", "--size", "32x24", "--backend", "serial", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while len(list(out.glob("seq_*.h5"))) < 2 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert proc.poll() is None, "generation finished before it could be interrupted"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    done = sorted(out.glob("seq_*.h5"))
    assert 2 <= len(done) < 12
    for p in done:                                     # whatever has its final name is complete
        rigdata.storage.open_sequence(p).close()
    with pytest.raises(DatasetError, match="incomplete"):
        load_dataset(out)
    mtimes = {p.name: p.stat().st_mtime_ns for p in done}
    generate_dataset(out, n_sequences=12, n_frames=3, seed=4, progress=False, backend="serial", **SIZE)
    assert not list(out.glob(".*.tmp"))
    assert all((out / n).stat().st_mtime_ns == t for n, t in mtimes.items())      # not regenerated
    fresh = _gen(tmp_path / "fresh", n=12, frames=3, seed=4)
    assert _same(_arrays(load_dataset(out)), _arrays(load_dataset(fresh)))


def test_truncated_and_corrupt_files_give_clear_errors(small, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(small, bad)
    target = bad / "seq_00001.h5"
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="seq_00001.h5"):
        load_dataset(bad)
    # flipped bytes inside the data: reading fails loudly (checksums), never silently
    target.write_bytes(data)
    buf = bytearray(data)
    for frac in (0.3, 0.5, 0.7, 0.9):
        i = int(frac * len(buf))
        buf[i:i + 32] = bytes(255 - b for b in buf[i:i + 32])
    target.write_bytes(bytes(buf))
    with pytest.raises(DatasetError, match="seq_00001.h5"):
        seq = load_dataset(bad)["seq_00001"]
        for k in seq.keys():
            seq[k]
    (bad / "meta.json").write_text('{"format": "softforce-testbed", "names": [')
    with pytest.raises(DatasetError, match="meta.json"):
        load_dataset(bad)
    with pytest.raises(DatasetError, match="not found"):
        load_dataset(tmp_path / "missing")


def test_resume_regenerates_a_corrupt_file(small, tmp_path):
    d = tmp_path / "fix"
    shutil.copytree(small, d)
    good = (d / "seq_00002.h5").read_bytes()
    (d / "seq_00002.h5").write_bytes(good[:1000])
    generate_dataset(d, n_sequences=5, n_frames=4, seed=11, progress=False, backend="serial", **SIZE)
    assert _same(_arrays(load_dataset(d)), _arrays(load_dataset(small)))


def test_resume_with_other_parameters_is_refused(small, tmp_path):
    d = tmp_path / "other"
    shutil.copytree(small, d)
    with pytest.raises(ValueError, match="n_frames"):
        generate_dataset(d, n_sequences=5, n_frames=6, seed=11, progress=False, backend="serial", **SIZE)


@pytest.mark.parametrize("kw, match", [(dict(n_frames=0), "n_frames"), (dict(n_sequences=0), "n_sequences"),
                                       (dict(seed=-1), "seed")])
def test_bad_generation_parameters(tmp_path, kw, match):
    args = dict(n_sequences=1, n_frames=2, seed=0)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        generate_dataset(tmp_path / "x", progress=False, **args)


def test_cli_rejects_bad_input_with_a_message(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        generate_main(["--out", str(tmp_path / "c"), "--frames", "0"])
    assert e.value.code == 2 and "n_frames" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        generate_main(["--out", str(tmp_path / "c"), "--size", "tiny"])


def test_bad_rig_rejected_by_generator(tmp_path):
    with pytest.raises(ValueError, match="friction"):
        generate_dataset(tmp_path / "r", n_sequences=1, n_frames=2, rig=testbed.Rig(friction=-1.0), progress=False)


def test_default_dataset_is_generated_once_and_cached(tmp_path, monkeypatch):
    from testbed import default as default_mod
    monkeypatch.setitem(default_mod.QUICK_CONFIG, "n_sequences", 2)
    monkeypatch.setitem(default_mod.QUICK_CONFIG, "n_frames", 2)
    monkeypatch.setenv("SOFTFORCE_CACHE", str(tmp_path / "cache"))
    assert testbed.cache_root() == tmp_path / "cache"
    path = testbed.default_dataset(quick=True, progress=False)
    assert Path(path).parent == tmp_path / "cache"
    ds = load_dataset(path)
    assert len(ds) == 2 and ds.meta["complete"]
    t = (Path(path) / "seq_00000.h5").stat().st_mtime_ns
    assert testbed.default_dataset(quick=True, progress=False) == path
    assert (Path(path) / "seq_00000.h5").stat().st_mtime_ns == t
    assert testbed.default_dataset(quick=True, root=tmp_path / "elsewhere", progress=False).parent == \
        tmp_path / "elsewhere"
