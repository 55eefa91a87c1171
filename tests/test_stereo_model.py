"""The stereo network over every registered config: shapes, sizes, gradients, determinism, circularity."""

import copy

import pytest
import torch

from mcpdepth.stereo import MCPStereo, StereoConfig, create_model, list_models, model_config, prepare_for_inference

# tiny stand-ins for the registered models: the registered architecture, small inputs and disparity range
TINY = dict(max_disparity=32)


def _calibrate(model: MCPStereo, left: torch.Tensor, right: torch.Tensor) -> MCPStereo:
    """Set BN running statistics from one batch (random init otherwise gives huge, saturated scores)."""
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.momentum = None
    model.train()
    with torch.no_grad():
        model(left, right)
    return model.eval()


def _pair(b: int, h: int, w: int, shift: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    left = torch.rand(b, 3, h, w, generator=g)
    right = torch.roll(left, -shift, dims=3)  # a fronto-parallel scene at disparity `shift`
    return left, right


def test_registry_names_and_configs():
    names = list_models()
    for base in ("mcp-deep360", "mcp-3d60", "mcp-lite"):
        assert base in names and base + "-noattn" in names
    assert model_config("mcp-deep360").max_disparity == 272
    assert model_config("mcp-3d60").max_disparity == 256
    assert model_config("mcp-lite-noattn").attention is False
    assert model_config("mcp-lite", attention=False).attention is False
    with pytest.raises(ValueError, match="unknown stereo model"):
        create_model("psmnet-kitti")
    with pytest.raises(TypeError, match="max_disp"):
        create_model("mcp-lite", max_disp=32)
    with pytest.raises(ValueError, match="multiple of 16"):
        create_model("mcp-lite", max_disparity=40)


def test_reference_sized_model_has_reference_parameter_count():
    model = create_model("mcp-deep360")
    n = sum(p.numel() for p in model.parameters())
    assert abs(n - 5.23e6) < 0.01e6  # the reference MCPDepth network: 5.23 M


@pytest.mark.parametrize("name", list_models())
def test_every_registered_model_runs_on_small_inputs(name):
    torch.manual_seed(0)
    igev = name.startswith("igev-")  # IGEV-Stereo (tests/test_stereo_igev.py): a few updates, rows a multiple of 32
    model = create_model(name, **TINY, **({"iters": 2} if igev else {})).eval()
    large = name.startswith(("mcp-deep360", "mcp-3d60", "igev-deep360", "igev-3d60"))
    sizes = [(64, 32)] if large else [(64, 32), (96, 48) if igev else (48, 80)]
    for h, w in sizes:
        left, right = _pair(1, h, w)
        with torch.no_grad():
            disp, conf = model(left, right)
        assert disp.shape == conf.shape == (1, h, w)
        assert disp.dtype == conf.dtype == torch.float32
        assert torch.isfinite(disp).all() and disp.min() >= 0
        if not igev:  # the soft-argmin's range; IGEV's updates may leave the GEV's (the correlation spans the row)
            assert disp.max() <= TINY["max_disparity"] - 1 + 1e-3
        assert conf.min() >= 0 and conf.max() <= 1 + 1e-6


def test_sizes_the_strides_do_not_allow_raise_value_error():
    model = create_model("mcp-lite", **TINY).eval()
    for bad in [(1, 3, 60, 32), (1, 3, 64, 40)]:
        with pytest.raises(ValueError, match="multiples of 16"):
            model(torch.rand(bad), torch.rand(bad))
    with pytest.raises(ValueError, match="one shape"):
        model(torch.rand(1, 3, 64, 32), torch.rand(1, 3, 64, 48))
    with pytest.raises(ValueError, match="one shape"):
        model(torch.rand(1, 1, 64, 32), torch.rand(1, 1, 64, 32))


def test_train_mode_returns_one_disparity_per_hourglass_and_every_parameter_gets_a_gradient():
    torch.manual_seed(0)
    model = create_model("mcp-lite", **TINY).train()
    left, right = _pair(2, 64, 32)
    outs = model(left, right)
    assert isinstance(outs, tuple) and len(outs) == model.config.num_hourglasses == 3
    assert all(o.shape == (2, 64, 32) for o in outs)
    target = torch.full((2, 64, 32), 3.0)
    loss = sum(w * torch.nn.functional.smooth_l1_loss(o, target) for w, o in zip((0.5, 0.7, 1.0), outs))
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()
               or p.grad.abs().sum() == 0]
    assert not missing, missing


