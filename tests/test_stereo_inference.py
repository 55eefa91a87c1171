"""prepare_for_inference: BN folding and layouts keep the fp32 result."""

import copy

import torch

from mcpdepth.stereo import prepare_for_inference
from conftest import calibrated_stereo
from mcpdepth.stereo.inference import fuse_batchnorm




def test_fused_channels_last_fp32_matches_plain_model():
    model, left, right = calibrated_stereo()
    fast = prepare_for_inference(copy.deepcopy(model), "fp32")
    n_bn = sum(isinstance(m, torch.nn.BatchNorm3d) for m in fast.modules())
    assert n_bn == 0  # every 3D BN follows a convolution and was folded
    assert fast.volume.dres0[0][0].weight.is_contiguous(memory_format=torch.channels_last_3d)
    with torch.no_grad():
        d0, c0 = model(left, right)
        d1, c1 = fast(left, right)
    torch.testing.assert_close(d1, d0, rtol=1e-4, atol=2e-3)
    # confidence windows sit at round(d): compare where both round alike (d near .5 may flip)
    same = torch.round(d1) == torch.round(d0)
    assert (~same).float().mean() < 2e-3
    torch.testing.assert_close(c1[same], c0[same], rtol=1e-4, atol=2e-4)


def test_fuse_batchnorm_conv_transpose():
    torch.manual_seed(0)
    seq = torch.nn.Sequential(torch.nn.ConvTranspose3d(4, 3, 3, stride=2, padding=1, output_padding=1, bias=False),
                              torch.nn.BatchNorm3d(3))
    with torch.no_grad():
        seq[1].running_mean.uniform_(-1, 1)
        seq[1].running_var.uniform_(0.5, 2)
        seq[1].weight.uniform_(0.5, 2)
        seq[1].bias.uniform_(-1, 1)
    seq.eval()
    x = torch.randn(1, 4, 2, 3, 3)
    with torch.no_grad():
        ref = seq(x)
        fused = fuse_batchnorm(copy.deepcopy(seq))
        assert isinstance(fused[1], torch.nn.Identity)
        torch.testing.assert_close(fused(x), ref, rtol=1e-5, atol=1e-5)


def test_flip_average_matcher_averages_the_pair_and_its_mirror():
    from mcpdepth.matching.network import NetworkMatcher

    model, left, right = calibrated_stereo(batch=1)
    plain, flipped = NetworkMatcher(model), NetworkMatcher(model, flip_average=True)
    d0, c0 = plain.match(left, right, 32.0)
    dm, cm = plain.match(left.flip(-2), right.flip(-2), 32.0)  # the pair mirrored about its baseline plane
    d, c = flipped.match(left, right, 32.0)
    torch.testing.assert_close(d, 0.5 * (d0 + dm.flip(-2)))
    torch.testing.assert_close(c, (0.5 * (c0 + cm.flip(-2))).clamp(0, 1))
    assert (d - d0).abs().max() > 1e-4  # an untrained net is not mirror-symmetric: the average is another estimate
    # the constant 3-px shift of the calibration pair is kept by both passes
    assert abs(float(d[..., 8:-8].median()) - float(d0[..., 8:-8].median())) < 0.5
