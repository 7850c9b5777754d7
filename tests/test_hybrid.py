"""The hybrid estimators: fusion math, variance calibration, the hybrid networks, and a run through the harness."""
import csv
import dataclasses

import numpy as np
import pytest
import torch

import learned
from compare import fusion
from compare.method import Prediction
from compare.methods.hybrid import physics_input, training_weights
from learned.tiny import tiny_dataset

SLOW_FIXTURES = ("hybrid_run",)   # end-to-end runs of the harness on generated data (deselect: -m 'not slow')

torch.set_num_threads(1)


# --------------------------------------------------------------------------- fusion math
def test_equal_covariances_average_and_halve():
    fp, fn = np.array([[0.2, -0.1, 0.5]]), np.array([[0.4, 0.1, 0.1]])
    v = np.array([[0.01, 0.04, 0.09]])
    force, cov = fusion.fuse_gaussian(fp, np.diag(v[0])[None], [True], fn, v)
    np.testing.assert_allclose(force, 0.5 * (fp + fn), atol=1e-12)
    np.testing.assert_allclose(cov[0], np.diag(v[0]) / 2, atol=1e-12)


def test_a_huge_physics_variance_along_an_axis_returns_the_network_there():
    fp, fn = np.array([[0.3, 0.2, 1.5]]), np.array([[0.0, 0.0, 0.4]])
    cov_p = np.diag([1e-6, 1e-6, 1e6])[None]                      # physics: sure laterally, blind axially
    force, cov = fusion.fuse_gaussian(fp, cov_p, [True], fn, np.array([[0.01, 0.01, 0.01]]))
    np.testing.assert_allclose(force[0, :2], fp[0, :2], atol=1e-4)   # laterally the physics
    np.testing.assert_allclose(force[0, 2], fn[0, 2], atol=1e-6)     # along the backbone the network
    assert cov[0, 2, 2] == pytest.approx(0.01, rel=1e-6) and cov[0, 0, 0] == pytest.approx(1e-6, rel=1e-3)