def test_eval_is_deterministic_and_batch_independent():
    torch.manual_seed(0)
    left, right = _pair(2, 64, 48)
    model = _calibrate(create_model("mcp-lite", **TINY), left, right)
    with torch.no_grad():
        d1, c1 = model(left, right)
        d2, c2 = model(left, right)
        d3, _ = model(left[1:], right[1:])
    assert torch.equal(d1, d2) and torch.equal(c1, c2)
    torch.testing.assert_close(d3[0], d1[1], rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("attention", [True, False])
def test_circular_model_commutes_with_rolls_along_the_ring(attention):
    torch.manual_seed(0)
    left, right = _pair(1, 96, 32, seed=1)
    model = _calibrate(create_model("mcp-lite", attention=attention, **TINY), left, right)
    assert model.config.circular
    step = model.size_multiple
    with torch.no_grad():
        d0, c0 = model(left, right)
        for k in (1, 3):
            d, c = model(torch.roll(left, k * step, 2), torch.roll(right, k * step, 2))
            torch.testing.assert_close(d, torch.roll(d0, k * step, 1), rtol=1e-4, atol=2e-3)
            torch.testing.assert_close(c, torch.roll(c0, k * step, 1), rtol=1e-4, atol=2e-3)


def test_non_circular_model_is_not_roll_equivariant():
    """The equivariance test above can fail: the reference layout (zero padding, linear offsets) breaks it."""
    torch.manual_seed(0)
    left, right = _pair(2, 96, 32, seed=1)  # plain pyramid pooling gives 1x1 maps here: BN needs a batch of 2
    model = _calibrate(create_model("mcp-lite", circular_padding=False, attention_wrap=False, **TINY), left, right)
    assert not model.config.circular
    with torch.no_grad():
        d0, _ = model(left, right)
        d, _ = model(torch.roll(left, 16, 2), torch.roll(right, 16, 2))
    assert (d - torch.roll(d0, 16, 1)).abs().max() > 0.1


def test_config_round_trips_through_json():
    cfg = model_config("mcp-lite", max_disparity=48, attention_wrap=False)
    again = StereoConfig.from_dict(__import__("json").loads(cfg.to_json()))
    assert again == cfg
    with pytest.raises(TypeError, match="bogus"):
        StereoConfig.from_dict({**cfg.to_dict(), "bogus": 1})


def _bf16_modules(model):
    """The modules ``prepare_for_inference(..., "bf16")`` stores in bfloat16: the 3D network, the features after the stem."""
    yield model.volume
    yield from (c for n, c in model.feature_extraction.named_children() if n != "firstconv")


def _round_significand(t: torch.Tensor, bits: int) -> torch.Tensor:
    """``t`` rounded to ``bits`` significant bits (bfloat16 keeps 8), kept in its dtype."""
    mantissa, exponent = torch.frexp(t.float())
    return torch.ldexp(torch.round(mantissa * 2 ** bits) / 2 ** bits, exponent).to(t.dtype)


def test_bf16_inference_is_close_to_fp32():
    """The bf16 path's error is bounded by what bf16 itself costs, not by a number measured from the path.

    Reference: the fp32 model with the weights of exactly the bf16 modules rounded to bf16 and run in fp32,
    the error of storing them in bf16 alone. The bf16 path also rounds the other operand of each product, the
    activations, to the same 8 significant bits: to first order the two roundings add, so its error is at most
    twice the reference's, on the mean and on the share of pixels off by more than 1 px (random weights make the
    soft-argmin nearly one-hot, so a few pixels flip between candidates: the mean is not float noise alone).

    Measured when written: reference 0.0385 px mean (0.52 % of pixels > 1 px), the bf16 path 0.0516 px (0.65 %).
    Control, in the test: the bf16 path with its weights rounded to 7 significant bits (half bf16's precision)
    gives 0.110 px and fails the bound; the old bound of 0.5 px passed even 5 bits (0.248 px).
    """
    torch.manual_seed(0)
    left, right = _pair(1, 64, 48)
    model = _calibrate(create_model("mcp-lite", **TINY), left, right)
    with torch.no_grad():
        fp32 = prepare_for_inference(copy.deepcopy(model), "fp32")  # the same BN folding as the bf16 path
        d32, _ = fp32(left, right)
        for module in _bf16_modules(fp32):
            for p in module.parameters():
                p.copy_(p.bfloat16().float())
        d_ref, _ = fp32(left, right)
        low = prepare_for_inference(copy.deepcopy(model), "bf16")
        assert low.volume.dres0[0][0].weight.dtype == torch.bfloat16
        assert low.feature_extraction.firstconv[0][0].weight.dtype == torch.float32
        d16, c16 = low(left, right)
        for module in _bf16_modules(low):
            for p in module.parameters():
                p.copy_(_round_significand(p, 7))
        d_coarse, _ = low(left, right)

    def error(d):
        e = (d - d32).abs()
        return float(e.mean()), float((e > 1).float().mean())

    def within_bound(d):
        return all(x <= 2 * r for x, r in zip(error(d), error(d_ref)))

    assert d16.dtype == torch.float32 and d16.shape == d32.shape
    assert error(d_ref)[0] > 0  # bf16 storage changes the output: the bound is not zero
    assert within_bound(d16), (error(d16), error(d_ref))
    assert not within_bound(d_coarse), (error(d_coarse), error(d_ref))  # the control
    assert c16.min() >= 0 and c16.max() <= 1 + 1e-6
    with pytest.raises(ValueError):
        prepare_for_inference(model, "fp8")
