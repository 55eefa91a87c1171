"""The learned fusion network and its loss: shapes, range, gradients, save/load, ONNX parity."""

import json

import numpy as np
import pytest
import torch

from mcpdepth.errors import InputError
from mcpdepth.fusion import FusionNet, load_fusion_net, save_fusion_net, silog_loss

SMALL = (8, 16, 32, 64)


def _net(**kw):
    torch.manual_seed(0)
    return FusionNet(n_pairs=6, n_cameras=4, max_depth=20.0, channels=SMALL, **kw)


def test_channels_from_the_rig_and_output_range():
    net = _net()
    assert net.config.depth_in == 12 and net.config.image_in == 12  # Deep360: 6 pairs, 4 cameras
    assert net.depth_encoder[0][0].conv.in_channels == 12 and net.image_encoder[0][0].conv.in_channels == 12
    d, c, img = net.example_inputs(16, 32, batch=2)
    net.check_inputs(d, c, img)
    with torch.no_grad():
        out = net.eval()(d, c, img)
        # the net sees depth / max_depth and returns a fraction of max_depth: the same weights with twice the
        # max depth, fed twice the depths, give exactly twice the output (a wrong scale on either side fails)
        twice = FusionNet(n_pairs=6, n_cameras=4, max_depth=40.0, channels=SMALL)
        twice.load_state_dict(net.state_dict())
        out2 = twice.eval()(2 * d, c, img)
    assert out.shape == (2, 16, 32)
    torch.testing.assert_close(out2, 2 * out, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError):
        net.check_inputs(d[:, :5], c[:, :5], img)
    with pytest.raises(ValueError):
        net.check_inputs(d[..., :12], c[..., :12], img[..., :12])  # width not a multiple of 8


def test_convolutions_wrap_around_the_seam():
    # ERP is periodic in u: a rolled input gives the rolled output (8 = a multiple of the total stride);
    # a network with zero padding at the seam does not (so the check can tell them apart)
    for axis, equivariant in (("u", True), (None, False)):
        net = _net(periodic_axis=axis).eval()
        d, c, img = net.example_inputs(16, 32)
        with torch.no_grad():
            out = net(d, c, img)
            rolled = net(*(torch.roll(x, 8, dims=-1) for x in (d, c, img)))
        err = float((rolled - torch.roll(out, 8, dims=-1)).abs().max())
        assert (err < 1e-5) if equivariant else (err > 1e-3), (axis, err)


def test_gradients_reach_both_encoders():
    net = _net()
    d, c, img = net.example_inputs(16, 32, batch=2)
    target = torch.rand(2, 16, 32) * 19 + 0.5
    loss = silog_loss(net(d, c, img), target)
    loss.backward()
    assert torch.isfinite(loss) and loss > 0
    for name in ("depth_encoder.0.0.conv.weight", "image_encoder.0.0.conv.weight", "head.weight"):
        g = dict(net.named_parameters())[name].grad
        assert g is not None and g.abs().sum() > 0, name


def test_silog_loss_values():
    t = torch.tensor([1.0, 2.0, 4.0, 8.0])
    # a constant log ratio g = log 2: mean(g²) - 0.5 mean(g)² = 0.5 log² 2; scale-invariant form: 0
    assert float(silog_loss(2 * t, t)) == pytest.approx(0.5 * np.log(2) ** 2)
    assert float(silog_loss(2 * t, t, variance_focus=1.0)) == pytest.approx(0.0, abs=1e-7)
    p = torch.tensor([1.0, 1.0, 4.0, 8.0])
    g = np.log([1.0, 0.5, 1.0, 1.0])
    assert float(silog_loss(p, t)) == pytest.approx(np.mean(g ** 2) - 0.5 * np.mean(g) ** 2, rel=1e-6)
    mask = torch.tensor([True, False, True, True])
    assert float(silog_loss(p, t, mask)) == pytest.approx(0.0, abs=1e-7)  # the one wrong pixel is masked
    empty = silog_loss(p.requires_grad_(), torch.zeros(4))
    assert float(empty) == 0 and empty.requires_grad


