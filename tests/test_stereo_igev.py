"""IGEV-Stereo with circular attention (issue 20): registry, shapes, ring equivariance, gradients, iterations,
bad input, weights (own format and the official checkpoint layout), ONNX, the Matcher path, one training step."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import calibrated_stereo
from mcpdepth.cpu import resolve_precision
from mcpdepth.errors import InputError
from mcpdepth.stereo import (IGEVConfig, IGEVStereo, create_model, list_models, load_model,
                             load_official_igev_checkpoint, model_config, save_model)
from mcpdepth.stereo.igev import context_upsample, correlation_volumes, sample_linear
from mcpdepth.stereo.igev_config import config_from_dict

IGEV_NAMES = [n for n in list_models() if n.startswith("igev-")]


def _pair(b: int, h: int, w: int, shift: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    left = torch.rand(b, 3, h, w, generator=g)
    return left, torch.roll(left, -shift, dims=3)  # a fronto-parallel scene at disparity `shift`


# ------------------------------------------------------------------------------------------------ registry


def test_registry_names_configs_and_sizes():
    for base in ("igev-deep360", "igev-3d60", "igev-lite"):
        assert base in IGEV_NAMES and base + "-noattn" in IGEV_NAMES
        assert isinstance(model_config(base), IGEVConfig)
    assert model_config("igev-deep360").max_disparity == 288 and model_config("igev-3d60").max_disparity == 256
    assert model_config("igev-lite-noattn").attention is False
    assert isinstance(create_model("igev-lite"), IGEVStereo)
    with pytest.raises(TypeError, match="layer_blocks"):
        create_model("igev-lite", layer_blocks=(1, 1, 1, 1))  # a PSMNet field
    with pytest.raises(ValueError, match="multiple of 32"):
        create_model("igev-lite", max_disparity=48)
    with pytest.raises(ValueError, match="attention_heads"):
        create_model("igev-lite", attention_heads=5)
    # the official network's size: the paper's 12.60 M (12,598,098 here; the official also registers an unused
    # 8-channel BatchNorm); the circular attention on its 96-channel 1/4 features adds 50 k
    official = sum(p.numel() for p in create_model("igev-deep360-noattn").parameters())
    assert abs(official - 12.60e6) < 0.005e6, official
    lite = sum(p.numel() for p in create_model("igev-lite").parameters())
    assert lite < 1.5e6, lite


def test_config_json_says_the_arch_and_round_trips():
    cfg = model_config("igev-lite", max_disparity=64, iters=5)
    d = json.loads(cfg.to_json())
    assert d["arch"] == "igev"
    assert config_from_dict(d) == cfg
    psm = model_config("mcp-lite")
    assert config_from_dict(psm.to_dict()) == psm                      # files written before IGEV: no arch
    assert config_from_dict({**psm.to_dict(), "arch": "psmnet"}) == psm
    with pytest.raises(ValueError, match="unknown stereo arch"):
        config_from_dict({**d, "arch": "raft"})
    with pytest.raises(TypeError, match="bogus"):
        config_from_dict({**d, "bogus": 1})


# ------------------------------------------------------------------------------------------------ layers


def test_correlation_volumes_match_a_loop_over_disparities():
    g = torch.Generator().manual_seed(0)
    left, right = torch.randn(2, 8, 3, 10, generator=g), torch.randn(2, 8, 3, 10, generator=g)
    gwc, corr = correlation_volumes(left, right, groups=4, levels=6)
    assert gwc.shape == (2, 4, 6, 3, 10) and corr.shape == (2, 1, 3, 10, 10)
    for d in range(6):  # the official build_gwc_volume, written as a loop for the test only
        want = torch.zeros(2, 4, 3, 10)
        prod = left[..., d:] * (right[..., :10 - d] if d else right)
        want[..., d:] = prod.view(2, 4, 2, 3, 10 - d).mean(2)
        torch.testing.assert_close(gwc[:, :, d], want)
    torch.testing.assert_close(corr[:, 0], torch.einsum("bchu,bchv->bhuv", left, right))


def test_linear_lookup_is_grid_sample_with_zero_padding():
    g = torch.Generator().manual_seed(1)
    vol = torch.randn(2, 3, 4, 5, 7, generator=g)
    x = torch.rand(2, 1, 4, 5, 9, generator=g) * 10 - 1.5      # some outside [0, 6]
    got = sample_linear(vol, x)
    # the official bilinear_sampler: grid_sample, align_corners=True, zeros, on (N, C, 1, n) rows
    rows = vol.permute(0, 2, 3, 1, 4).reshape(-1, 3, 1, 7)
    grid = torch.stack([2 * x.reshape(-1, 1, 9) / 6 - 1, torch.zeros(40, 1, 9)], dim=-1)
    want = torch.nn.functional.grid_sample(rows, grid, align_corners=True).view(2, 4, 5, 3, 9).permute(0, 3, 1, 2, 4)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_convex_upsampling_of_a_constant_is_that_constant():
    w = torch.softmax(torch.randn(1, 9, 16, 12), dim=1)
    up = context_upsample(torch.full((1, 1, 4, 3), 2.5), w, circular=True)
    assert up.shape == (1, 16, 12)
    # wrapped rows: no zeros enter along H (the first and last rows too); W is zero-padded (the official's unfold)
    torch.testing.assert_close(up[..., 4:-4], torch.full((1, 16, 4), 2.5))
    assert (up[..., :4] < 2.5 - 1e-3).any()


# ------------------------------------------------------------------------------------------------ the network


@pytest.mark.parametrize("name", IGEV_NAMES)
def test_every_igev_model_gives_disparity_and_confidence_maps(name):
    torch.manual_seed(0)
    model = create_model(name, max_disparity=32, iters=2).eval()
    sizes = [(64, 32)] if name.startswith(("igev-deep360", "igev-3d60")) else [(64, 32), (96, 48)]
    for h, w in sizes:   # 48 columns: zero-padded to 64 inside, cropped after
        left, right = _pair(1, h, w)
        with torch.no_grad():
            disp, conf = model(left, right)
        assert disp.shape == conf.shape == (1, h, w) and disp.dtype == conf.dtype == torch.float32
        assert torch.isfinite(disp).all() and disp.min() >= 0
        assert conf.min() >= 0 and conf.max() <= 1 + 1e-6


def test_bad_sizes_and_arguments_raise_value_error():
    model = create_model("igev-lite", max_disparity=32).eval()
    for bad in [(1, 3, 48, 32), (1, 3, 64, 40), (1, 3, 80, 32)]:
        with pytest.raises(ValueError, match="multiple of 32 and W of 16"):
            model(torch.rand(bad), torch.rand(bad))
    with pytest.raises(ValueError, match="one shape"):
        model(torch.rand(1, 3, 64, 32), torch.rand(1, 3, 64, 48))
    with pytest.raises(ValueError, match="one shape"):
        model(torch.rand(1, 1, 64, 32), torch.rand(1, 1, 64, 32))
    with pytest.raises(ValueError, match="iters"):
        model(torch.rand(1, 3, 64, 32), torch.rand(1, 3, 64, 32), iters=-1)
    with pytest.raises(ValueError, match="train mode"):
        model.train()(torch.rand(2, 3, 64, 32), torch.rand(2, 3, 64, 32), iters=0)


@pytest.mark.parametrize("attention", [True, False])
def test_circular_igev_commutes_with_rolls_along_the_ring(attention):
    model, left, right = calibrated_stereo("igev-lite", batch=1, height=96, width=32, attention=attention, iters=3)
    assert model.config.circular and model.size_multiple == 32
    with torch.no_grad():
        d0, c0 = model(left, right)
        for k in (1, 2):
            d, c = model(torch.roll(left, 32 * k, 2), torch.roll(right, 32 * k, 2))
            torch.testing.assert_close(d, torch.roll(d0, 32 * k, 1), rtol=1e-4, atol=1e-3)
            torch.testing.assert_close(c, torch.roll(c0, 32 * k, 1), rtol=1e-4, atol=1e-4)


def test_non_circular_igev_is_not_roll_equivariant():
    """The test above can fail: zero padding and linear attention offsets break the equivariance."""
    model, left, right = calibrated_stereo("igev-lite", batch=1, height=96, width=32, iters=3,
                                           circular_padding=False, attention_wrap=False)
    assert not model.config.circular
    with torch.no_grad():
        d0, _ = model(left, right)
        d, _ = model(torch.roll(left, 32, 2), torch.roll(right, 32, 2))
    assert (d - torch.roll(d0, 32, 1)).abs().max() > 0.1


def test_train_mode_returns_the_initial_disparity_and_one_per_update_and_gradients_reach_every_parameter():
    torch.manual_seed(0)
    model = create_model("igev-lite", max_disparity=32).train()
    left, right = _pair(2, 64, 32)
    outs = model(left, right, iters=2)
    assert isinstance(outs, tuple) and len(outs) == 3 and all(o.shape == (2, 64, 32) for o in outs)
    assert len(model(left, right)) == 1 + model.config.train_iters
    model.zero_grad()
    from mcpdepth.training.stereo import sequence_loss_terms

    total, n = sequence_loss_terms(model(left, right, iters=2), torch.full((2, 64, 32), 3.0), 32)
    (total / n).backward()
    missing = [k for k, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()
               or p.grad.abs().sum() == 0]
    assert not missing, missing


def test_iterations_change_the_output_and_many_do_not_break_it():
    model, left, right = calibrated_stereo("igev-lite", batch=1, height=64, width=32, shift=3)
    with torch.no_grad():
        outs = {k: model(left, right, iters=k) for k in (0, 1, 2, 24)}
        again = model(left, right, iters=2)
    assert torch.equal(outs[2][0], again[0]) and torch.equal(outs[2][1], again[1])   # deterministic
    for a, b in ((0, 1), (1, 2), (2, 24)):
        assert (outs[a][0] - outs[b][0]).abs().max() > 1e-3, (a, b)
    for disp, conf in outs.values():
        assert torch.isfinite(disp).all() and torch.isfinite(conf).all() and disp.min() >= 0
        assert disp.max() < 8 * 32 and 0 <= conf.min() and conf.max() <= 1 + 1e-6
    # the confidence is the GEV's (it does not move with the iteration count beyond the window around d)
    assert outs[0][1].shape == (1, 64, 32)


def test_sequence_loss_weights_grow_towards_the_last_update():
    from mcpdepth.training.stereo import sequence_loss_terms

    gt = torch.tensor([[[0.0, 2.0, 5.0, 40.0]]])                  # 0 and >= max_disp (32) are not valid
    init, first, last = gt + 0.5, gt + 2.0, gt + 1.0
    total, count = sequence_loss_terms([init, first, last], gt, 32, gamma=0.9)
    assert int(count) == 2
    g = 0.9 ** 15                                                  # n = 2: the first update weighs gamma^15
    assert float(total) == pytest.approx(2 * 0.125 + g * 2 * 2.0 + 2 * 1.0)
    with pytest.raises(ValueError, match="at least one update"):
        sequence_loss_terms([init], gt, 32)


# ------------------------------------------------------------------------------------------------ weights


def test_weights_round_trip_through_safetensors_and_json(tmp_path):
    model, left, right = calibrated_stereo("igev-lite", batch=1, height=64, width=32, iters=2)
    weights, config = save_model(model, tmp_path / "igev.safetensors")
    assert json.loads(config.read_text())["arch"] == "igev"
    again = load_model(weights)
    assert isinstance(again, IGEVStereo) and again.config == model.config and not again.training
    with torch.no_grad():
        a, b = model(left, right), again(left, right)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    config.unlink()                                                # the metadata copy of the config suffices
    assert isinstance(load_model(weights), IGEVStereo)
    bad = tmp_path / "bad"
    save_model(create_model("igev-lite", gru_channels=(32, 32, 32)), bad)
    (tmp_path / "bad.json").write_text(model.config.to_json())
    with pytest.raises(InputError, match="do not match the config"):
        load_model(tmp_path / "bad.safetensors")


def _bn(prefix: str, c: int) -> dict[str, tuple[int, ...]]:
    return {f"{prefix}.weight": (c,), f"{prefix}.bias": (c,), f"{prefix}.running_mean": (c,),
            f"{prefix}.running_var": (c,), f"{prefix}.num_batches_tracked": ()}


def official_igev_layout() -> dict[str, tuple[int, ...]]:
    """Key -> shape of the official IGEV-Stereo Scene Flow network (``nn.DataParallel`` keys without ``module.``).

    Transcribed from gangweiX/IGEV ``IGEV-Stereo/core``: ``igev_stereo.py`` (IGEVStereo.__init__, hourglass),
    ``extractor.py`` (Feature: timm ``mobilenetv2_100`` stem and ``blocks[0:6]`` as block0..block4 at
    ``layers = [1, 2, 3, 5, 6]``, chans 16, 24, 32, 96, 160; MultiBasicEncoder, ResidualBlock with ``norm3`` and
    ``downsample = [conv1x1, norm3]``), ``update.py`` (BasicMotionEncoder, ConvGRU, DispHead,
    BasicMultiUpdateBlock) and ``submodule.py`` (BasicConv / BasicConv_IN: ``conv`` + ``bn`` (always created) /
    parameter-free ``IN``; Conv2x: ``conv1``, ``conv2``; FeatureAtt: ``feat_att.0`` BasicConv, ``feat_att.1`` conv),
    with the defaults of ``train_stereo.py``: hidden_dims 128 x 3, corr_levels 2, corr_radius 4, n_gru_layers 3.
    timm's MobileNetV2 blocks: DepthwiseSeparableConv (``conv_dw, bn1, conv_pw, bn2``), InvertedResidual
    (``conv_pw, bn1, conv_dw, bn2, conv_pwl, bn3``), expansion 6, no biases.
    """
    k: dict[str, tuple[int, ...]] = {}
    # Feature
    k["feature.conv_stem.weight"] = (32, 3, 3, 3); k.update(_bn("feature.bn1", 32))
    k["feature.block0.0.0.conv_dw.weight"] = (32, 1, 3, 3); k.update(_bn("feature.block0.0.0.bn1", 32))
    k["feature.block0.0.0.conv_pw.weight"] = (16, 32, 1, 1); k.update(_bn("feature.block0.0.0.bn2", 16))
    stages = [("block1.0", 16, 24, 2), ("block2.0", 24, 32, 3), ("block3.0", 32, 64, 4), ("block3.1", 64, 96, 3),
              ("block4.0", 96, 160, 3)]
    for where, cin, cout, n in stages:
        for j in range(n):
            ci = cin if j == 0 else cout
            q = f"feature.{where}.{j}"
            k[f"{q}.conv_pw.weight"] = (6 * ci, ci, 1, 1); k.update(_bn(f"{q}.bn1", 6 * ci))
            k[f"{q}.conv_dw.weight"] = (6 * ci, 1, 3, 3); k.update(_bn(f"{q}.bn2", 6 * ci))
            k[f"{q}.conv_pwl.weight"] = (cout, 6 * ci, 1, 1); k.update(_bn(f"{q}.bn3", cout))
    for name, cin, cout in (("deconv32_16", 160, 96), ("deconv16_8", 192, 32), ("deconv8_4", 64, 24)):
        k[f"feature.{name}.conv1.conv.weight"] = (cin, cout, 4, 4)          # ConvTranspose2d: (in, out, kh, kw)
        k[f"feature.{name}.conv2.conv.weight"] = (2 * cout, 2 * cout, 3, 3)
    k["feature.conv4.conv.weight"] = (48, 48, 3, 3)
    # stems, descriptors, up-sampling
    k["stem_2.0.conv.weight"] = (32, 3, 3, 3); k["stem_2.1.weight"] = (32, 32, 3, 3)
    k["stem_4.0.conv.weight"] = (48, 32, 3, 3); k["stem_4.1.weight"] = (48, 48, 3, 3)
    for spx in ("spx", "spx_gru"):
        k[f"{spx}.0.weight"] = (64, 9, 4, 4); k[f"{spx}.0.bias"] = (9,)
    k["spx_2.conv1.conv.weight"] = (24, 32, 4, 4); k["spx_2.conv2.conv.weight"] = (64, 64, 3, 3)
    k["spx_4.0.conv.weight"] = (24, 96, 3, 3); k["spx_4.1.weight"] = (24, 24, 3, 3)
    k["spx_2_gru.conv1.conv.weight"] = (32, 32, 4, 4); k.update(_bn("spx_2_gru.conv1.bn", 32))
    k["spx_2_gru.conv2.conv.weight"] = (64, 64, 3, 3); k.update(_bn("spx_2_gru.conv2.bn", 64))
    k["conv.conv.weight"] = (96, 96, 3, 3); k["desc.weight"] = (96, 96, 1, 1); k["desc.bias"] = (96,)

    def basic3d(prefix, cin, cout, kernel=3, deconv=False):
        k[f"{prefix}.conv.weight"] = (cin, cout) + (4,) * 3 if deconv else (cout, cin) + (kernel,) * 3
        k.update(_bn(f"{prefix}.bn", cout))

    def feat_att(prefix, cv, feat):
        k[f"{prefix}.feat_att.0.conv.weight"] = (feat // 2, feat, 1, 1); k.update(_bn(f"{prefix}.feat_att.0.bn", feat // 2))
        k[f"{prefix}.feat_att.1.weight"] = (cv, feat // 2, 1, 1); k[f"{prefix}.feat_att.1.bias"] = (cv,)

    basic3d("corr_stem", 8, 8)
    feat_att("corr_feature_att", 8, 96)
    ca = "cost_agg"
    for name, cin, cout in (("conv1", 8, 16), ("conv2", 16, 32), ("conv3", 32, 48)):
        basic3d(f"{ca}.{name}.0", cin, cout); basic3d(f"{ca}.{name}.1", cout, cout)
    basic3d(f"{ca}.conv3_up", 48, 32, deconv=True); basic3d(f"{ca}.conv2_up", 32, 16, deconv=True)
    basic3d(f"{ca}.conv1_up", 16, 8, deconv=True)                   # bn=False: its BatchNorm exists, unused
    basic3d(f"{ca}.agg_0.0", 64, 32, 1); basic3d(f"{ca}.agg_0.1", 32, 32); basic3d(f"{ca}.agg_0.2", 32, 32)
    basic3d(f"{ca}.agg_1.0", 32, 16, 1); basic3d(f"{ca}.agg_1.1", 16, 16); basic3d(f"{ca}.agg_1.2", 16, 16)
    for name, cv, feat in (("feature_att_8", 16, 64), ("feature_att_16", 32, 192), ("feature_att_32", 48, 160),
                           ("feature_att_up_16", 32, 192), ("feature_att_up_8", 16, 64)):
        feat_att(f"{ca}.{name}", cv, feat)
    k["classifier.weight"] = (1, 8, 3, 3, 3)

    # context network
    def res(prefix, cin, cout, stride):
        k[f"{prefix}.conv1.weight"] = (cout, cin, 3, 3); k[f"{prefix}.conv1.bias"] = (cout,)
        k[f"{prefix}.conv2.weight"] = (cout, cout, 3, 3); k[f"{prefix}.conv2.bias"] = (cout,)
        k.update(_bn(f"{prefix}.norm1", cout)); k.update(_bn(f"{prefix}.norm2", cout))
        if stride != 1 or cin != cout:
            k.update(_bn(f"{prefix}.norm3", cout))
            k[f"{prefix}.downsample.0.weight"] = (cout, cin, 1, 1); k[f"{prefix}.downsample.0.bias"] = (cout,)
            k.update(_bn(f"{prefix}.downsample.1", cout))

    k["cnet.conv1.weight"] = (64, 3, 7, 7); k["cnet.conv1.bias"] = (64,); k.update(_bn("cnet.norm1", 64))
    for i, (cin, cout, stride) in enumerate([(64, 64, 1), (64, 96, 2), (96, 128, 2), (128, 128, 2), (128, 128, 2)], 1):
        res(f"cnet.layer{i}.0", cin, cout, stride); res(f"cnet.layer{i}.1", cout, cout, 1)
    for level in ("outputs04", "outputs08"):
        for i in range(2):
            res(f"cnet.{level}.{i}.0", 128, 128, 1)
            k[f"cnet.{level}.{i}.1.weight"] = (128, 128, 3, 3); k[f"cnet.{level}.{i}.1.bias"] = (128,)
    for i in range(2):
        k[f"cnet.outputs16.{i}.weight"] = (128, 128, 3, 3); k[f"cnet.outputs16.{i}.bias"] = (128,)
    for i in range(3):
        k[f"context_zqr_convs.{i}.weight"] = (384, 128, 3, 3); k[f"context_zqr_convs.{i}.bias"] = (384,)
    # update block
    u = "update_block"
    cor_planes = 2 * (2 * 4 + 1) * (8 + 1)
    for name, shape in (("convc1", (64, cor_planes, 1, 1)), ("convc2", (64, 64, 3, 3)), ("convd1", (64, 1, 7, 7)),
                        ("convd2", (64, 64, 3, 3)), ("conv", (127, 128, 3, 3))):
        k[f"{u}.encoder.{name}.weight"] = shape; k[f"{u}.encoder.{name}.bias"] = (shape[0],)
    for gru, cin in (("gru04", 128 + 128 + 128), ("gru08", 128 + 128 + 128), ("gru16", 128 + 128)):
        for g in ("convz", "convr", "convq"):
            k[f"{u}.{gru}.{g}.weight"] = (128, cin, 3, 3); k[f"{u}.{gru}.{g}.bias"] = (128,)
    k[f"{u}.disp_head.conv1.weight"] = (256, 128, 3, 3); k[f"{u}.disp_head.conv1.bias"] = (256,)
    k[f"{u}.disp_head.conv2.weight"] = (1, 256, 3, 3); k[f"{u}.disp_head.conv2.bias"] = (1,)
    k[f"{u}.mask_feat_4.0.weight"] = (32, 128, 3, 3); k[f"{u}.mask_feat_4.0.bias"] = (32,)
    return k


def _official_checkpoint(path, seed: int = 0) -> dict[str, torch.Tensor]:
    """A state dict with the official names and shapes (random values), saved as the official does."""
    g = torch.Generator().manual_seed(seed)
    state = {}
    for key, shape in official_igev_layout().items():
        if key.endswith("num_batches_tracked"):
            state[key] = torch.tensor(7)
        elif key.endswith("running_var"):
            state[key] = torch.rand(shape, generator=g) + 0.5
        else:
            state[key] = torch.randn(shape, generator=g) * 0.05
    torch.save({"module." + k: v for k, v in state.items()}, path)   # DataParallel's keys, no wrapper dict
    return state


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    path = tmp_path_factory.mktemp("official") / "sceneflow.pth"
    return path, _official_checkpoint(path)


def test_official_layout_maps_onto_the_network_by_name(official):
    path, state = official
    model = create_model("igev-deep360-noattn", circular_padding=False)
    report = load_official_igev_checkpoint(model, path)
    own = model.state_dict()
    assert report.kept == []                                         # every tensor of the model came from the file
    assert set(report.loaded) == set(own)
    for key in report.loaded:
        assert torch.equal(own[key], state[key]), key
    skipped = set(report.skipped)
    assert {k for k in skipped if k.startswith("cost_agg.conv1_up.bn.")} == set(_bn("cost_agg.conv1_up.bn", 8))
    norm3 = {k for k in state if ".norm3." in k}
    assert len(norm3) == 4 * 5 and norm3 <= skipped                  # layer2..5's first block: aliases
    assert skipped == norm3 | set(_bn("cost_agg.conv1_up.bn", 8))
    assert "norm3" in report.summary() and "kept at their initialization: none" in report.summary()
    # with attention the only tensors not from the file are the attention's
    att = create_model("igev-deep360")
    report = load_official_igev_checkpoint(att, path)
    assert report.kept and all(k.startswith("attention.") for k in report.kept)
    # a lite model takes the tensors that fit, reports the others, and raises when none fit
    lite = load_official_igev_checkpoint(create_model("igev-lite"), path)
    assert lite.loaded and any(why == "another shape in this model" for why in lite.skipped.values())


def test_official_checkpoint_errors(tmp_path, official):
    path, state = official
    model = create_model("igev-lite")
    torch.save({"module.feature_extraction.firstconv.0.0.weight": torch.zeros(32, 3, 3, 3)}, tmp_path / "psm.pth")
    with pytest.raises(InputError, match="not an IGEV-Stereo checkpoint"):
        load_official_igev_checkpoint(model, tmp_path / "psm.pth")
    with pytest.raises(InputError, match="not found"):
        load_official_igev_checkpoint(model, tmp_path / "none.pth")
    tiny = {k: v for k, v in state.items() if k.startswith(("update_block.gru04.", "cost_agg.conv1_up.bn."))}
    tiny = {k: torch.zeros(3) for k in tiny}                         # nothing of the right shape
    with pytest.raises(InputError, match="no tensor"):
        load_official_igev_checkpoint(model, {**tiny, "cost_agg.conv1.0.conv.weight": torch.zeros(2)})


def test_weights_import_converts_the_official_checkpoint_in_one_command(tmp_path, official, capsys):
    from mcpdepth.cli import main

    path, state = official
    out = tmp_path / "igev_sceneflow.safetensors"
    assert main(["weights", "import", str(path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "official IGEV-Stereo" in text and "predict --weights" in text and "norm3" in text
    model = load_model(out)
    cfg = model.config
    assert isinstance(model, IGEVStereo) and not cfg.attention and not cfg.circular_padding
    assert (cfg.max_disparity, cfg.iters, cfg.input_shift) == (192, 32, 0) and "sceneflow.pth" in cfg.origin
    assert torch.equal(model.state_dict()["update_block.gru04.convz.weight"], state["update_block.gru04.convz.weight"])
    left, right = _pair(1, 64, 64)
    with torch.no_grad():
        disp, conf = model(left, right, iters=2)
    assert torch.isfinite(disp).all() and disp.shape == (1, 64, 64)
    assert main(["weights", "import", str(path), "--out", str(tmp_path / "x.safetensors"), "--max-disparity",
                 "48"]) == 2                                          # IGEV's GEV needs a multiple of 32
    assert "multiple of 32" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ use


def test_onnx_export_unrolls_the_updates_with_standard_operators(tmp_path):
    import onnx

    from mcpdepth.export.onnx import OnnxStereo, check_onnx, export_onnx

    model, left, right = calibrated_stereo("igev-lite", batch=2, height=64, width=64, iters=3)
    path = export_onnx(model, tmp_path / "igev.onnx", 64, 64, iters=2)
    check_onnx(path)
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    assert "GatherElements" in ops and "ConvTranspose" in ops and not ops & {"GridSample", "Loop", "If"}
    with torch.no_grad():
        d_ref, c_ref = (t.numpy() for t in model(left, right, iters=2))
    assert model.config.iters == 3                                   # the export did not change the model
    disp, conf = OnnxStereo(path)(left.numpy(), right.numpy())       # batch 2 through a graph traced at batch 1
    assert disp.shape == conf.shape == (2, 64, 64)
    assert np.abs(disp - d_ref).max() <= 1e-3
    same = np.round(disp / 4) == np.round(d_ref / 4)                 # the confidence window follows round(d / 4)
    assert (~same).mean() < 1e-2 and np.abs(conf - c_ref)[same].max() <= 1e-4


def test_the_network_matcher_runs_igev_weights(tmp_path):
    from mcpdepth.matching.network import NetworkMatcher

    model, left, right = calibrated_stereo("igev-lite", batch=1, height=64, width=48, iters=2)
    save_model(model, tmp_path / "igev.safetensors")
    matcher = NetworkMatcher.from_file(tmp_path / "igev.safetensors", torch.device("cpu"), precision="fp32")
    assert matcher.precision == "fp32" and matcher.max_disparity == 32
    disp, conf = matcher.match(left, right, 30.0)
    with torch.no_grad():
        d_ref, _ = model(left, right)
    assert disp.shape == conf.shape == (1, 64, 48)
    torch.testing.assert_close(disp, d_ref)
    with pytest.raises(ValueError, match="multiple of 32"):
        NetworkMatcher(model, match_height=48)
    small = NetworkMatcher(model, match_height=32)                   # matched at 32 rows, scaled back
    d_small, _ = small.match(left, right, 30.0)
    assert d_small.shape == (1, 64, 48) and torch.isfinite(d_small).all()
    odd_l, odd_r = _pair(1, 80, 48)                                  # 80 rows: matched at 96, scaled back
    d_odd, c_odd = matcher.match(odd_l, odd_r, 30.0)
    assert d_odd.shape == c_odd.shape == (1, 80, 48) and torch.isfinite(d_odd).all()


def test_predict_with_igev_weights(tmp_path, capsys):
    from mcpdepth.cli import main
    from test_pipeline import TRIANGLE, write_rig

    rig, _ = write_rig(tmp_path / "rig", TRIANGLE, height=64)
    model, _, _ = calibrated_stereo("igev-lite", batch=1, height=64, width=32, iters=2)
    save_model(model, tmp_path / "igev.safetensors")
    code = main(["predict", "--rig", str(rig), "--out", str(tmp_path / "o"), "--matcher", "net", "--weights",
                 str(tmp_path / "igev.safetensors"), "--fusion", "classical", "--no-complete"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert f"net ({resolve_precision('auto')})" in out  # bf16 where this CPU convolves in bf16 natively
    depth = np.load(tmp_path / "o" / "depth.npy")
    assert depth.shape == (64, 128) and np.isfinite(depth).all()


def test_one_training_step_of_igev_lite(tmp_path):
    from mcpdepth.training.config import load_config
    from mcpdepth.training.ddp import DistContext
    from mcpdepth.training.loop import fit
    from mcpdepth.training.stereo import StereoTask
    from test_datasets_deep360 import write_deep360

    tree = write_deep360(tmp_path / "deep360", splits=(("training", 1), ("validation", 1)))
    cfg = load_config("stereo", None, ["data.workers=0", "model.name=igev-lite", "model.max_disp=32",
                                       'model.options={"train_iters": 2, "iters": 2}', "optim.epochs=1",
                                       "optim.batch_size=2", "run.progress=false", "run.log_every=1", "run.device=cpu",
                                       "data.limit=2", "run.max_steps=1", "run.val_every=0", "run.tensorboard=false",
                                       f"data.root={tree}", f"run.out={tmp_path / 'run'}"])
    result = fit(cfg, StereoTask(cfg), DistContext())
    assert result.position.global_step == 1
    trained = load_model(result.weights)
    assert isinstance(trained, IGEVStereo) and trained.config.trained_pair_height == 64
    assert trained.config.iters == 2
    assert all(torch.isfinite(v.float()).all() for v in trained.state_dict().values())


def test_cli_export_onnx_with_iters(tmp_path, capsys):
    from mcpdepth.cli import main

    out = tmp_path / "igev.onnx"
    assert main(["export-onnx", "--config", "igev-lite", "--max-disparity", "32", "--out", str(out), "--height", "64",
                 "--width", "32", "--iters", "1"]) == 0
    assert "1 updates unrolled" in capsys.readouterr().out and out.is_file()
    assert main(["export-onnx", "--config", "mcp-lite", "--out", str(tmp_path / "m.onnx"), "--height", "64",
                 "--width", "32", "--iters", "2"]) == 2
    assert "iterative (IGEV) models only" in capsys.readouterr().err
    assert main(["export-onnx", "--config", "igev-lite", "--out", str(out), "--height", "48", "--width", "32"]) == 2
    assert "multiple of 32" in capsys.readouterr().err


def test_prepare_for_inference_keeps_igev_fp32_unfolded_and_channels_last():
    import copy

    from mcpdepth.stereo import prepare_for_inference

    model, left, right = calibrated_stereo("igev-lite", batch=1, height=64, width=64, iters=3)
    prepared = prepare_for_inference(copy.deepcopy(model), "fp32")
    assert all(p.dtype == torch.float32 for p in prepared.parameters())
    assert prepared.update_block.gru04.convz.weight.is_contiguous(memory_format=torch.channels_last)
    assert set(prepared.state_dict()) == set(model.state_dict())    # nothing folded: still saveable
    with torch.no_grad():
        (d0, c0), (d1, c1) = model(left, right), prepared(left, right)
    torch.testing.assert_close(d1, d0, rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(c1, c0, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="precision"):
        prepare_for_inference(model, "fp8")


def test_igev_bf16_runs_the_convolutions_in_bf16_and_keeps_its_state_fp32(monkeypatch):
    """bf16 numerics on any CPU (PyTorch's reference kernels where oneDNN has no bf16): the convolutions'
    weights are bf16 but those that see pixels or the disparity, or feed a softmax; the GRU state, the
    disparity and the outputs stay float32, and the disparity is within a few hundredths of a pixel."""
    import copy

    from mcpdepth.stereo import prepare_for_inference
    from mcpdepth.stereo.inference import IGEV_FP32_CONVOLUTIONS

    model, left, right = calibrated_stereo("igev-lite", batch=1, height=64, width=64, iters=3)
    prepared = prepare_for_inference(copy.deepcopy(model), "bf16")
    convs = {n: m for n, m in prepared.named_modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Conv3d,
                                                                         torch.nn.ConvTranspose2d,
                                                                         torch.nn.ConvTranspose3d))}
    kept = {n for n in convs if any(n == k or n.startswith(k + ".") for k in IGEV_FP32_CONVOLUTIONS)}
    assert {"feature.conv_stem", "update_block.encoder.convd1", "update_block.disp_head.conv2", "classifier"} <= kept
    assert all(convs[n].weight.dtype == (torch.float32 if n in kept else torch.bfloat16) for n in convs)
    assert len(convs) - len(kept) > 3 * len(kept)                    # most convolutions run in bf16
    norms = [m for m in prepared.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert norms and all(m.weight.dtype == torch.float32 for m in norms)
    states = []
    gru = prepared.update_block.gru04
    monkeypatch.setattr(type(gru), "forward", lambda self, h, *a, _f=type(gru).forward: states.append(
        h.dtype) or _f(self, h, *a))
    with torch.no_grad():
        (d0, c0), (d1, c1) = model(left, right), prepared(left, right)
    assert states and set(states) == {torch.float32}                  # the hidden state is never rounded
    assert d1.dtype == c1.dtype == torch.float32
    diff = (d1 - d0).abs()
    assert 0 < float(diff.mean()) < 0.05 and float(diff.max()) < 0.5   # bf16 did run, and stayed close
    assert float((c1 - c0).abs().max()) < 0.05
