"""The reference fusion network (fusion/mode.py): parity with MODE's ModeFusion, layout, import, padding, errors.

The parity fixture holds the reference's own output (scripts/make_reference_fusion_fixture.py ran the
reference code outside this repository; docs/reference-parity.md says how to redo it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mcpdepth.errors import InputError
from mcpdepth.fusion import ModeFusionNet, load_fusion_net, mode_fusion_from_state, save_fusion_net
from mcpdepth.reference_weights import checkpoint_kind, import_reference_checkpoint

FIXTURES = Path(__file__).parent / "fixtures" / "reference_parity"


def _fixture():
    z = np.load(FIXTURES / "stage2.npz")
    weights = {k[2:]: torch.from_numpy(z[k]) for k in z.files if k.startswith("w/")}
    inputs = tuple(torch.from_numpy(z[k]) for k in ("depth", "confidence", "rgb"))
    return weights, inputs, torch.from_numpy(z["output"]), float(z["max_depth"])


def _reference_tar(tmp_path: Path, weights: dict[str, torch.Tensor]) -> Path:
    """The fixture's weights as the reference saves them: DataParallel's ``module.`` prefix, in 'state_dict'."""
    path = tmp_path / "MCPDepth_fusion_Deep360.tar"
    torch.save({"state_dict": {f"module.{k}": v for k, v in weights.items()}, "epoch": 40}, path)
    return path


def _lively(net: ModeFusionNet, seed: int) -> ModeFusionNet:
    """He-normal convolutions (the reference's init) and BN statistics away from 0 / 1, so outputs vary."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
                n = m.kernel_size[0] * m.kernel_size[1] * m.out_channels
                m.weight.copy_(torch.randn(m.weight.shape, generator=gen) * (2.0 / n) ** 0.5)
            elif isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.randn(m.running_mean.shape, generator=gen) * 0.3)
                m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen) * 1.5 + 0.5)
        last = net.depth_layer7[2]
        last.weight.mul_(0.25)
    return net.eval()


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(((a - b).abs() / b.abs()).max())


def test_parity_with_the_reference_mode_fusion(tmp_path):
    weights, (depth, conf, rgb), expected, max_depth = _fixture()
    out = tmp_path / "fusion.safetensors"
    done = import_reference_checkpoint(_reference_tar(tmp_path, weights), out, max_depth=max_depth, input_shift=0)
    assert done.kind == "fusion"
    net = load_fusion_net(out).eval()  # through the written safetensors + JSON, as predict reads it
    with torch.no_grad():
        got = net(depth, conf, rgb)
    assert got.shape == expected.shape
    assert _rel(got, expected) <= 1e-4
    # the fixture is not flat: the comparison would catch a wrong layer
    assert float(expected.std()) > 10.0


def test_parity_fails_for_a_wrong_network(tmp_path):
    """Controls: one BN statistic changed, or depth and confidence not interleaved, are far from the reference."""
    weights, (depth, conf, rgb), expected, max_depth = _fixture()
    net = mode_fusion_from_state(weights, "fixture", max_depth).eval()
    with torch.no_grad():
        assert _rel(net(depth, conf, rgb), expected) <= 1e-4
        # channel order d1..d6, c1..c6 instead of d1, c1, d2, c2, ...: mix the two stacks so the net sees it
        blocked = torch.cat([depth, conf], 1)
        assert _rel(net(blocked[:, 0::2], blocked[:, 1::2], rgb), expected) > 1e-2
    key = "depth_layer3.1.conv2.0.1.running_var"
    bad = {**weights, f"feature_extraction.{key}": weights[f"feature_extraction.{key}"] * 1.5}
    net_bad = mode_fusion_from_state(bad, "fixture", max_depth).eval()
    with torch.no_grad():
        assert _rel(net_bad(depth, conf, rgb), expected) > 1e-3


