"""learned: network family shapes, weight sharing, normalisation, input checks, metrics (no training)."""
import numpy as np
import pytest
import torch

import learned
from learned.alexnet import AlexNetEncoder
from learned.data import FrameStore
from learned.model import SPECS
from learned.tiny import tiny_dataset

torch.set_num_threads(1)


def _inputs(b=2, t=3, h=24, w=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, t, 3, h, w, generator=g), torch.rand(b, t, 1, h, w, generator=g),
            (torch.rand(b, t, 1, h, w, generator=g) > 0.5).float(), torch.rand(b, t, 4, generator=g))


@pytest.mark.parametrize("name", learned.MODEL_NAMES)
def test_every_model_maps_b_t_frames_to_b_t_forces(name):
    torch.manual_seed(0)
    model = learned.build_model(name, config="small").eval()
    with torch.no_grad():
        out = model(*_inputs())
    assert out.shape == (2, 3, 3)
    assert torch.isfinite(out).all()
    assert model.feature_dim == learned.get_config("small").feature_dim


def test_paper_config_has_4096_d_features_at_224():
    cfg = learned.get_config("paper")
    assert (cfg.image_size, cfg.feature_dim) == (224, 4096)
    enc = AlexNetEncoder(cfg.image_size, cfg.width, cfg.stem_stride, cfg.pool_size,
                         cfg.feature_dim, cfg.dropout).eval()
    with torch.no_grad():
        feat = enc(torch.rand(1, 3, 224, 224))
    assert feat.shape == (1, 4096)
    # the AlexNet trunk: 5 convolutions with 64-192-384-256-256 channels, 11x11 stride-4 stem
    convs = [m for m in enc.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [64, 192, 384, 256, 256]
    assert convs[0].kernel_size == (11, 11) and convs[0].stride == (4, 4)


def test_table_i_registry_gives_names_builders_and_input_columns():
    assert learned.MODEL_NAMES == tuple(learned.TABLE_I) == tuple(SPECS)
    assert {n: m.spec.input_types for n, m in learned.TABLE_I.items()} == {   # the paper's Table I columns
        "scalexnet": (False, False, False), "mcalexnet": (True, False, False),
        "mcalexnet-pwm": (True, "concat", False), "mcalexpwmnet": (True, True, False),
        "tmcalexpwmnet": (True, True, True)}
    from learned import model
    net = model.mcalexnet_pwm(learned.get_config("small"))
    assert net.spec is learned.TABLE_I["mcalexnet-pwm"].spec and model.mcalexnet_pwm.__name__ == "mcalexnet_pwm"
    with pytest.raises(ValueError, match="twice"):
        model.register_model("scalexnet", "again", ("rgb",), "concat", False, "a duplicate")


def test_unknown_name_lists_the_valid_names():
    with pytest.raises(ValueError, match="scalexnet.*tmcalexpwmnet"):
        learned.build_model("resnet", config="small")
    with pytest.raises(ValueError, match="config"):
        learned.build_model("scalexnet", config="huge")


def test_the_three_views_share_one_encoder():
    torch.manual_seed(0)
    sc = learned.build_model("scalexnet", "small")
    mc = learned.build_model("mcalexnet", "small")
    encoders = [m for m in mc.modules() if isinstance(m, AlexNetEncoder)]
    assert len(encoders) == 1
    d = mc.feature_dim
    n = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    # only the decoder's first layer grows (3d instead of d inputs): no per-view weights
    assert n(mc) - n(sc) == 2 * d * d
    # every view's feature comes from the same weights: zeroing the shared stem changes all three
    frames = {"rgb": torch.rand(2, 3, 24, 32), "depth": torch.rand(2, 1, 24, 32),
              "mask": torch.rand(2, 1, 24, 32)}
    mc.eval()
    with torch.no_grad():
        before = mc.view_features(frames)
        mc.encoder.stem.weight.mul_(0.0)
        after = mc.view_features(frames)
    for b, a in zip(before, after):
        assert not torch.allclose(a, b)


def test_one_channel_view_equals_the_image_repeated_on_three_channels():
    torch.manual_seed(1)
    enc = AlexNetEncoder(96, 0.25, 4, 2, 64, 0.0).eval()
    x = torch.rand(3, 1, 96, 96)
    with torch.no_grad():
        torch.testing.assert_close(enc(x), enc(x.repeat(1, 3, 1, 1)), rtol=1e-5, atol=1e-5)


def test_pwm_feature_branch_is_frozen_and_used_as_query():
    torch.manual_seed(0)
    model = learned.build_model("mcalexpwmnet", "small").eval()
    assert all(not p.requires_grad for p in model.pwm_net.parameters())
    assert not bool(model.pwm_pretrained)
    model.train()
    assert not model.pwm_net.training          # stays in eval mode (no dropout) while training
    model.eval()
    x = _inputs()
    # the query is the elevated PWM (default) or the PWM network's image feature ("image")
    for query, module in (("elevated", "elevation"), ("image", "decoder")):
        torch.manual_seed(0)
        m = learned.build_model("mcalexpwmnet", "small", pwm_query=query).eval()
        with torch.no_grad():
            before = m(*x)
            for p in getattr(m.pwm_net, module).parameters():
                p.add_(0.5)
            assert not torch.allclose(before, m(*x)), query
    state = learned.build_pwm_net("small").state_dict()
    model.load_pwm_net(state)
    assert bool(model.pwm_pretrained)
    torch.testing.assert_close(model.pwm_net.state_dict()["decoder.0.weight"], state["decoder.0.weight"])


def test_only_mcalexnet_pwm_and_the_pwm_models_read_the_pwm_input():
    x = list(_inputs())
    x2 = list(x)
    x2[3] = x[3] + 1.0
    for name, reads in (("mcalexnet", False), ("mcalexnet-pwm", True)):
        torch.manual_seed(0)
        model = learned.build_model(name, "small").eval()
        with torch.no_grad():
            changed = not torch.allclose(model(*x), model(*x2))
        assert changed == reads, name
    for query, reads in (("elevated", True), ("image", False), ("image+signal", True), ("signal", True)):
        torch.manual_seed(0)
        model = learned.build_model("mcalexpwmnet", "small", pwm_query=query).eval()
        with torch.no_grad():
            assert (not torch.allclose(model(*x), model(*x2))) == reads, query


def test_ablation_switches_signal_query_and_raw_pwm():
    """pwm_query "signal": the query is a learned PWM embedding, the PWM network is not read (no pre-training);
    pwm_input "raw": MCAlexNet-PWM concatenates the PWM as given instead of standardised."""
    x = _inputs()
    torch.manual_seed(0)
    m = learned.build_model("tmcalexpwmnet", "small", pwm_query="signal").eval()
    assert not m.needs_pwm_net and learned.build_model("tmcalexpwmnet", "small").needs_pwm_net
    with torch.no_grad():
        before = m(*x)
        for p in m.pwm_net.parameters():          # the (untrained) PWM network plays no part
            p.add_(0.5)
        torch.testing.assert_close(m(*x), before)
        m.pwm_embed.weight.add_(torch.randn_like(m.pwm_embed.weight))   # not a constant (LayerNorm drops those)
        assert not torch.allclose(m(*x), before)
    stats = {"pwm_mean": np.full(4, 100.0), "pwm_std": np.full(4, 50.0)}
    outs = {}
    for mode in ("standardised", "raw"):
        torch.manual_seed(0)
        net = learned.build_model("mcalexnet-pwm", "small", pwm_input=mode).eval()
        net.set_normalisation({**net.normalisation(), **stats})
        x4 = list(x)
        x4[3] = torch.full_like(x[3], 100.0)        # the mean PWM: standardised to 0, raw 100
        with torch.no_grad():
            feats = net.fuse({"rgb": x4[0][:, 0], "depth": x4[1][:, 0], "mask": x4[2][:, 0]}, x4[3][:, 0])
        outs[mode] = feats[:, -4:]
    torch.testing.assert_close(outs["standardised"], torch.zeros_like(outs["standardised"]))
    torch.testing.assert_close(outs["raw"], torch.full_like(outs["raw"], 100.0))
    with pytest.raises(ValueError, match="pwm_input"):
        learned.get_config("small", pwm_input="scaled")


def test_normalisation_buffers_denormalise_outputs():
    torch.manual_seed(0)
    model = learned.build_model("mcalexnet", "small").eval()
    x = _inputs()
    with torch.no_grad():
        z = model.forward_normalised(*x)
        stats = model.normalisation()
        stats["out_mean"] = np.array([1.0, -2.0, 0.5])
        stats["out_std"] = np.array([2.0, 3.0, 0.1])
        model.set_normalisation(stats)
        torch.testing.assert_close(model(*x), z * torch.tensor([2.0, 3.0, 0.1])
                                   + torch.tensor([1.0, -2.0, 0.5]))
    with pytest.raises(ValueError, match="out_std"):
        model.set_normalisation(dict(stats, out_std=np.ones(4)))


def test_temporal_model_is_causal_and_discrete_models_are_per_frame():
    x = _inputs(b=1, t=5)
    cut = [v[:, :3] for v in x]
    for name in ("mcalexnet", "tmcalexpwmnet"):
        torch.manual_seed(0)
        model = learned.build_model(name, "small").eval()
        with torch.no_grad():
            full, prefix = model(*x), model(*cut)
        torch.testing.assert_close(full[:, :3], prefix, rtol=1e-5, atol=1e-6)
    # the LSTM makes frame 2's output depend on frame 0; a discrete model's does not
    x_changed = [v.clone() for v in x]
    x_changed[0][:, 0] = 1.0 - x_changed[0][:, 0]
    for name, depends in (("mcalexnet", False), ("tmcalexpwmnet", True)):
        torch.manual_seed(0)
        model = learned.build_model(name, "small").eval()
        with torch.no_grad():
            diff = (model(*x)[:, 2] - model(*x_changed)[:, 2]).abs().max().item()
        assert (diff > 1e-6) == depends, name


def test_bad_inputs_raise_value_errors_naming_the_argument():
    model = learned.build_model("mcalexnet", "small")
    rgb, depth, mask, pwm = _inputs()
    with pytest.raises(ValueError, match="rgb"):
        model(rgb[:, :, :1], depth, mask, pwm)
    with pytest.raises(ValueError, match="depth"):
        model(rgb, depth[:, :2], mask, pwm)
    with pytest.raises(ValueError, match="pwm"):
        model(rgb, depth, mask, pwm[..., :3])
    with pytest.raises(ValueError, match="image_size"):
        learned.get_config("small", image_size=8)
    with pytest.raises(ValueError, match="attn_heads"):
        learned.get_config("small", attn_heads=3)


def test_window_samples_tile_every_frame_once():
    ds = tiny_dataset(3, frames=11, height=8, width=8)
    store = FrameStore(list(ds), ("rgb",), 32)
    rng = np.random.default_rng(3)
    for _ in range(5):
        windows = store.window_samples(4, rng)
        covered = np.concatenate([np.arange(s, s + n) for s, n in windows])
        assert sorted(covered.tolist()) == list(range(len(store)))
        assert windows[:, 1].max() <= 4
        # windows never cross a sequence boundary
        seq_of = np.repeat(np.arange(3), 11)
        for s, n in windows:
            assert seq_of[s] == seq_of[s + n - 1]


def test_padded_batch_marks_padding_invalid():
    ds = tiny_dataset(1, frames=5, height=8, width=8, n_test=0)
    store = FrameStore(list(ds), ("rgb", "mask"), 32)
    inputs, target, valid = store.batch(np.array([[2, 3]]), 5)
    assert valid.tolist() == [[True, True, True, False, False]]
    assert inputs["rgb"].shape == (1, 5, 3, 32, 32) and inputs["mask"].shape == (1, 5, 1, 32, 32)
    torch.testing.assert_close(target[0, :3], torch.as_tensor(ds[0]["force"][2:5], dtype=torch.float32))


def test_force_metrics_by_hand():
    true = np.array([[3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    pred = np.array([[3.0, 4.0, 0.0], [0.0, 4.0, 0.0]])
    m = learned.force_metrics(true, pred)
    assert m["fmax"] == 4.0 and m["n_frames"] == 2
    assert m["rmse_fx"] == 0.0 and m["rmse_fz"] == 0.0
    assert m["rmse_fy"] == pytest.approx(np.sqrt(8.0))          # errors 4 and 0
    assert m["rmse_fc"] == pytest.approx(np.sqrt(2.0))          # |F'| 5 vs 3, then 4 vs 4
    assert m["mre_fy"] == pytest.approx(100 * 2.0 / 4.0)        # mean |err| 2 over Fmax 4
    assert m["mre_fc"] == pytest.approx(100 * 1.0 / 4.0)
    with pytest.raises(ValueError, match="pred"):
        learned.force_metrics(true, pred[:1])
