"""PSMNet feature extraction: residual CNN with a spatial pyramid, 1/4 resolution, 32 channels.

Module and parameter names follow PSMNet's ``feature_extraction`` (``firstconv``, ``layer1..4``,
``branch1..4``, ``lastconv``) so the public checkpoints load by name.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .ring import conv2d, conv_bn2d, ring_pad


def run_in_weight_dtype(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``module(x)`` computed in the precision of the module's weights, returned in ``x``'s precision.

    Lets a bf16 convolution sit in an fp32 network: the caller's sums stay fp32 (no-op when they match).
    """
    return module(x.to(next(module.parameters()).dtype)).to(x.dtype)


class BasicBlock(nn.Module):
    """PSMNet residual block: conv-BN-ReLU, conv-BN, add the (projected) input; no ReLU after the sum."""

    def __init__(self, cin: int, cout: int, stride: int, dilation: int, circular: bool):
        super().__init__()
        self.conv1 = nn.Sequential(conv_bn2d(cin, cout, 3, stride, 1, dilation, circular), nn.ReLU(inplace=True))
        self.conv2 = conv_bn2d(cout, cout, 3, 1, 1, dilation, circular)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # convolutions in the weights' precision; the residual stream stays in x's (fp32 when the convs are bf16:
        # rounding the sum of ~25 blocks to bf16 is what made all-bf16 features drift)
        y = x.to(self.conv1[0][0].weight.dtype)
        out = self.conv2(self.conv1(y)).to(x.dtype)
        return out + (x if self.downsample is None else self.downsample(y).to(x.dtype))


class PyramidBranch(nn.Sequential):
    """One spatial-pyramid branch: average pooling, 1x1 conv-BN-ReLU, bilinear back to the input size.

    Plain mode is PSMNet's: non-overlapping ``k x k`` windows (clipped to the map), up-sampled with
    ``align_corners=True`` (as the reference MCPDepth code). In circular mode the pooling along the ring
    is a sliding ``k``-row box filter that wraps around (stride 1, so the branch commutes with rolls
    along H); W keeps PSMNet's blocks. The children are ``[pooling placeholder, convbn, relu]`` so the
    parameters keep PSMNet's names (``branchN.1.0.weight``...).
    """

    def __init__(self, cin: int, cout: int, kernel: int, circular: bool):
        super().__init__(nn.Identity(), conv_bn2d(cin, cout, 1, 1, 0), nn.ReLU(inplace=True))
        self.kernel = kernel
        self.circular = circular

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = int(x.shape[-2]), int(x.shape[-1])
        kh, kw = min(self.kernel, h), min(self.kernel, w)
        if self.circular:
            pooled = F.avg_pool2d(x, (1, kw), stride=(1, kw))
            pooled = F.avg_pool2d(ring_pad(pooled, kh // 2, kh - 1 - kh // 2), (kh, 1), stride=1)
        else:
            pooled = F.avg_pool2d(x, (kh, kw), stride=(kh, kw))
        y = self[2](self[1](pooled.to(self[1][0].weight.dtype))).to(pooled.dtype)
        return F.interpolate(y, size=(h, w), mode="bilinear", align_corners=True)


class FeatureExtraction(nn.Module):
    """PSMNet's feature CNN: ``(B, 3, H, W)`` normalized image -> ``(B, C, H/4, W/4)`` features.

    Args:
        stem_channels: channels of the three stem convolutions (first one stride 2).
        layer_channels: channels of the four residual layers (layer2 has stride 2, layer4 dilation 2).
        layer_blocks: blocks per layer.
        spp_channels: channels per pyramid branch.
        spp_kernels: pooling windows of ``branch1..branch4``, in feature pixels.
        out_channels: channels of the output features.
        circular: wrap every convolution and the pyramid pooling along H.
    """

    def __init__(self, stem_channels: int = 32, layer_channels: tuple[int, int, int, int] = (32, 64, 128, 128),
                 layer_blocks: tuple[int, int, int, int] = (3, 16, 3, 3), spp_channels: int = 32,
                 spp_kernels: tuple[int, int, int, int] = (64, 32, 16, 8), out_channels: int = 32,
                 circular: bool = False):
        super().__init__()
        s = stem_channels
        self.firstconv = nn.Sequential(
            conv_bn2d(3, s, 3, 2, 1, 1, circular), nn.ReLU(inplace=True),
            conv_bn2d(s, s, 3, 1, 1, 1, circular), nn.ReLU(inplace=True),
            conv_bn2d(s, s, 3, 1, 1, 1, circular), nn.ReLU(inplace=True))
        strides, dilations = (1, 2, 1, 1), (1, 1, 1, 2)
        cin = s
        layers = []
        for cout, n, stride, dil in zip(layer_channels, layer_blocks, strides, dilations):
            blocks = [BasicBlock(cin, cout, stride, dil, circular)]
            blocks += [BasicBlock(cout, cout, 1, dil, circular) for _ in range(n - 1)]
            layers.append(nn.Sequential(*blocks))
            cin = cout
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        c4 = layer_channels[3]
        self.branch1, self.branch2, self.branch3, self.branch4 = (
            PyramidBranch(c4, spp_channels, k, circular) for k in spp_kernels)
        cat = layer_channels[1] + c4 + 4 * spp_channels
        self.lastconv = nn.Sequential(conv_bn2d(cat, c4, 3, 1, 1, 1, circular), nn.ReLU(inplace=True),
                                      conv2d(c4, out_channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` sets the precision of the sums between layers; each convolution runs in its weights' precision."""
        out = self.layer1(run_in_weight_dtype(self.firstconv, x))
        raw = self.layer2(out)
        skip = self.layer4(self.layer3(raw))
        # PSMNet's concatenation order: raw, skip, then the branches from the finest pooling to the coarsest
        branches = [self.branch4(skip), self.branch3(skip), self.branch2(skip), self.branch1(skip)]
        return run_in_weight_dtype(self.lastconv, torch.cat([raw, skip, *branches], dim=1))
