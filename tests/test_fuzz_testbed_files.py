"""Fuzz corpus of damaged testbed HDF5 folders and hostile generator arguments: resume verifies data, not
headers; `python -m testbed.generate --out DIR` alone resumes; bad sizes and counts are refused naming the
memory they would take; folders that are not ours are never written into.
"""
import json
import shutil

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import testbed
from rigdata import storage
from testbed import DatasetError, generate_dataset, load_dataset
from testbed import generate as gen

ARGS = dict(n_sequences=2, n_frames=3, seed=5, width=32, height=24)


def _gen(path, **kw):
    return generate_dataset(path, progress=False, **{"backend": "serial", **ARGS, **kw})


def _arrays(path):
    return {(s.name, k): s[k] for s in load_dataset(path) for k in s.keys()}


def _same(a, b):
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    return _gen(tmp_path_factory.mktemp("tb") / "made")


@pytest.fixture
def copy(made, tmp_path):
    d = tmp_path / "ds"
    shutil.copytree(made, d)
    return d


def _damage_chunk(path, key="rgb", chunk=1, n=64):
    """Overwrite n bytes inside one stored chunk of an array: headers and metadata stay intact."""
    with h5py.File(path, "r") as f:
        info = f[key].id.get_chunk_info(chunk)
    data = bytearray(path.read_bytes())
    i = info.byte_offset + min(16, info.size // 4)
    data[i:i + n] = bytes((b ^ 0x5A) for b in data[i:i + n])
    path.write_bytes(bytes(data))


def test_meta_records_arguments_and_checksums(made):
    meta = json.loads((made / "meta.json").read_text())
    assert meta["generation"] == {"n_sequences": 2, "n_frames": 3, "seed": 5, "width": 32, "height": 24,
                                  "degraded": True, "default_rig": True}
    assert meta["complete"] and sorted(meta["checksums"]) == ["seq_00000", "seq_00001"]
    assert meta["checksums"]["seq_00001"] == storage.file_sha256(made / "seq_00001.h5")


def test_garbage_in_the_data_area_is_caught_at_load_and_regenerated_on_resume(made, copy):
    _damage_chunk(copy / "seq_00001.h5")
    storage.open_sequence(copy / "seq_00001.h5").close()        # the header is intact ...
    with pytest.raises(DatasetError, match=r"seq_00001.h5.*SHA-256.*python -m testbed.generate --out"):
        load_dataset(copy)                                       # ... the loader still refuses it
    _gen(copy)
    assert json.loads((copy / "meta.json").read_text())["complete"]
    assert _same(_arrays(copy), _arrays(made))


def test_resume_without_recorded_checksums_reads_every_array(made, copy):
    meta = json.loads((copy / "meta.json").read_text())
    meta["checksums"] = {}                                       # as an interrupted run leaves it
    (copy / "meta.json").write_text(json.dumps(meta))
    _damage_chunk(copy / "seq_00000.h5", key="depth", chunk=2)
    with pytest.raises(DatasetError, match=r"seq_00000.h5.*'depth'"):
        storage.verify_sequence(copy / "seq_00000.h5")
    _gen(copy)
    assert _same(_arrays(copy), _arrays(made))
    assert _stored_digests(copy / "seq_00000.h5") == _stored_digests(made / "seq_00000.h5")   # bit for bit
    recorded = json.loads((copy / "meta.json").read_text())["checksums"]
    assert recorded == {n: storage.file_sha256(copy / f"{n}.h5") for n in ("seq_00000", "seq_00001")}
    assert recorded["seq_00001"] == json.loads((made / "meta.json").read_text())["checksums"]["seq_00001"]


def _stored_digests(path):
    """The per-array SHA-256 a sequence file stores, and its attributes less the solver's run statistics."""
    with h5py.File(path, "r") as f:
        attrs = json.loads(f.attrs["attrs_json"])
        digests = json.loads(f.attrs["sha256_json"])
    digests.pop("attrs_json")
    return digests, {k: v for k, v in attrs.items() if k not in ("retries", "touchdowns")}


def test_the_resume_hint_works_as_written(made, copy, capsys):
    (copy / "seq_00000.h5").unlink()
    with pytest.raises(DatasetError, match="incomplete") as e:
        load_dataset(copy)
    assert f"python -m testbed.generate --out {copy}`" in str(e.value)
    assert gen.main(["--out", str(copy), "--backend", "serial", "--quiet"]) == 0    # stored arguments
    assert "2 sequences x 3 frames" in capsys.readouterr().out
    assert _same(_arrays(copy), _arrays(made))


def test_other_arguments_on_resume_are_refused_with_the_stored_ones(copy, capsys):
    with pytest.raises(SystemExit):
        gen.main(["--out", str(copy), "--frames", "4", "--quiet"])
    err = capsys.readouterr().err
    assert "n_frames" in err and "--sequences 2 --frames 3 --seed 5 --size 32x24" in err


@pytest.mark.parametrize("kw, match", [
    (dict(workers=0), "workers"), (dict(workers=-3), "workers"), (dict(workers=2.5), "workers"),
    (dict(width=0), "width"), (dict(height=-1), "height"), (dict(width=10**6), "width"),
    (dict(width=8.5), "width"), (dict(n_frames=True), "n_frames"), (dict(seed=1.5), "seed"),
    (dict(stop_after=-1), "stop_after"), (dict(backend="threads"), "backend"), (dict(degraded="no"), "degraded")])
def test_bad_generator_arguments_are_refused(tmp_path, kw, match):
    with pytest.raises(ValueError, match=match):
        _gen(tmp_path / "x", **kw)
    assert not (tmp_path / "x").exists()                          # refused before anything is written


def test_sizes_that_do_not_fit_in_memory_are_refused_naming_the_memory(tmp_path, monkeypatch):
    monkeypatch.setattr(gen, "_physical_memory", lambda: 16 * 10**9)
    with pytest.raises(ValueError, match=r"8000x8000 pixels.*GB per worker.*16.0 GB"):
        _gen(tmp_path / "x", width=8000, height=8000, n_frames=35)
    assert gen.sequence_bytes(20000, 15000, 35) > 100e9


@pytest.mark.parametrize("argv, match", [
    (["--size", "20000x15000"], "8192"), (["--workers", "0"], "workers"), (["--frames", "0"], "n_frames"),
    (["--sequences", "-2"], "n_sequences"), (["--size", "0x0"], "size"), (["--seed", "x"], "seed")])
def test_cli_refuses_bad_numbers_with_a_message(tmp_path, capsys, argv, match):
    with pytest.raises(SystemExit) as e:
        gen.main(["--out", str(tmp_path / "c"), "--quiet"] + argv)
    assert e.value.code == 2 and match in capsys.readouterr().err


def test_a_folder_that_is_not_a_testbed_dataset_is_never_written_into(made, tmp_path):
    rec = testbed.write_recorded(load_dataset(made), tmp_path / "rec")
    before = sorted(p.relative_to(rec) for p in rec.rglob("*"))
    with pytest.raises(ValueError, match="non-empty folder without a testbed meta.json"):
        _gen(rec)
    assert sorted(p.relative_to(rec) for p in rec.rglob("*")) == before
    load_dataset(rec)                                            # still a valid recorded dataset
    with pytest.raises(ValueError, match="not an empty folder"):
        testbed.write_recorded(load_dataset(made), rec)          # nor overwritten by an export
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        _gen(tmp_path / "file")


@pytest.mark.parametrize("change, match", [
    (lambda m: m.update(names="seq_00000"), "names"),
    (lambda m: m.update(names=["seq_00000", "seq_00000"]), "twice"),
    (lambda m: m.update(split={"train": ["seq_00000", "seq_00001"], "test": ["seq_00001"]}), "more than one part"),
    (lambda m: m.update(split={"train": ["seq_00000"]}), "test"),
    (lambda m: m.update(split={"train": ["seq_00000"], "test": ["seq_00009"]}), "do not exist"),
    (lambda m: m.update(pwm_max=0), "pwm_max must be > 0"),
    (lambda m: m["camera"]["K"][0].__setitem__(0, float("nan")), r"K\[0\]\[0\]: must be a finite"),
    (lambda m: m["camera"].update(R_CB=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "reflection"),
    (lambda m: m["plane"].update(normal=[0, 0, 0]), "plane.normal"),
    (lambda m: m["robot"].update(length=-1), "robot: length"),
    (lambda m: m["camera"].update(width=0), "width/height"),
    (lambda m: m.update(complete=False), r"meta.json: incomplete dataset, 'complete' is False"),
    (lambda m: m.update(complete="yes"), r"'complete' is 'yes'"),
    (lambda m: m["robot"].update(tendon_offset=0.02), "tendon_offset")])
def test_damaged_meta_json_is_refused(copy, change, match):
    meta = json.loads((copy / "meta.json").read_text())
    change(meta)
    (copy / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=match) as e:
        load_dataset(copy)
    assert "recorded dataset" not in str(e.value)            # a testbed folder is no recorded one


def test_frames_read_in_any_order_and_out_of_range_ones_are_named(made):
    seq = load_dataset(made)[0]
    n = len(seq)
    full = seq["force"]
    fresh = load_dataset(made)[0]                              # uncached: read through the HDF5 file
    np.testing.assert_array_equal(fresh.read("force", np.array([2, 0, 1, 0])), full[[2, 0, 1, 0]])
    np.testing.assert_array_equal(fresh.read("rgb", -1), seq["rgb"][-1])
    for bad in (n, -n - 1, np.array([0, n + 5])):
        with pytest.raises(IndexError, match=rf"sequence '{seq.name}': frame -?\d+ is outside 0 … {n - 1}"):
            fresh.read("force", bad)
    with pytest.raises(TypeError, match="frames must be integer indices"):
        fresh.read("force", np.array([0.5]))


@pytest.mark.parametrize("path", [None, 123, 1.5, ["a"]])
def test_load_dataset_names_a_path_that_is_not_one(path):
    with pytest.raises(DatasetError, match=r"path must be a dataset folder \(str or os.PathLike\)"):
        load_dataset(path)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 0.999), length=st.integers(1, 256), seed=st.integers(0, 2**32 - 1))
def test_random_garbage_is_an_error_or_changes_nothing(made, tmp_path_factory, where, length, seed):
    """Any overwritten byte range: the full check raises DatasetError, or every array reads exactly as before."""
    src = made / "seq_00001.h5"
    good = src.read_bytes()
    bad = bytearray(good)
    i = int(where * len(bad))
    bad[i:i + length] = np.random.default_rng(seed).integers(0, 256, len(bad[i:i + length]), dtype=np.uint8).tobytes()
    d = tmp_path_factory.mktemp("h5")
    path = d / "seq_00001.h5"
    path.write_bytes(bytes(bad))
    try:
        storage.verify_sequence(path, 3, (32, 24))
    except DatasetError as e:
        assert "seq_00001.h5" in str(e)
        return
    with h5py.File(src, "r") as a, h5py.File(path, "r") as b:
        assert sorted(a.keys()) == sorted(b.keys())
        for k in a.keys():
            assert np.array_equal(a[k][...], b[k][...], equal_nan=True), k
        assert a.attrs["attrs_json"] == b.attrs["attrs_json"]