def test_the_fused_covariance_is_the_inverse_of_the_summed_precisions():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 3, 3))
    cov_p = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(3)             # full, correlated
    var_n = rng.uniform(0.05, 2.0, size=(5, 3))
    fp, fn = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    force, cov = fusion.fuse_gaussian(fp, cov_p, np.ones(5, bool), fn, var_n)
    for i in range(5):
        want = np.linalg.inv(np.linalg.inv(cov_p[i]) + np.diag(1 / var_n[i]))
        np.testing.assert_allclose(cov[i], want, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(force[i], want @ (np.linalg.solve(cov_p[i], fp[i]) + fn[i] / var_n[i]),
                                   rtol=1e-10, atol=1e-12)


def test_a_singular_physics_covariance_is_fused_too():
    cov_p = np.diag([0.01, 0.01, 0.0])[None]                        # the physics pins Fz exactly
    force, cov = fusion.fuse_gaussian(np.array([[0.1, 0.2, 0.3]]), cov_p, [True], np.zeros((1, 3)),
                                      np.full((1, 3), 0.01))
    np.testing.assert_allclose(force[0], [0.05, 0.1, 0.3], atol=1e-12)
    np.testing.assert_allclose(cov[0], np.diag([0.005, 0.005, 0.0]), atol=1e-12)


def test_untrusted_physics_frames_get_the_network_alone():
    fp = np.array([[1.0, 1.0, 1.0], [np.nan, np.nan, np.nan], [2.0, 2.0, 2.0]])
    cov_p = np.stack([np.eye(3) * 0.01, np.full((3, 3), np.nan), np.eye(3) * 0.01])
    fn, vn = np.zeros((3, 3)), np.full((3, 3), 0.04)
    force, cov = fusion.fuse_gaussian(fp, cov_p, [True, False, False], fn, vn)
    np.testing.assert_allclose(force[1:], 0.0)                       # not converged / not trusted: network
    np.testing.assert_allclose(cov[1], np.eye(3) * 0.04)
    assert np.all(force[0] > 0.7)                                    # trusted: pulled towards the physics
    with pytest.raises(ValueError, match="positive"):
        fusion.fuse_gaussian(fp, cov_p, [True] * 3, fn, np.zeros((3, 3)))


def test_variance_scale_makes_two_sigma_cover_95_percent():
    rng = np.random.default_rng(1)
    err = rng.normal(size=(4000, 3)) * np.array([0.1, 0.2, 0.4])
    reported = np.full((4000, 3), 0.01)                               # claims 0.1 N on every axis
    scale = fusion.variance_scale(err, reported)
    np.testing.assert_allclose(np.sqrt(scale), [1.0, 2.0, 4.0], rtol=0.08)
    assert fusion.coverage_2sigma(err, np.sqrt(reported * scale)) == pytest.approx(0.954, abs=0.02)
    with pytest.raises(ValueError, match="at least 10"):
        fusion.variance_scale(err[:5], reported[:5])


# --------------------------------------------------------------------------- inputs and weights
def test_pack_physics_zeroes_untrusted_frames_and_flags_them():
    pred = Prediction(np.array([[0.1, 0.2, 0.3], [np.nan] * 3]), std=np.array([[0.1] * 3, [np.nan] * 3]),
                      covariance=np.stack([np.eye(3) * 0.01, np.full((3, 3), np.nan)]))
    x = physics_input(pred)
    assert x.shape == (2, learned.N_PHYSICS) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, :3], [0.1, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(x[0, 3:12], (np.eye(3) * 0.01).ravel(), rtol=1e-6)
    assert x[0, 12] == 1 and np.all(x[1] == 0)


def test_training_weights_exclude_the_calibration_frames():
    seqs = [type("S", (), {"name": n, "__len__": lambda self: 4})() for n in ("a", "b")]
    w = training_weights(seqs, {"calibration": [("a", 1), ("b", 3)], "check": [("a", 2), ("zz", 0)]})
    np.testing.assert_array_equal(w["a"], [1, 0, 0, 1])
    np.testing.assert_array_equal(w["b"], [1, 1, 1, 0])


# --------------------------------------------------------------------------- the hybrid networks
def _phys(seq, shift=0.0, valid=None):
    """A fake physics estimate of a tiny sequence: the true force (+ shift), 0.05 N std, optional validity."""
    F = np.asarray(seq["force"], float) + shift
    v = np.ones(len(F), bool) if valid is None else valid
    return learned.pack_physics(F, np.tile(np.eye(3) * 0.0025, (len(F), 1, 1)), v)


def test_the_residual_head_starts_from_the_physics_force_and_withholds_it_where_untrusted():
    model = learned.build_model("tmcalexpwmnet-token", "small", image_size=64).eval()
    phys = torch.as_tensor(learned.pack_physics(np.array([[0.3, -0.2, 0.9], [0.3, -0.2, 0.9]]),
                                                np.tile(np.eye(3) * 0.01, (2, 1, 1)), np.array([True, False])))
    decoded = torch.zeros(2, 6)                                     # a zero correction, unit variance
    out = model.head(decoded, phys)
    mean, var = model.gaussian(out)
    np.testing.assert_allclose(mean[0].numpy(), [0.3, -0.2, 0.9], atol=1e-6)
    np.testing.assert_allclose(mean[1].numpy(), model.out_mean.numpy(), atol=1e-6)   # untrusted: no physics
    np.testing.assert_allclose(var.numpy(), np.tile(model.out_std.numpy() ** 2, (2, 1)), rtol=1e-6)
    feats = model.physics_features(phys)
    assert feats.shape == (2, 10) and torch.all(feats[1] == 0) and feats[0, -1] == 1


def test_table_i_checkpoints_without_the_hybrid_fields_still_verify():
    model = learned.build_model("scalexnet", "small", image_size=64)
    spec = {k: v for k, v in dataclasses.asdict(model.spec).items()
            if k not in ("physics", "head", "residual", "physics_dropout")}
    ckpt = {"name": "scalexnet", "spec": spec, "config": model.cfg.to_dict(), "state": model.state_dict(),
            "normalisation": model.normalisation(), "epoch": 1}
    from learned.checkpoint import verify_checkpoint
    verify_checkpoint(ckpt, "old")                                   # no error: the defaults apply
    with pytest.raises(ValueError, match="spec"):
        verify_checkpoint({**ckpt, "spec": {**spec, "head": "gaussian"}}, "old")


def test_a_token_hybrid_trains_with_physics_and_weights_and_predicts_a_variance(tmp_path):
    ds = tiny_dataset(3, frames=10, height=16, width=16, seed=3)
    train = ds.split("train")
    physics = {s.name: _phys(s, valid=np.arange(len(s)) % 4 != 0) for s in train}
    weights = {s.name: (np.arange(len(s)) != 2).astype(float) for s in train}
    kw = dict(config="small", progress=False, batch_size=8, epochs=2, pretrain_epochs=1, seq_len=4,
              image_size=64)
    with pytest.raises(ValueError, match="needs physics"):
        learned.train_model("tmcalexpwmnet-token", ds, out_dir=tmp_path / "x", **kw)
    path = learned.train_model("tmcalexpwmnet-token", ds, out_dir=tmp_path, physics=physics, loss_weight=weights,
                               **kw)
    ckpt = learned.load_checkpoint(path, expected_name="tmcalexpwmnet-token")
    assert ckpt["spec"]["physics"] == "token" and len(ckpt["history"]) == 2
    pred = learned.load_predictor(path, expected_name="tmcalexpwmnet-token")
    seq = ds.split("test")[0]
    mean, var = pred.predict_gaussian(seq, _phys(seq, valid=np.arange(len(seq)) != 3))
    assert mean.shape == var.shape == (len(seq), 3) and np.all(var > 0) and np.all(np.isfinite(mean))
    np.testing.assert_allclose(pred.predict_sequence(seq, _phys(seq, valid=np.arange(len(seq)) != 3)), mean)
    # the physics is an input: another physics estimate moves the output
    moved, _ = pred.predict_gaussian(seq, _phys(seq, shift=0.3))
    assert np.abs(moved - mean).max() > 1e-3
    # the PWM stage was trained without the physics and the weights: reusable by tmcalexpwmnet
    assert (tmp_path / "pwmnet.pt").is_file()


# --------------------------------------------------------------------------- through the harness
@pytest.fixture(scope="module")
def hybrid_run(tiny_testbed, quick_compare_run):
    return quick_compare_run(tiny_testbed, "hybrid-token,hybrid-fusion")


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_the_hybrids_run_through_the_harness_and_write_their_rows(hybrid_run):
    metrics = {r["method"]: r for r in _rows(hybrid_run / "metrics.csv")}
    assert set(metrics) == {"hybrid-token", "hybrid-fusion"}
    preds = [r for r in _rows(hybrid_run / "predictions.csv")]
    # every frame has a finite std: the token design's Gaussian head always a positive one, the fusion's is ~0
    # where the physics is certain the tip is free (F = 0 exactly, the free hypothesis)
    assert len(preds) == 12 and all(np.isfinite(float(r[f"{c}_std"])) and float(r[f"{c}_std"]) >= 0
                                    for r in preds for c in ("fx", "fy", "fz"))
    assert all(float(r["fz_std"]) > 0 for r in preds if r["method"] == "hybrid-token")
    for name, r in metrics.items():       # every frame estimated (untrusted physics handled, not dropped)
        assert int(r["n_frames"]) == 6 and np.isfinite(float(r["mre_fc"]))
        mine = [p for p in preds if p["method"] == name]
        inside = [abs(float(p[c]) - float(p[f"{c}_pred"])) <= 2 * float(p[f"{c}_std"]) for p in mine
                  for c in ("fx", "fy", "fz")]          # the coverage, recomputed from the predictions
        assert float(r["coverage_2sigma"]) == pytest.approx(np.mean(inside))
    table1 = (hybrid_run / "table_ablation.md").read_text()
    table2 = (hybrid_run / "table_related_work.md").read_text()
    assert "Hybrid: physics token + residual (ours)" in table1 and "this toolkit's own method" in table1
    assert "This toolkit (own method): Hybrid: precision-weighted fusion (ours)" in table2
    assert "measured, own" in (hybrid_run / "table_related_work.tex").read_text()
    runtime = {r["method"]: r for r in _rows(hybrid_run / "runtime.csv")}
    assert float(runtime["hybrid-fusion"]["ms_per_frame"]) > 0