def test_save_load_round_trip(tmp_path):
    net = _net(periodic_axis="v").eval()
    path = save_fusion_net(net, tmp_path / "fusion.safetensors")
    cfg = json.loads((tmp_path / "fusion.json").read_text())
    assert cfg["n_pairs"] == 6 and cfg["channels"] == list(SMALL) and cfg["periodic_axis"] == "v"
    back = load_fusion_net(path).eval()
    ins = net.example_inputs(16, 32)
    torch.testing.assert_close(back(*ins), net(*ins))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fusion.json", "fusion.safetensors"]  # no temp files


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_fusion_net(tmp_path / "missing.safetensors")
    path = save_fusion_net(_net(), tmp_path / "f.safetensors")
    path.write_bytes(b"not safetensors")
    with pytest.raises(InputError, match="f.safetensors"):
        load_fusion_net(path)
    other = save_fusion_net(FusionNet(3, 3, 20.0, channels=SMALL), tmp_path / "g.safetensors")
    (tmp_path / "g.json").write_text(json.dumps({**json.loads((tmp_path / "f.json").read_text())}))
    with pytest.raises(InputError, match="do not fit"):
        load_fusion_net(other)


def test_onnx_export_matches_onnxruntime(tmp_path):
    import onnx  # dependencies of the package (the export): missing fails, not skips
    import onnxruntime as ort
    net = _net().eval()
    # perturbed weights: the untrained net's output spans only 9.52-9.54 m, which a tolerance could swallow
    torch.manual_seed(1)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
    ins = net.example_inputs(16, 32)
    path = tmp_path / "fusion.onnx"
    torch.onnx.export(net, ins, str(path), input_names=["depth", "confidence", "panoramas"], output_names=["range"],
                      opset_version=17, dynamo=False)
    model = onnx.load(str(path))
    assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= 17
    assert {n.domain for n in model.graph.node} <= {""}  # standard ops only
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out = sess.run(None, {k: v.numpy() for k, v in zip(["depth", "confidence", "panoramas"], ins)})[0]
    with torch.no_grad():
        ref = net(*ins).numpy()
    spread = float(ref.max() - ref.min())
    assert spread > 2.0  # metres of the 20 m range: a wrong graph cannot hide in the tolerance
    # float32 graphs of the same ops: the error is rounding, far below 1e-5 of the output's spread
    assert np.abs(out - ref).max() < 1e-5 * spread, (np.abs(out - ref).max(), spread)


def _select(n_pairs=3, n_cameras=3, **kw):
    torch.manual_seed(0)
    return FusionNet(n_pairs=n_pairs, n_cameras=n_cameras, max_depth=100.0, channels=SMALL, head="select", **kw)


def _select_inputs(net, h=16, w=32, batch=1):
    d, c, img, prec, prior, prior_c = net.example_inputs(h, w, batch)
    d = d * 0.05 + 0.5  # 0.5..5.5 m, where a sigmoid over 0..100 m would be coarse
    return d, c, img, prec, d.median(dim=1).values, prior_c


def test_select_head_starts_at_the_classical_fusion():
    from mcpdepth.fusion.network import PRIOR_LOGIT

    net = _select().eval()
    assert net.config.depth_in == 12 and net.config.head_out == 5  # 3 x (3 pairs + prior); 4 logits + correction
    d, c, img, prec, prior, prior_c = _select_inputs(net)
    net.check_inputs(d, c, img, prec, prior, prior_c)
    with torch.no_grad():
        out = net(d, c, img, precision=prec, prior=prior, prior_confidence=prior_c)
    # weights e^6 : 1 : 1 : 1 on (prior, pairs) in the log domain, correction tanh(0) = 0
    w_prior = np.exp(PRIOR_LOGIT) / (np.exp(PRIOR_LOGIT) + 3)
    expected = torch.exp(w_prior * prior.log() + (1 - w_prior) / 3 * d.log().sum(1))
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-6)