def test_full_size_layout_is_the_references():
    """Deep360's network (channels 32..256, 12 + 12 inputs): every key and shape of the reference's state dict."""
    layout = json.loads((FIXTURES / "stage2_layout.json").read_text())
    net = ModeFusionNet(6, 4, 1000.0, tuple(layout["channels"]))
    ours = {f"feature_extraction.{k}": list(v.shape) for k, v in net.state_dict().items()}
    assert ours == layout["state_dict"]
    assert sum(p.numel() for p in net.parameters()) == layout["parameters"]


def test_import_sizes_the_network_from_the_checkpoint(tmp_path):
    weights, _, _, _ = _fixture()
    done = import_reference_checkpoint(_reference_tar(tmp_path, weights), tmp_path / "f.safetensors")
    cfg = json.loads(done.config.read_text())
    assert (cfg["arch"], cfg["n_pairs"], cfg["n_cameras"], cfg["channels"]) == ("mode", 6, 4, [4, 8, 16, 32])
    assert (cfg["max_depth"], cfg["image_shift"], cfg["grid"], cfg["periodic_axis"]) == (1000.0, 3, "cassini", None)
    assert "MCPDepth_fusion_Deep360.tar" in cfg["origin"]


def test_save_load_round_trip_is_exact(tmp_path):
    net = _lively(ModeFusionNet(3, 3, 100.0, (4, 8, 16, 32), periodic_axis="v", image_shift=2), 0)
    path = save_fusion_net(net, tmp_path / "m.safetensors")
    back = load_fusion_net(path).eval()
    x = net.example_inputs(16, 8)
    with torch.no_grad():
        assert torch.equal(net(*x), back(*x))
    assert back.config == net.config


def test_image_shift_is_the_loaders_crop():
    """image_shift=s equals the unshifted net on images whose first s columns are cut and s black ones added."""
    shifted = _lively(ModeFusionNet(2, 2, 50.0, (4, 8, 16, 32), image_shift=3), 1)
    plain = ModeFusionNet(2, 2, 50.0, (4, 8, 16, 32)).eval()
    plain.load_state_dict(shifted.state_dict())
    d, c, img = shifted.example_inputs(16, 16)
    cropped = torch.nn.functional.pad(img[..., 3:], (0, 3))
    with torch.no_grad():
        assert torch.allclose(shifted(d, c, img), plain(d, c, cropped), atol=1e-5)
        assert not torch.allclose(shifted(d, c, img), plain(d, c, img), atol=1e-3)


@pytest.mark.parametrize("axis,dim", [("v", -2), ("u", -1)])
def test_periodic_padding_commutes_with_rolls_along_the_ring(axis, dim):
    net = _lively(ModeFusionNet(2, 2, 50.0, (4, 8, 16, 32), periodic_axis=axis), 2)
    x = net.example_inputs(32, 32)
    with torch.no_grad():
        out = net(*x)
        rolled = net(*(t.roll(8, dims=dim) for t in x))  # 8: a whole cell of the three poolings
    assert torch.allclose(rolled, out.roll(8, dims=dim), atol=1e-4)
    zero = ModeFusionNet(2, 2, 50.0, (4, 8, 16, 32)).eval()
    zero.load_state_dict(net.state_dict())
    with torch.no_grad():
        assert not torch.allclose(zero(*(t.roll(8, dims=dim) for t in x)), zero(*x).roll(8, dims=dim), atol=1e-3)


def test_output_range_shape_and_gradient():
    torch.manual_seed(3)
    net = ModeFusionNet(2, 3, 80.0, (4, 8, 16, 32))
    d, c, img = net.example_inputs(16, 24, batch=2)
    d = d.clone().requires_grad_(True)
    out = net(d, c, img)
    assert out.shape == (2, 16, 24)
    assert float(out.detach().min()) > 0 and float(out.detach().max()) < 80.0
    out.mean().backward()
    assert d.grad is not None and torch.isfinite(d.grad).all() and float(d.grad.abs().sum()) > 0


