"""Building blocks of the stereo network: ring convolutions, cost volume, interpolation, regression, attention."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from mcpdepth.stereo.attention import AttentionBlock, CircularAttention, relative_offset_index
from mcpdepth.stereo.cost_volume import concat_cost_volume
from mcpdepth.stereo.regression import confidence_from_probabilities, regress_disparity
from mcpdepth.stereo.ring import RingConv2d, RingConv3d, RingConvTranspose3d, ring_pad, upsample_linear


def test_ring_pad_wraps_rows():
    x = torch.arange(12.0).view(1, 1, 4, 3)
    y = ring_pad(x, 2, 1)
    assert y.shape == (1, 1, 7, 3)
    np.testing.assert_array_equal(y[0, 0, :, 0].numpy(), [6, 9, 0, 3, 6, 9, 0])
    with pytest.raises(ValueError):
        ring_pad(x, 5, 0)


def test_ring_conv2d_equals_conv_on_wrapped_input_and_commutes_with_roll():
    torch.manual_seed(0)
    conv = RingConv2d(3, 4, 3, stride=2, padding=2, dilation=2, bias=False)
    x = torch.randn(2, 3, 8, 6)
    ref = F.conv2d(torch.cat([x[:, :, -2:], x, x[:, :, :2]], 2), conv.weight, stride=2, padding=(0, 2), dilation=2)
    torch.testing.assert_close(conv(x), ref)
    torch.testing.assert_close(conv(torch.roll(x, 4, 2)), torch.roll(conv(x), 2, 2))


def test_ring_conv3d_commutes_with_roll_and_plain_does_not():
    torch.manual_seed(0)
    ring = RingConv3d(2, 3, 3, stride=2, padding=1)
    plain = torch.nn.Conv3d(2, 3, 3, stride=2, padding=1)
    plain.load_state_dict(ring.state_dict())
    x = torch.randn(1, 2, 4, 8, 6)
    torch.testing.assert_close(ring(torch.roll(x, 2, 3)), torch.roll(ring(x), 1, 3))
    assert not torch.allclose(plain(torch.roll(x, 2, 3)), torch.roll(plain(x), 1, 3), atol=1e-4)
    # away from the ring's ends both agree
    torch.testing.assert_close(ring(x)[..., 1:-1, :], plain(x)[..., 1:-1, :])


@pytest.mark.parametrize("rows,stride,dilation", [(5, 1, 1), (8, 1, 1), (12, 2, 1), (13, 1, 2), (16, 2, 2)])
def test_ring_conv3d_edge_fix_equals_wrapped_padding(rows, stride, dilation):
    torch.manual_seed(0)
    conv = RingConv3d(2, 3, 3, stride=stride, padding=dilation, dilation=dilation)
    x = torch.randn(1, 2, 3, rows, 4)
    ref = F.conv3d(ring_pad(x, dilation, dilation), conv.weight, conv.bias, stride, (dilation, 0, dilation), dilation)
    torch.testing.assert_close(conv(x), ref)
    with torch.no_grad():
        traced = torch.jit.trace(conv, x)  # the export path (concatenation instead of in-place rows)
    torch.testing.assert_close(traced(x), ref)


def test_ring_conv_transpose3d_is_circular_transpose_of_strided_ring_conv():
    torch.manual_seed(0)
    up = RingConvTranspose3d(3, 2, 3, stride=2, padding=1, output_padding=1, bias=False)
    x = torch.randn(1, 3, 2, 4, 4)
    y = up(x)
    assert y.shape == (1, 2, 4, 8, 8)
    torch.testing.assert_close(up(torch.roll(x, 1, 3)), torch.roll(y, 2, 3))
    # adjoint of the ring conv with the same weights: <conv(z), x> == <z, convT(x)>
    down = RingConv3d(2, 3, 3, stride=2, padding=1, bias=False)
    down.weight.data = up.weight.data.clone()
    z = torch.randn(1, 2, 4, 8, 8)
    torch.testing.assert_close((down(z) * x).sum(), (z * y).sum(), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError):
        RingConvTranspose3d(3, 2, 4, stride=2, padding=1, output_padding=1)


def test_ring_conv_transpose3d_fast_path_matches_the_export_graph():
    """In place on a contiguous output (eager) vs pad-run-slice (tracing/ONNX): the same numbers."""
    torch.manual_seed(1)
    up = RingConvTranspose3d(4, 3, 3, stride=2, padding=1, output_padding=1, bias=True).eval()
    x = torch.randn(2, 4, 3, 6, 5)
    with torch.no_grad():
        y = up(x)
        ref = torch.nn.ConvTranspose3d.forward(up, ring_pad(x, 0, 1)).narrow(-2, 0, 12)
    assert y.is_contiguous()
    torch.testing.assert_close(y, ref)


def test_cost_volume_matches_psmnet_loop():
    torch.manual_seed(0)
    left, right = torch.randn(2, 3, 5, 9), torch.randn(2, 3, 5, 9)
    levels = 4
    ref = torch.zeros(2, 6, levels, 5, 9)
    for d in range(levels):  # the reference construction, one level at a time
        ref[:, :3, d, :, d:] = left[:, :, :, d:]
        ref[:, 3:, d, :, d:] = right[:, :, :, : 9 - d]
    for fmt in (torch.contiguous_format, torch.channels_last_3d):
        vol = concat_cost_volume(left, right, levels, memory_format=fmt)
        assert vol.is_contiguous(memory_format=fmt)
        torch.testing.assert_close(vol, ref, rtol=0, atol=0)


@pytest.mark.parametrize("align_corners", [True, False])
def test_upsample_linear_matches_interpolate_and_tiles(align_corners):
    torch.manual_seed(0)
    x = torch.randn(2, 3, 7, 5)
    ref = F.interpolate(x, size=(17, 5), mode="bilinear", align_corners=align_corners)
    torch.testing.assert_close(upsample_linear(x, 17, 2, align_corners), ref)
    tiles = torch.cat([upsample_linear(x, 17, 2, align_corners, start=a, stop=min(a + 4, 17)) for a in range(0, 17, 4)], 2)
    torch.testing.assert_close(tiles, ref)


def test_upsample_linear_circular_is_periodic():
    x = torch.randn(1, 2, 6, 3)
    y = upsample_linear(x, 24, 2, align_corners=False, circular=True)
    torch.testing.assert_close(upsample_linear(torch.roll(x, 1, 2), 24, 2, False, True), torch.roll(y, 4, 2))
    # the first output row lies between the last and the first input rows (3/8 from row 0 toward row -1)
    torch.testing.assert_close(y[:, :, 0], 0.625 * x[:, :, 0] + 0.375 * x[:, :, -1])


def test_tiled_regression_equals_full_trilinear_softmax():
    torch.manual_seed(0)
    score = torch.randn(1, 8, 6, 5) * 3
    full = F.interpolate(score[:, None], size=(32, 24, 20), mode="trilinear", align_corners=True)[:, 0]
    prob = F.softmax(full, 1)
    ref = (prob * torch.arange(32.0).view(1, -1, 1, 1)).sum(1)
    for tile in (5, 24):
        disp, conf = regress_disparity(score, 32, 24, 20, circular=False, tile_rows=tile)
        torch.testing.assert_close(disp, ref, rtol=1e-5, atol=1e-4)
        torch.testing.assert_close(conf, confidence_from_probabilities(prob, ref, dim=1), rtol=1e-5, atol=1e-5)
    # circular regression commutes with rolling the score rows
    d0, c0 = regress_disparity(score, 32, 24, 20, circular=True, tile_rows=7)
    d1, c1 = regress_disparity(torch.roll(score, 2, 2), 32, 24, 20, circular=True, tile_rows=7)
    torch.testing.assert_close(d1, torch.roll(d0, 8, 1))
    torch.testing.assert_close(c1, torch.roll(c0, 8, 1))


def test_confidence_three_nearest_without_double_counting():
    p = torch.tensor([[0.5, 0.2, 0.1, 0.1, 0.1]]).T[None]   # (1, 5, 1) hypotheses along dim 1
    cases = {0.0: 0.8, 0.4: 0.8, 1.0: 0.8, 2.0: 0.4, 2.6: 0.3, 4.0: 0.3}  # ends: window moves inside
    for d, expected in cases.items():
        c = confidence_from_probabilities(p, torch.tensor([[d]]), dim=1)
        assert c.item() == pytest.approx(expected)


def test_relative_offset_index():
    lin = relative_offset_index(5, 8, wrap=False) - 7
    np.testing.assert_array_equal(lin[0], [0, 1, 2, 3, 4])
    circ = relative_offset_index(6, 8, wrap=True) - 7
    np.testing.assert_array_equal(circ[0], [0, 1, 2, -3, -2, -1])
    np.testing.assert_array_equal(circ[4], [2, -3, -2, -1, 0, 1])
    # a ring longer than the table: offsets clamp to +-(span-1)
    long = relative_offset_index(20, 4, wrap=True) - 3
    assert long.min() == -3 and long.max() == 3 and long[0, 10] == -3


def _attention_by_formula(att: CircularAttention, x: torch.Tensor) -> torch.Tensor:
    """Eq. (2) of the paper evaluated one query at a time (eval-mode BN written out)."""
    b, c, length, w = x.shape
    kqv = att.kqv_bn(att.kqv_conv(x))
    dh, half, heads = att.dh, att.dh // 2, att.heads
    idx = relative_offset_index(length, att.span, att.wrap)
    bn = att.logits_bn
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    shift = bn.bias - bn.running_mean * scale
    out = torch.zeros(b, c, length, w)
    for bi in range(b):
        for col in range(w):
            for h in range(heads):
                blk = kqv[bi, h * 2 * dh:(h + 1) * 2 * dh, :, col]
                k, q, v = blk[:half], blk[half:2 * half], blk[2 * half:]
                rel = att.rel_encoding
                for o in range(length):
                    r_po = rel[:, idx[o]]                 # offsets p - o, (2dh, L)
                    r_op = rel[:, idx[:, o]]              # offsets o - p
                    qk = q[:, o] @ k
                    qr = q[:, o] @ r_po[:half]
                    kr = (k * r_op[half:2 * half]).sum(0)
                    logit = (scale[h] * qk + shift[h] + scale[heads + h] * qr + shift[heads + h]
                             + scale[2 * heads + h] * kr + shift[2 * heads + h])
                    a = torch.softmax(logit, 0)
                    out[bi, h * dh:(h + 1) * dh, o, col] = (v + r_po[2 * half:]) @ a
    return out


@pytest.mark.parametrize("wrap", [False, True])
def test_attention_matches_formula(wrap):
    torch.manual_seed(0)
    att = CircularAttention(8, heads=2, span=6, wrap=wrap, chunk=2)
    with torch.no_grad():
        att.logits_bn.running_mean.uniform_(-1, 1)
        att.logits_bn.running_var.uniform_(0.5, 2)
        att.logits_bn.weight.uniform_(0.5, 1.5)
    att.eval()
    x = torch.randn(1, 8, 5, 3)
    with torch.no_grad():
        torch.testing.assert_close(att(x), _attention_by_formula(att, x), rtol=1e-4, atol=1e-5)


def test_attention_circularity_any_ring_length():
    torch.manual_seed(0)
    block = AttentionBlock(16, heads=8, span=4, wrap=True).eval()
    linear = AttentionBlock(16, heads=8, span=4, wrap=False).eval()
    linear.load_state_dict(block.state_dict())
    for length in (6, 13):  # shorter and longer than the table (2 * span - 1 = 7)
        x = torch.randn(1, 16, length, 4)
        with torch.no_grad():
            y = block(x)
            assert y.shape == x.shape
            torch.testing.assert_close(block(torch.roll(x, 3, 2)), torch.roll(y, 3, 2), rtol=1e-5, atol=1e-5)
            assert not torch.allclose(linear(torch.roll(x, 3, 2)), torch.roll(linear(x), 3, 2), atol=1e-3)
    # train mode: one BN batch over all columns, same output shape
    block.train()
    assert block(torch.randn(2, 16, 6, 3)).shape == (2, 16, 6, 3)
    assert math.isfinite(block(torch.randn(2, 16, 6, 3)).sum().item())
