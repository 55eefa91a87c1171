"""The CPU inference fast paths give the reference numbers: eval attention, regression, oneDNN 3D convs, bf16."""

import copy

import pytest
import torch
import torch.nn.functional as F

from conftest import calibrated_stereo, requires_native_bf16
from mcpdepth.stereo import prepare_for_inference
from mcpdepth.stereo.attention import CircularAttention, relative_offset_index
from mcpdepth.stereo.cost_volume import concat_cost_volume
from mcpdepth.stereo.features import BasicBlock, run_in_weight_dtype
from mcpdepth.stereo.regression import regress_disparity
from mcpdepth.stereo.ring import RingConv3d, _onednn_conv


def _random_bn(module: torch.nn.Module) -> None:
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.running_mean.uniform_(-1, 1)
                m.running_var.uniform_(0.5, 2)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.5, 0.5)


@pytest.mark.parametrize("wrap,length,chunk", [(True, 6, 0), (True, 13, 1), (False, 9, 2), (False, 5, 16)])
def test_eval_attention_equals_reference_path(wrap, length, chunk):
    # the eval path folds the logits' BN and drops its shifts; the reference path applies BN (eval stats)
    torch.manual_seed(0)
    att = CircularAttention(16, heads=4, span=4, wrap=wrap, chunk=chunk)
    _random_bn(att)
    att.eval()
    x = torch.randn(2, 16, length, 5)
    with torch.no_grad():
        kqv = att.kqv_bn(att.kqv_conv(x))
        index = torch.as_tensor(relative_offset_index(length, 4, wrap).reshape(-1))
        enc = att.rel_encoding.index_select(1, index).view(8, length, length)
        seq = kqv.permute(0, 3, 1, 2).reshape(-1, 4, 8, length)
        ref = att._attend(seq, enc).view(2, 5, 16, length).permute(0, 2, 3, 1)
        fast = att(x)
    assert fast.shape == x.shape
    torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)
    assert ref.abs().max() > 0.1  # not a vacuous comparison of zeros


def _regression_reference(score, max_disparity, height, width):
    """PSMNet's regression on the whole up-sampled volume (plain trilinear, softmax, expectation)."""
    vol = F.interpolate(score[:, None], size=(max_disparity, height, width), mode="trilinear", align_corners=True)
    prob = F.softmax(vol[:, 0], dim=1)
    disp = (prob * torch.arange(max_disparity, dtype=prob.dtype).view(1, -1, 1, 1)).sum(1)
    center = torch.round(disp).clamp(1, max_disparity - 2).long()
    conf = sum(torch.gather(prob, 1, (center + k)[:, None])[:, 0] for k in (-1, 0, 1))
    return disp, conf


def test_regression_matches_full_softmax_and_backpropagates():
    torch.manual_seed(0)
    score = 3 * torch.randn(2, 6, 5, 4)
    disp, conf = regress_disparity(score, 24, 20, 16, circular=False, tile_rows=7)
    ref_disp, ref_conf = _regression_reference(score, 24, 20, 16)
    torch.testing.assert_close(disp, ref_disp, rtol=1e-5, atol=1e-4)
    same = torch.round(disp) == torch.round(ref_disp)  # the confidence window may flip where d is near .5
    assert same.float().mean() > 0.99
    torch.testing.assert_close(conf[same], ref_conf[same], rtol=1e-5, atol=1e-5)
    assert ((conf >= 0) & (conf <= 1 + 1e-6)).all()
    # train mode: the in-place softmax is replaced by out-of-place ops, gradients flow
    score.requires_grad_(True)
    d, _ = regress_disparity(score, 24, 20, 16, circular=True, tile_rows=8, with_confidence=False)
    d.sum().backward()
    assert score.grad is not None and score.grad.abs().sum() > 0


@pytest.mark.parametrize("dtype", [torch.float32, pytest.param(torch.bfloat16, marks=requires_native_bf16)])
def test_onednn_conv_equals_conv3d_on_thin_inputs(dtype):
    # C * D * H small: PyTorch's own heuristic would take its slow reference kernel here
    torch.manual_seed(0)
    x = torch.randn(1, 8, 6, 3, 10).to(dtype)
    w = torch.randn(4, 8, 3, 3, 3).to(dtype)
    b = torch.randn(4).to(dtype)
    with torch.no_grad():
        ref = F.conv3d(x.float(), w.float(), b.float(), (1, 1, 2), (1, 0, 1))
        out = _onednn_conv(x, w, b, (1, 1, 2), (1, 0, 1), (1, 1, 1), 1)
        cl = torch.channels_last_3d
        out_cl = _onednn_conv(x.contiguous(memory_format=cl), w.contiguous(memory_format=cl), b, (1, 1, 2),
                                (1, 0, 1), (1, 1, 1), 1)
    tol = dict(rtol=1e-4, atol=1e-4) if dtype == torch.float32 else dict(rtol=2e-2, atol=0.3)
    assert out.dtype == dtype and out.shape == ref.shape
    torch.testing.assert_close(out.float(), ref, **tol)
    torch.testing.assert_close(out_cl.float(), ref, **tol)