def test_nan_and_out_of_range_inputs_are_the_references():
    """NaN is 0 and ranges are clipped to max_depth, as the reference's inputs (nan_to_num, disp2depth's clip)."""
    net = _lively(ModeFusionNet(2, 2, 50.0, (4, 8, 16, 32)), 4)
    d, c, img = net.example_inputs(16, 16)
    wild = d.clone()
    wild[0, 0, :4] = float("nan")
    wild[0, 1, 4:8] = 500.0
    clean = wild.nan_to_num(0.0).clamp(max=50.0)
    with torch.no_grad():
        assert torch.equal(net(wild, c, img), net(clean, c, img))


def test_bad_configs_and_inputs():
    with pytest.raises(ValueError, match="twice"):
        ModeFusionNet(6, 4, 1000.0, (32, 64, 96, 256))
    with pytest.raises(ValueError, match="periodic_axis"):
        ModeFusionNet(periodic_axis="x")
    with pytest.raises(ValueError, match="grid"):
        ModeFusionNet(grid="cube")
    net = ModeFusionNet(2, 2, 50.0, (4, 8, 16, 32))
    d, c, img = net.example_inputs(16, 16)
    with pytest.raises(ValueError, match="multiples of 8"):
        net.check_inputs(d[..., :12], c[..., :12], img[..., :12])
    with pytest.raises(ValueError, match="panoramas"):
        net.check_inputs(d, c, img[:, :3])


def test_checkpoint_errors_name_the_file(tmp_path):
    weights, _, _, _ = _fixture()
    some = dict(list(weights.items())[:10])
    torch.save({"state_dict": some}, tmp_path / "part.tar")
    with pytest.raises(InputError, match="part.tar"):
        import_reference_checkpoint(tmp_path / "part.tar", tmp_path / "o.safetensors")
    torch.save({"state_dict": {"foo.weight": torch.zeros(3)}}, tmp_path / "other.tar")
    with pytest.raises(InputError, match="neither"):
        import_reference_checkpoint(tmp_path / "other.tar", tmp_path / "o.safetensors")
    with pytest.raises(InputError, match="safetensors"):
        import_reference_checkpoint(tmp_path / "other.tar", tmp_path / "o.pt")
    assert not (tmp_path / "o.safetensors").exists()
    assert checkpoint_kind({f"module.{k}": v for k, v in weights.items()}) == "fusion"


@pytest.mark.parametrize("axis", [None, "v"])
def test_onnx_export_matches_onnxruntime(tmp_path, axis):
    """Standard operators only, and onnxruntime gives the reference's output (the parity fixture's weights)."""
    import onnx  # dependencies of the package (the export): missing fails, not skips
    import onnxruntime as ort

    weights, ins, expected, max_depth = _fixture()
    net = mode_fusion_from_state(weights, "fixture", max_depth, periodic_axis=axis).eval()
    path = tmp_path / "mode.onnx"
    torch.onnx.export(net, ins, str(path), input_names=["depth", "confidence", "panoramas"], output_names=["range"],
                      opset_version=17, dynamo=False)
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    assert {n.domain for n in model.graph.node} <= {""}
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out = sess.run(None, {k: v.numpy() for k, v in zip(["depth", "confidence", "panoramas"], ins)})[0]
    with torch.no_grad():
        ref = net(*ins).numpy()
    assert np.abs(out - ref).max() < 1e-5 * float(ref.max() - ref.min())
    if axis is None:
        assert _rel(torch.from_numpy(out), expected) <= 1e-4


def test_the_inference_copy_is_the_same_function():
    """BatchNorm folded and channels-last memory: the fixture's output within float rounding, the net untouched."""
    from mcpdepth.fusion.mode import for_inference

    weights, ins, expected, max_depth = _fixture()
    for axis in (None, "v"):
        net = mode_fusion_from_state(weights, "fixture", max_depth, periodic_axis=axis).eval()
        fast = for_inference(net)
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
        assert any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
        with torch.no_grad():
            ref = net(*ins)
            got = fast(*(t.contiguous(memory_format=torch.channels_last) for t in ins))
        assert _rel(got, ref) <= 1e-5
        if axis is None:
            assert _rel(got, expected) <= 1e-4
