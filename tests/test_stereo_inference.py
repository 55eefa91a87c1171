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