def test_bf16_without_native_onednn_takes_the_reference_kernel(monkeypatch):
    # an AVX2-only CPU: oneDNN's bf16 convolution raises there, so the fast path must not be taken
    import mcpdepth.stereo.ring as ring

    monkeypatch.setattr(ring, "bf16_convolution_native", lambda: False)
    calls = []
    monkeypatch.setattr(torch.ops.mkldnn, "_convolution_pointwise", lambda *a: calls.append(a))
    torch.manual_seed(0)
    x, w, b = torch.randn(1, 8, 6, 3, 10).bfloat16(), torch.randn(4, 8, 3, 3, 3).bfloat16(), torch.randn(4).bfloat16()
    with torch.no_grad():
        out = _onednn_conv(x, w, b, (1, 1, 2), (1, 0, 1), (1, 1, 1), 1, relu=True)
        ref = F.relu(F.conv3d(x, w, b, (1, 1, 2), (1, 0, 1)))
        assert not calls
        torch.testing.assert_close(out, ref, rtol=0, atol=0)
        _onednn_conv(x.float(), w.float(), b.float(), (1, 1, 2), (1, 0, 1), (1, 1, 1), 1)  # fp32: oneDNN
    assert len(calls) == 1


def test_ring_conv3d_gradients_still_flow():
    torch.manual_seed(0)
    conv = RingConv3d(2, 3, 3, padding=1, bias=False)
    x = torch.randn(1, 2, 4, 8, 5, requires_grad=True)
    conv(x).square().sum().backward()
    assert x.grad is not None and conv.weight.grad is not None and conv.weight.grad.abs().sum() > 0


def test_bf16_block_keeps_fp32_residual_stream():
    torch.manual_seed(0)
    block = BasicBlock(8, 8, 1, 1, circular=True)
    _random_bn(block)
    block.eval()
    x = torch.randn(1, 8, 16, 12)
    with torch.no_grad():
        ref = block(x)
        low = copy.deepcopy(block).to(torch.bfloat16)
        out = low(x)
        assert out.dtype == torch.float32
        # the identity path is exact: the error is the bf16 convolutions' only (< 1% of the residual)
        assert ((out - ref).norm() / (ref - x).norm()) < 0.02
        assert run_in_weight_dtype(low.conv1, x).dtype == torch.float32




def test_batched_views_equal_separate_feature_passes():
    model, left, right = calibrated_stereo(batch=1)
    with torch.no_grad():
        scores = model.scores(left, right)[-1]
        # the same volume from one feature pass per view
        fl, fr = model.features(left), model.features(right)
        ref = model.volume(concat_cost_volume(fl, fr, 8))[-1]
    # float noise only (oneDNN picks other kernels for a batch of 2; random weights amplify it)
    assert (scores - ref).norm() / ref.norm() < 2e-4
    torch.testing.assert_close(scores, ref, rtol=1e-2, atol=1e-2)


def test_bf16_runs_feature_blocks_in_bf16_and_bf16_3d_does_not():
    model, left, right = calibrated_stereo(batch=1)
    fast = prepare_for_inference(copy.deepcopy(model), "bf16")
    assert fast.feature_extraction.layer1[0].conv1[0][0].weight.dtype == torch.bfloat16
    assert fast.feature_extraction.firstconv[0][0].weight.dtype == torch.float32
    assert fast.attention.height_block.kqv_conv.weight.dtype == torch.float32
    only_3d = prepare_for_inference(copy.deepcopy(model), "bf16-3d")
    assert only_3d.feature_extraction.layer1[0].conv1[0][0].weight.dtype == torch.float32
    assert only_3d.volume.dres0[0][0].weight.dtype == torch.bfloat16
    with torch.no_grad():
        f_ref, f_low = model.features(left), fast.features(left)
        disp, conf = fast(left, right)
    assert f_low.dtype == torch.float32
    assert (f_low - f_ref).norm() / f_ref.norm() < 0.1
    assert disp.dtype == conf.dtype == torch.float32 and disp.shape == (1, 64, 48)
    assert torch.isfinite(disp).all() and ((disp >= 0) & (disp <= 31)).all()
    with pytest.raises(ValueError):
        prepare_for_inference(copy.deepcopy(model), "fp16")