def test_select_head_ignores_missing_candidates_and_stays_in_their_range():
    net = _select()
    torch.nn.init.normal_(net.head.weight, std=0.5)  # a "trained" head: any weights, any correction
    d, c, img, prec, prior, prior_c = _select_inputs(net)
    d[:, 0, :, :8] = 0.0  # pair 0 has no candidate in these columns
    prior[:, :2] = 0.0  # no candidate at all in the first two rows
    d[:, :, :2] = 0.0
    with torch.no_grad():
        out = net(d, c, img, precision=prec, prior=prior, prior_confidence=prior_c)
        # a missing candidate's stored value does not matter (only r > 0 counts)
        d2 = d.clone()
        d2[:, 0, :, :8] = -5.0
        torch.testing.assert_close(net(d2, c, img, precision=prec, prior=prior, prior_confidence=prior_c), out)
    assert (out[:, :2] == 0).all()
    r = torch.cat([d, prior[:, None]], 1)[:, :, 2:]
    lo = torch.where(r > 0, r, torch.inf).amin(1) * np.exp(-net.config.residual)
    hi = r.amax(1) * np.exp(net.config.residual)
    body = out[:, 2:]
    assert (body >= lo * (1 - 1e-5)).all() and (body <= hi * (1 + 1e-5)).all()


def test_select_head_gradients_and_input_checks():
    from mcpdepth.fusion import log_l1_loss

    net = _select()
    d, c, img, prec, prior, prior_c = _select_inputs(net, batch=2)
    out = net(d, c, img, precision=prec, prior=prior, prior_confidence=prior_c)
    loss = log_l1_loss(out, prior * 1.3)
    assert float(loss) == pytest.approx(float((out.log() - (prior * 1.3).log()).abs().mean()), rel=1e-6)
    loss.backward()
    # the zero-initialised head gets a gradient at once, and through it the encoders at the next step
    assert net.head.weight.grad.abs().sum() > 0 and net.head.bias.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="select"):
        net(d, c, img)
    with pytest.raises(ValueError, match="precision"):
        net.check_inputs(d, c, img, prec[:, :2], prior, prior_c)
    with pytest.raises(ValueError, match="prior"):
        net.check_inputs(d, c, img, prec, prior[..., :8], prior_c)
    with pytest.raises(ValueError, match="head"):
        FusionNet(3, 3, 100.0, head="median")


def test_select_head_save_load_round_trip(tmp_path):
    net = _select(residual=0.1).eval()
    torch.nn.init.normal_(net.head.weight, std=0.1)
    path = save_fusion_net(net, tmp_path / "fusion.safetensors")
    cfg = json.loads((tmp_path / "fusion.json").read_text())
    assert cfg["head"] == "select" and cfg["residual"] == 0.1
    back = load_fusion_net(path).eval()
    ins = _select_inputs(net)
    kw = dict(precision=ins[3], prior=ins[4], prior_confidence=ins[5])
    with torch.no_grad():
        torch.testing.assert_close(back(*ins[:3], **kw), net(*ins[:3], **kw))


def test_select_head_onnx_export_matches_onnxruntime(tmp_path):
    import onnx  # dependencies of the package (the export): missing fails, not skips
    import onnxruntime as ort

    class Positional(torch.nn.Module):  # torch.onnx passes positional inputs
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, d, c, img, prec, prior, prior_c):
            return self.net(d, c, img, precision=prec, prior=prior, prior_confidence=prior_c)

    net = _select()
    torch.nn.init.normal_(net.head.weight, std=0.3)
    wrapped = Positional(net).eval()
    ins = _select_inputs(net)
    ins[0][:, 1, :, :4] = 0.0  # some missing candidates go through the mask
    names = ["depth", "confidence", "panoramas", "precision", "prior", "prior_confidence"]
    path = tmp_path / "fusion_select.onnx"
    torch.onnx.export(wrapped, ins, str(path), input_names=names, output_names=["range"], opset_version=17,
                      dynamo=False)
    assert {n.domain for n in onnx.load(str(path)).graph.node} <= {""}
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out = sess.run(None, {k: v.numpy() for k, v in zip(names, ins)})[0]
    with torch.no_grad():
        ref = wrapped(*ins).numpy()
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4)


def test_fusion_weights_errors_name_the_file_given(tmp_path):
    from mcpdepth.errors import InputError
    from mcpdepth.fusion import load_fusion_net

    (tmp_path / "evil.pth").write_bytes(b"\x80\x04pickle")
    with pytest.raises(InputError, match=r"evil\.pth: a legacy pickle checkpoint") as e:
        load_fusion_net(tmp_path / "evil.pth")
    assert "evil.json" not in str(e.value)
    (tmp_path / "junk.safetensors").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError, match=r"junk\.safetensors: not a safetensors file") as e:
        load_fusion_net(tmp_path / "junk.safetensors")
    assert "junk.json" not in str(e.value)
