"""learned: training lowers the loss, resume is identical, Feature-pwm pre-training, checkpoints, predictor."""
import os
import shutil

import numpy as np
import pytest
import torch

import learned
from learned.tiny import tiny_dataset

torch.set_num_threads(1)
TINY = dict(config="small", progress=False, batch_size=8)


def _states_equal(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def _losses(ckpt):
    return [(h["train_loss"], h.get("val_loss")) for h in ckpt["history"]]


def test_tiny_training_run_lowers_the_loss(tmp_path):
    ds = tiny_dataset(4, frames=16, seed=1)
    path = learned.train_model("mcalexnet", ds, epochs=12, out_dir=tmp_path, **TINY)
    hist = learned.load_checkpoint(path)["history"]
    assert len(hist) == 12
    assert hist[-1]["train_loss"] < 0.5 * hist[0]["train_loss"]
    assert all(h["seconds"] > 0 for h in hist)


def test_resume_from_a_checkpoint_continues_identically(tmp_path):
    ds = tiny_dataset(3, frames=10, height=16, width=16, seed=2)
    straight = learned.train_model("scalexnet", ds, epochs=3, out_dir=tmp_path / "a", **TINY)
    for _ in range(3):
        resumed = learned.train_model("scalexnet", ds, epochs=3, out_dir=tmp_path / "b",
                                      stop_after=1, **TINY)
        assert learned.load_checkpoint(resumed)["epoch"] <= 3
    a, b = learned.load_checkpoint(straight), learned.load_checkpoint(resumed)
    assert b["epoch"] == 3
    _states_equal(a["state"], b["state"])
    assert _losses(a) == _losses(b)
    # the optimiser state is restored too (Adam moments), not re-initialised
    assert a["optimizer"]["state"].keys() == b["optimizer"]["state"].keys()
    for k, v in a["optimizer"]["state"].items():
        assert torch.equal(v["exp_avg"], b["optimizer"]["state"][k]["exp_avg"])


def test_resume_is_identical_through_pretraining_and_the_lstm(tmp_path):
    ds = tiny_dataset(3, frames=10, height=16, width=16, seed=3)
    kw = dict(epochs=2, pretrain_epochs=2, seq_len=4, **TINY)
    straight = learned.train_model("tmcalexpwmnet", ds, out_dir=tmp_path / "a", **kw)
    for _ in range(3):
        resumed = learned.train_model("tmcalexpwmnet", ds, out_dir=tmp_path / "b",
                                      stop_after=1, **kw)
    a, b = learned.load_checkpoint(straight), learned.load_checkpoint(resumed)
    _states_equal(a["state"], b["state"])
    assert _losses(a) == _losses(b)


def test_feature_pwm_comes_from_the_pretrained_stage(tmp_path):
    ds = tiny_dataset(3, frames=10, height=16, width=16, seed=4)
    path = learned.train_model("mcalexpwmnet", ds, epochs=2, pretrain_epochs=3,
                               out_dir=tmp_path, **TINY)
    pwm = learned.load_checkpoint(tmp_path / "pwmnet.pt", expected_name="pwmnet")
    assert pwm["epoch"] == 3 and len(pwm["history"]) == 3
    # stage 1b fitted the PWM -> Feature-pwm elevation (the default cross-attention query)
    assert pwm["elevation"]["epochs"] == learned.get_config("small").elevation_epochs
    assert np.isfinite(pwm["elevation"]["r2"]) and pwm["elevation"]["r2"] > 0.0
    main = learned.load_checkpoint(path)
    # the PWM net's regression target is the PWM signal, the force model's is the force
    np.testing.assert_allclose(pwm["normalisation"]["out_mean"], pwm["normalisation"]["pwm_mean"])
    assert not np.allclose(pwm["normalisation"]["out_mean"][:3], main["normalisation"]["out_mean"])
    assert bool(main["state"]["pwm_pretrained"])
    branch = {k[len("pwm_net."):]: v for k, v in main["state"].items() if k.startswith("pwm_net.")}
    # frozen: after the force stage the branch still holds exactly the pre-trained weights
    _states_equal(branch, pwm["state"])
    # and the pre-trained weights differ from a fresh initialisation with the same seed
    torch.manual_seed(0)
    fresh = learned.build_pwm_net(learned.get_config("small", batch_size=8)).state_dict()
    assert not torch.equal(fresh["decoder.0.weight"], pwm["state"]["decoder.0.weight"])
    # a finished stage 1 can be reused by the sibling model instead of being trained again
    other = learned.train_model("tmcalexpwmnet", ds, epochs=1, pretrain_epochs=3, seq_len=4,
                                out_dir=tmp_path / "t", pwm_checkpoint=tmp_path / "pwmnet.pt", **TINY)
    assert not (tmp_path / "t" / "pwmnet.pt").exists()
    reused = learned.load_checkpoint(other)["state"]
    _states_equal({k[len("pwm_net."):]: v for k, v in reused.items() if k.startswith("pwm_net.")},
                  pwm["state"])
    with pytest.raises(ValueError, match="different config"):
        learned.train_model("tmcalexpwmnet", ds, epochs=1, pretrain_epochs=3, out_dir=tmp_path / "u",
                            pwm_checkpoint=tmp_path / "pwmnet.pt", config="small", progress=False,
                            batch_size=4)


def test_a_finished_run_returns_at_once(tmp_path):
    ds = tiny_dataset(2, frames=6, height=16, width=16)
    path = learned.train_model("scalexnet", ds, epochs=1, out_dir=tmp_path, **TINY)
    stamp = os.stat(path).st_mtime_ns
    again = learned.train_model("scalexnet", ds, epochs=1, out_dir=tmp_path, **TINY)
    assert again == path and os.stat(path).st_mtime_ns == stamp


def test_bad_checkpoint_path_or_mismatched_name_gives_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        learned.load_predictor(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        learned.load_predictor(junk)
    ds = tiny_dataset(2, frames=6, height=16, width=16)
    path = learned.train_model("scalexnet", ds, epochs=1, out_dir=tmp_path / "sc", **TINY)
    with pytest.raises(ValueError, match="scalexnet.*not 'mcalexnet'"):
        learned.load_checkpoint(path, expected_name="mcalexnet")
    other = tmp_path / "mc"
    other.mkdir()
    shutil.copy(path, other / "mcalexnet.pt")       # a scalexnet checkpoint under another name
    with pytest.raises(ValueError, match="scalexnet"):
        learned.train_model("mcalexnet", ds, epochs=1, out_dir=other, **TINY)
    with pytest.raises(ValueError, match="different config"):
        learned.train_model("scalexnet", ds, epochs=2, out_dir=tmp_path / "sc", config="small",
                            progress=False, batch_size=4)
    with pytest.raises(ValueError, match="name must be one of"):
        learned.train_model("alexnet", ds, out_dir=tmp_path / "x")


def test_predictor_matches_the_model_on_whole_sequences(tmp_path):
    ds = tiny_dataset(3, frames=9, height=16, width=16, seed=5)
    seq = ds.split("test")[0]
    path = learned.train_model("mcalexnet-pwm", ds, epochs=1, out_dir=tmp_path, **TINY)
    pred = learned.load_predictor(path)
    assert pred.name == "mcalexnet-pwm" and pred.config.image_size == 96
    forces = pred.predict_sequence(seq)
    assert forces.shape == (len(seq), 3) and forces.dtype == np.float64
    x = _seq_tensors(seq)
    with torch.no_grad():
        direct = pred.model(*x)[0].double().numpy()
    np.testing.assert_allclose(forces, direct, rtol=1e-4, atol=1e-4)


def test_lstm_predictor_uses_sliding_windows_of_seq_len(tmp_path):
    ds = tiny_dataset(3, frames=9, height=16, width=16, seed=6)
    seq = ds.split("test")[0]
    path = learned.train_model("tmcalexpwmnet", ds, epochs=1, pretrain_epochs=1, seq_len=4,
                               out_dir=tmp_path, **TINY)
    pred = learned.load_predictor(path)
    forces = pred.predict_sequence(seq)
    x = _seq_tensors(seq)
    with torch.no_grad():
        first = pred.model(*[v[:, :4] for v in x])[0].numpy()
        np.testing.assert_allclose(forces[:4], first, rtol=1e-4, atol=1e-4)
        for t in range(4, len(seq)):
            window = pred.model(*[v[:, t - 3:t + 1] for v in x])[0, -1].numpy()
            np.testing.assert_allclose(forces[t], window, rtol=1e-4, atol=1e-4)
        stateful = learned.load_predictor(path, lstm_mode="stateful").predict_sequence(seq)
        np.testing.assert_allclose(stateful, pred.model(*x)[0].numpy(), rtol=1e-4, atol=1e-4)


def _seq_tensors(seq):
    """Sequence -> model inputs (1, T, ...) resized like the predictor does."""
    from learned.data import prepare_sequence
    d = prepare_sequence(seq, ("rgb", "depth", "mask"), 96, targets=())
    return d["rgb"][None], d["depth"][None], d["mask"][None], d["pwm"][None]


def test_gloo_world_of_one_trains_like_a_single_process(tmp_path):
    dist = torch.distributed
    if not dist.is_available() or not dist.is_gloo_available():
        pytest.skip("gloo not available")
    ds = tiny_dataset(2, frames=8, height=16, width=16, seed=7)
    single = learned.train_model("scalexnet", ds, epochs=2, out_dir=tmp_path / "a", **TINY)
    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'pg'}", rank=0, world_size=1)
    try:
        ddp = learned.train_model("scalexnet", ds, epochs=2, out_dir=tmp_path / "b", **TINY)
    finally:
        dist.destroy_process_group()
    a, b = learned.load_checkpoint(single)["state"], learned.load_checkpoint(ddp)["state"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)


def test_train_cli_uses_rigdata_load_dataset(tmp_path, monkeypatch, capsys):
    import rigdata
    ds = tiny_dataset(2, frames=6, height=16, width=16)
    monkeypatch.setattr(rigdata, "load_dataset", lambda d: ds if str(d) == "DATA" else pytest.fail(f"wrong dir {d}"))
    monkeypatch.setattr(rigdata, "default_dataset", lambda quick=False: "DATA")
    from learned.train import main
    assert main(["--model", "scalexnet", "--data", "DATA", "--config", "small", "--epochs", "1",
                 "--out", str(tmp_path), "--no-progress", "--batch-size", "8", "--segmentation", "oracle",
                 "--depth", "oracle", "--threads", "1"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    assert printed == str(tmp_path / "scalexnet.pt")
    assert learned.load_checkpoint(printed)["epoch"] == 1


def test_train_cli_feeds_the_views_compare_feeds(tiny_testbed, tmp_path, capsys):
    """learned.train's network sees compare.run's mask and depth (here the testbed's estimated mask and its
    relative depth aligned to metres), not the dataset's true ones: its normalisation statistics say so."""
    import testbed
    from softforce import views
    from learned.data import FrameStore, compute_stats
    from learned.model import ALL_VIEWS
    from learned.train import DEPTH, SEGMENTATION, main, viewed_splits
    from learned.training import split_sequences
    assert SEGMENTATION == views.SEGMENTATION and DEPTH == views.DEPTH
    out = tmp_path / "m"
    assert main(["--model", "mcalexnet", "--data", str(tiny_testbed), "--epochs", "1", "--out", str(out),
                 "--no-progress", "--batch-size", "8", "--segmentation", "stored", "--depth", "relative",
                 "--threads", "1"]) == 0
    norm = learned.load_checkpoint(out / "mcalexnet.pt")["normalisation"]
    ds = testbed.load_dataset(tiny_testbed)
    cfg = learned.get_config("small")

    def stats(seqs):
        train, _ = split_sequences(seqs, cfg.val_fraction, cfg.split_seed)
        return compute_stats(FrameStore(train, ALL_VIEWS, cfg.image_size))

    seen, raw = stats(viewed_splits(ds, "stored", "relative", 0, False)[0]), stats(list(ds.split("train")))
    for key in ("mask_mean", "depth_mean", "depth_std"):
        np.testing.assert_allclose(norm[key], seen[key], rtol=1e-5)
    assert not np.allclose(norm["depth_mean"], raw["depth_mean"], rtol=1e-4)     # not the true depth


def test_the_validation_split_is_the_datas_not_the_training_seeds(tmp_path):
    """Training seeds change the initialisation and the batches; the held-out sequences are drawn by split_seed."""
    ds = tiny_dataset(6, frames=8, height=16, width=16, seed=4)
    kw = dict(epochs=1, val_fraction=0.34, **TINY)
    names = {}
    for seed, split_seed in ((0, 0), (1, 0), (0, 1)):
        ckpt = learned.load_checkpoint(learned.train_model("scalexnet", ds, out_dir=tmp_path / f"{seed}-{split_seed}",
                                                           seed=seed, split_seed=split_seed, **kw))
        names[seed, split_seed] = (ckpt["train_names"], ckpt["val_names"])
    assert len(names[0, 0][1]) == 2
    assert names[1, 0] == names[0, 0]                       # another training seed, the same split
    assert names[0, 1][1] != names[0, 0][1]                 # another split seed, another split
    a = learned.load_checkpoint(tmp_path / "0-0" / "scalexnet.pt")
    b = learned.load_checkpoint(tmp_path / "1-0" / "scalexnet.pt")
    weights = [k for k in a["state"] if k.endswith(".weight")]
    assert weights and all(not torch.equal(a["state"][k], b["state"][k]) for k in weights)   # another initialisation


def test_a_checkpoint_from_before_split_seed_resumes_only_with_the_split_it_was_drawn_with(tmp_path):
    """Before split_seed the training seed drew the validation split: such a checkpoint of seed 1 is resumed with
    split_seed=1 and refused with the default 0 (another split, other training sequences)."""
    from learned.checkpoint import save_checkpoint
    ds = tiny_dataset(4, frames=8, height=16, width=16, seed=5)
    path = learned.train_model("scalexnet", ds, out_dir=tmp_path, seed=1, split_seed=1, epochs=1, **TINY)
    ckpt = learned.load_checkpoint(path)
    del ckpt["config"]["split_seed"]
    save_checkpoint(path, ckpt)
    assert learned.train_model("scalexnet", ds, out_dir=tmp_path, seed=1, split_seed=1, epochs=2, **TINY) == path
    assert learned.load_checkpoint(path)["epoch"] == 2
    with pytest.raises(ValueError, match="split_seed"):
        learned.train_model("scalexnet", ds, out_dir=tmp_path, seed=1, epochs=3, **TINY)


def test_batches_never_leave_a_single_frame_for_batchnorm():
    from learned.training import _batches
    assert _batches(65, 32, 1) == [(0, 32), (32, 65)]
    assert _batches(64, 32, 1) == [(0, 32), (32, 64)]
    assert _batches(5, 2, 4) == [(0, 2), (2, 4), (4, 5)]     # one window of 4 frames is fine
    assert _batches(1, 32, 1) == [(0, 1)]
    bounds = _batches(97, 8, 1)
    assert bounds[0][0] == 0 and bounds[-1][1] == 97
    assert all(a[1] == b[0] for a, b in zip(bounds, bounds[1:]))


def test_bf16_training_steps_learn_and_keep_float32_weights(tmp_path):
    ds = tiny_dataset(4, frames=16, seed=1)
    path = learned.train_model("mcalexnet", ds, epochs=12, out_dir=tmp_path / "bf16", precision="bf16", **TINY)
    ckpt = learned.load_checkpoint(path)
    assert ckpt["config"]["precision"] == "bf16"
    assert ckpt["history"][-1]["train_loss"] < 0.5 * ckpt["history"][0]["train_loss"]
    assert all(v.dtype == torch.float32 for v in ckpt["state"].values() if v.is_floating_point())
    one = {p: learned.load_checkpoint(learned.train_model("mcalexnet", ds, epochs=1, out_dir=tmp_path / p,
                                                          precision=p, **TINY))["history"][0] for p in ("fp32", "bf16")}
    assert one["fp32"]["train_loss"] != one["bf16"]["train_loss"]      # the same start, other arithmetic
    with pytest.raises(ValueError, match="precision must be one of"):
        learned.get_config("small", precision="fp16")
    from learned.training import training_precision
    cpu = torch.device("cpu")
    from learned.training import bf16_native
    assert training_precision(learned.get_config("small", precision="auto"), cpu) == ("bf16" if bf16_native(cpu)
                                                                                      else "fp32")
    assert training_precision(learned.get_config("small"), cpu) == "fp32"          # both configs train in float32
    assert training_precision(learned.get_config("paper"), cpu) == "fp32"
    assert one["bf16"]["precision"] == "bf16" and one["fp32"]["precision"] == "fp32"   # what ran, per epoch


def test_bf16_is_native_only_where_the_cpu_has_bf16_instructions():
    # oneDNN calls bf16 "supported" on any AVX-512 CPU (emulated there, about twice as slow as float32): "auto"
    # must follow the instruction set the kernel reports, AVX512-BF16 or AMX, not that
    from learned.training import bf16_native
    cpuinfo = "/proc/cpuinfo"
    if not os.path.exists(cpuinfo):
        pytest.skip("no /proc/cpuinfo to read the CPU's flags from")
    flags = set()
    with open(cpuinfo) as fh:
        for line in fh:
            if line.startswith("flags"):
                flags |= set(line.split(":", 1)[1].split())
    native = bool(flags & {"avx512_bf16", "amx_bf16"})
    assert bf16_native(torch.device("cpu")) == native
    cfg = learned.get_config("small", precision="auto")
    from learned.training import training_precision
    assert training_precision(cfg, torch.device("cpu")) == ("bf16" if native else "fp32")