def test_fuse_relu_folds_relu_into_ring_conv3d():
    from mcpdepth.stereo.inference import fuse_batchnorm, fuse_relu
    from mcpdepth.stereo.ring import conv_bn3d

    torch.manual_seed(0)
    seq = torch.nn.Sequential(conv_bn3d(3, 4, circular=True), torch.nn.ReLU(inplace=True),
                              conv_bn3d(4, 2, circular=True))
    _random_bn(seq)
    seq.eval()
    x = torch.randn(1, 3, 4, 12, 5)
    with torch.no_grad():
        ref = seq(x)
        fused = fuse_relu(fuse_batchnorm(copy.deepcopy(seq)))
        assert isinstance(fused[1], torch.nn.Identity) and fused[0][0].relu and not fused[2][0].relu
        out = fused(x)
        assert (fused[0](x) >= 0).all() and (fused[0](x) == 0).any()  # the ReLU is applied inside the conv
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("circular", [True, False])
@pytest.mark.parametrize("batch,channels,rows,cols,levels", [(1, 4, 8, 12, 5), (2, 3, 6, 7, 3), (1, 3, 5, 4, 6)])
def test_concat_volume_conv_equals_conv_of_the_volume(circular, batch, channels, rows, cols, levels):
    # levels > columns (last case): whole levels lie outside PSMNet's mask
    from mcpdepth.stereo.cost_volume import concat_volume_conv
    from mcpdepth.stereo.ring import conv3d

    torch.manual_seed(0)
    conv = conv3d(2 * channels, 3, 3, 1, 1, circular=circular)
    conv.bias = torch.nn.Parameter(torch.randn(3))
    left, right = torch.randn(batch, channels, rows, cols), torch.randn(batch, channels, rows, cols)
    with torch.no_grad():
        ref = conv(concat_cost_volume(left, right, levels))
        out = concat_volume_conv(left, right, levels, conv)
        if circular:  # with the ReLU post-op the fused path applies it once, after the sum
            conv.relu = True
            torch.testing.assert_close(concat_volume_conv(left, right, levels, conv), ref.relu(), rtol=1e-5,
                                       atol=1e-5)
    assert out.shape == ref.shape and out.is_contiguous(memory_format=torch.channels_last_3d)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    assert ref.abs().max() > 1


def test_concat_volume_conv_bf16_is_close_and_rejects_other_convolutions():
    from mcpdepth.stereo.cost_volume import concat_volume_conv, fusable_first_conv
    from mcpdepth.stereo.ring import conv3d

    torch.manual_seed(0)
    conv = conv3d(16, 8, 3, 1, 1, circular=True).to(torch.bfloat16)
    left, right = torch.randn(1, 8, 16, 20).bfloat16(), torch.randn(1, 8, 16, 20).bfloat16()
    with torch.no_grad():
        ref = conv(concat_cost_volume(left, right, 6)).float()
        out = concat_volume_conv(left, right, 6, conv).float()
    # each half is rounded to bf16 before the sum: a few bf16 steps (2^-8 relative) at most
    assert (out - ref).abs().mean() < 4e-3 * ref.abs().mean()
    strided = conv3d(16, 8, 3, 2, 1, circular=True)
    assert fusable_first_conv(conv) and not fusable_first_conv(strided)
    assert not fusable_first_conv(conv3d(16, 8, 1, 1, 0))
    with pytest.raises(ValueError, match="3x3x3"):
        concat_volume_conv(left.float(), right.float(), 6, strided)
    with pytest.raises(ValueError, match="input channels"):
        concat_volume_conv(left[:, :4], right[:, :4], 6, conv)


def test_model_eval_uses_the_fused_first_conv_and_matches_the_volume_path(monkeypatch):
    from mcpdepth.stereo import cost_volume, hourglass

    model, left, right = calibrated_stereo(batch=1)
    calls = []
    fused = cost_volume.concat_volume_conv
    monkeypatch.setattr(hourglass, "concat_volume_conv", lambda *a: calls.append(1) or fused(*a))
    with torch.no_grad():
        disp, conf = model(left, right)
        assert calls  # the eval forward took the fused path
        model.volume.fuse_first_conv = False
        calls.clear()
        ref_disp, ref_conf = model(left, right)
        assert not calls
    # float noise only (sums in another order; random weights amplify it, as in the batched-views test)
    assert (disp - ref_disp).norm() / ref_disp.norm() < 2e-4
    torch.testing.assert_close(disp, ref_disp, rtol=1e-2, atol=1e-2)
    torch.testing.assert_close(conf, ref_conf, rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("circular", [True, False])
def test_concat_volume_conv_gradients_equal_those_of_the_volume_path(circular):
    from mcpdepth.stereo.cost_volume import concat_volume_conv
    from mcpdepth.stereo.ring import conv3d

    torch.manual_seed(0)
    conv = conv3d(8, 3, 3, 1, 1, circular=circular)
    left = torch.randn(2, 4, 6, 9, requires_grad=True)
    right = torch.randn(2, 4, 6, 9, requires_grad=True)
    upstream = torch.randn(2, 3, 5, 6, 9)
    grads = []
    for fn in (lambda: conv(concat_cost_volume(left, right, 5)), lambda: concat_volume_conv(left, right, 5, conv)):
        grads.append(torch.autograd.grad((fn() * upstream).sum(), [left, right, conv.weight]))
    for ref, got in zip(*grads):
        assert ref.abs().max() > 0.1
        torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
