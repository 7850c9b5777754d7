"""learned: early stopping on the validation split keeps the best epoch; the shared view store is built once."""
import numpy as np
import pytest
import torch

import learned
import learned.data as data
import learned.training as training
from learned.tiny import tiny_dataset

torch.set_num_threads(1)
TINY = dict(config="small", progress=False, batch_size=8)
# scripted validation losses, one per epoch: the best is epoch 4 (0.4), then three epochs without a lower one
VAL = [1.0, 0.5, 0.7, 0.4, 0.6, 0.45, 0.9, 0.3, 0.2, 0.1]


def _scripted_validation(monkeypatch):
    """Make evaluate_store return the VAL losses in order (one call per epoch for a network without PWM stage)."""
    it = iter(VAL)
    monkeypatch.setattr(training, "evaluate_store",
                        lambda model, store, device, batch_size=64: {"loss": next(it), "rmse": [0.0, 0.0, 0.0]})


def _equal(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("chunked", [False, True])
def test_early_stopping_stops_after_patience_and_keeps_the_best_epoch(tmp_path, monkeypatch, chunked):
    ds = tiny_dataset(4, frames=8, height=16, width=16, seed=4)
    kw = dict(epochs=len(VAL), patience=3, **TINY)
    _scripted_validation(monkeypatch)
    if chunked:                                   # resumed one epoch per call: the same stop, the same weights
        for _ in range(len(VAL)):
            path = learned.train_model("scalexnet", ds, out_dir=tmp_path / "es", stop_after=1, **kw)
    else:
        path = learned.train_model("scalexnet", ds, out_dir=tmp_path / "es", **kw)
    ckpt = learned.load_checkpoint(path)
    assert [h["val_loss"] for h in ckpt["history"]] == VAL[:7]          # stopped 3 epochs after epoch 4
    assert ckpt["epoch"] == 7 and ckpt["best_epoch"] == 4 and ckpt["stopped_early"]
    best = learned.load_checkpoint(tmp_path / "es" / "scalexnet.best.pt")
    assert best["epoch"] == 4
    assert _equal(ckpt["state"], best["state"])                          # the final checkpoint holds the best
    assert not _equal(ckpt["last_state"], ckpt["state"])                 # the last epoch's weights kept for resume
    # epoch 4 of an uninterrupted run (same schedule, no early stopping) has exactly these weights
    _scripted_validation(monkeypatch)
    ref = learned.train_model("scalexnet", ds, out_dir=tmp_path / "ref", stop_after=4, **dict(kw, patience=0))
    assert _equal(learned.load_checkpoint(ref)["state"], ckpt["state"])
    # finished: a second call trains nothing (validation is never called again)
    monkeypatch.setattr(training, "evaluate_store", lambda *a, **k: pytest.fail("trained again"))
    again = learned.train_model("scalexnet", ds, out_dir=tmp_path / "es", **kw)
    assert learned.load_checkpoint(again)["digest"] == ckpt["digest"]
    # the predictor uses the best epoch
    pred = learned.load_predictor(path)
    assert _equal({k: v for k, v in pred.model.state_dict().items() if k in best["state"]}, best["state"])


def test_patience_zero_trains_every_epoch_and_keeps_the_last(tmp_path, monkeypatch):
    ds = tiny_dataset(4, frames=8, height=16, width=16, seed=4)
    _scripted_validation(monkeypatch)
    path = learned.train_model("scalexnet", ds, out_dir=tmp_path, epochs=len(VAL), patience=0, **TINY)
    ckpt = learned.load_checkpoint(path)
    assert len(ckpt["history"]) == len(VAL) and not ckpt["stopped_early"] and "last_state" not in ckpt
    assert ckpt["best_epoch"] == len(VAL)


def test_stopped_early_counts_epochs_since_the_best():
    hist = [{"train_loss": 1.0, "val_loss": v} for v in (3.0, 2.0, 2.5, 2.1)]
    assert training.best_epoch(hist) == 2
    assert training.stopped_early(hist, 2) and not training.stopped_early(hist, 3)
    assert not training.stopped_early(hist, 0)
    assert not training.stopped_early([{"train_loss": 1.0}] * 5, 1)      # no validation: no early stopping
    with pytest.raises(ValueError, match="patience"):
        learned.get_config("small", patience=-1)


def test_shared_store_is_built_once_with_the_same_tensors(monkeypatch):
    data.clear_shared_views()
    ds = tiny_dataset(3, frames=6, height=20, width=24, seed=5)
    seqs = list(ds.split("train"))
    views = ("rgb", "depth", "mask")
    # what a store held before it was shared: each sequence prepared, then concatenated
    parts = [data.prepare_sequence(s, views, 32) for s in seqs]
    expected = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
    calls = []
    real = data.prepare_sequence
    monkeypatch.setattr(data, "prepare_sequence", lambda s, v, *a, **k: calls.append(tuple(v)) or real(s, v, *a, **k))
    a = data.FrameStore(seqs, views, 32)
    built = [v for v in calls if v]
    assert sorted(built) == sorted([(v,) for v in views] * len(seqs))      # each view of each sequence once
    calls.clear()
    b = data.FrameStore(seqs, ("rgb",), 32)                                # another network, fewer views
    c = data.FrameStore(seqs, views, 32, target="pwm")
    assert not [v for v in calls if v]                                      # no image prepared again
    for k in expected:
        assert torch.equal(a.data[k], expected[k]), k
    assert b.data["rgb"] is a.data["rgb"] and c.data["mask"] is a.data["mask"]
    assert torch.equal(c.data["pwm"], expected["pwm"])
    # statistics: computed once per shared tensor, equal to a store's own, and not aliased between callers
    s1, s2 = data.compute_stats(a), data.compute_stats(b)
    np.testing.assert_array_equal(s1["rgb_mean"], s2["rgb_mean"])
    s1["rgb_mean"][:] = -1.0
    assert not np.any(data.compute_stats(a)["rgb_mean"] == -1.0)
    # another size or other arrays: built anew
    d = data.FrameStore(seqs, ("rgb",), 48)
    assert d.data["rgb"].shape[-1] == 48
    other = list(tiny_dataset(3, frames=6, height=20, width=24, seed=6).split("train"))
    assert not torch.equal(data.FrameStore(other, ("rgb",), 32).data["rgb"], a.data["rgb"])
    data.clear_shared_views()
