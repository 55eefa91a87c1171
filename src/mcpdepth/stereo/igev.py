"""IGEV-Stereo (Xu et al., CVPR 2023, "Iterative Geometry Encoding Volume for Stereo Matching") on the ring.

Written for this project from the paper and the official repository's architecture (gangweiX/IGEV,
``IGEV-Stereo/core``); module and parameter names follow the official checkpoint's layout so its weights
map by name (:mod:`mcpdepth.stereo.igev_weights`). Pair images are ``(B, 3, H, W)`` with the 360° axis along
H (the ring); disparity is along W (a point at column ``u`` of the left image is at ``u - d`` in the right).

Network (all at 1/4 of the input unless said otherwise):

1. ``feature``: a MobileNetV2 encoder (the official's timm ``mobilenetv2_100`` layout, randomly initialized
   here: no hub weights) to 1/32, then up-sampling blocks back to 1/4 -> features at 1/4, 1/8, 1/16, 1/32;
   ``stem_2`` / ``stem_4``: two small convolution stems (1/2, 1/4) whose 1/4 output is concatenated to the
   1/4 features. The project's circular attention (``attention``) runs on these 1/4 features.
2. ``conv`` + ``desc``: matching descriptors; group-wise correlation (``volume_channels`` groups) over
   ``max_disparity / 4`` levels, ``corr_stem``, ``corr_feature_att`` and ``cost_agg`` (a light 3D hourglass
   guided by the encoder's features) give the geometry encoding volume (GEV, ``(B, 8, D/4, H/4, W/4)``);
   ``classifier`` + soft-argmin over it give the initial disparity.
3. ``cnet`` (context network: ResNet-like, batch norm) gives the ConvGRUs' initial hidden states and
   context at 1/4, 1/8 and 1/16; ``update_block`` (three ConvGRUs) refines the disparity ``iters`` times,
   each time looking up the combined volume (GEV plus the all-pairs correlation of the descriptors, a
   ``corr_levels`` pyramid pooled along disparity) within ``corr_radius`` of the current disparity, by
   linear interpolation along the disparity axis (a gather, no custom operator).
4. Convex up-sampling (``spx_2_gru`` / ``spx_gru``): each full-resolution pixel is a softmax-weighted sum
   of the 3x3 1/4-scale neighbourhood's disparities (times 4). In train mode the initial disparity is
   up-sampled the same way from the features (``spx_4`` / ``spx_2`` / ``spx``).

Circularity: with ``circular_padding`` every 2D and 3D convolution and transposed convolution, the
average pooling between GRU levels, the 3x3 unfold of the up-sampling and the bilinear up-sampling
between GRU levels wrap along H; the correlation and its lookups are per row (they never mix rows), the
instance norms are global. With wrapped attention the network commutes with rolls along H by multiples
of 32 rows (:attr:`IGEVStereo.size_multiple`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .attention import AttentionBlock
from .igev_config import IGEV_RING_MULTIPLE, IGEV_WIDTH_MULTIPLE, IGEVConfig
from .regression import confidence_from_probabilities
from .ring import RingConv2d, RingConv3d, ring_pad, upsample_linear

#: the official's LeakyReLU (``nn.LeakyReLU()``: slope 0.01)
LEAKY_SLOPE = 0.01


# --------------------------------------------------------------------------------------------- ring layers


def conv(dims: int, cin: int, cout: int, kernel_size, stride=1, padding=0, bias: bool = True, groups: int = 1,
         circular: bool = False) -> nn.Module:
    """A 2D (``dims=2``) or 3D convolution; its padding along H wraps when ``circular`` (and it pads)."""
    pad = padding if isinstance(padding, tuple) else (padding,) * dims
    ring = circular and pad[-2] > 0
    if dims == 2:
        cls = RingConv2d if ring else nn.Conv2d
    else:
        cls = RingConv3d if ring else nn.Conv3d
    return cls(cin, cout, kernel_size, stride=stride, padding=padding, bias=bias, groups=groups)


class _RingTranspose:
    """Transposed convolution (kernel 4, stride 2, padding 1 along H) whose output wraps around the ring.

    Input row ``i`` scatters to output rows ``2i - 1 .. 2i + 2``; the plain layer drops rows ``-1`` and
    ``2n``, which on a ring are rows ``2n - 1`` and ``0``. Wrapping one input row onto each end and growing
    the padding along H by one stride keeps the output size and puts them there (a Concat and a plain
    ConvTranspose in an exported graph).
    """

    def _check(self) -> None:
        if (self.kernel_size[-2], self.stride[-2], self.padding[-2]) != (4, 2, 1):
            raise ValueError("ring transposed convolutions support kernel 4, stride 2, padding 1 along H")

    def _ring_args(self):
        padding = list(self.padding)
        padding[-2] += self.stride[-2]
        return self.weight, self.bias, self.stride, tuple(padding), self.output_padding, self.groups, self.dilation


class RingConvTranspose2d(_RingTranspose, nn.ConvTranspose2d):
    """``nn.ConvTranspose2d`` (kernel 4, stride 2, padding 1) wrapping along H of ``(B, C, H, W)``."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._check()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv_transpose2d(ring_pad(x, 1, 1), *self._ring_args())


class RingConvTranspose3d(_RingTranspose, nn.ConvTranspose3d):
    """``nn.ConvTranspose3d`` (kernel 4, stride 2, padding 1) wrapping along H of ``(B, C, D, H, W)``."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._check()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv_transpose3d(ring_pad(x, 1, 1), *self._ring_args())


def deconv(dims: int, cin: int, cout: int, bias: bool = True, circular: bool = False) -> nn.Module:
    """The 2x up-sampling transposed convolution of IGEV (kernel 4, stride 2, padding 1)."""
    if dims == 2:
        cls = RingConvTranspose2d if circular else nn.ConvTranspose2d
    else:
        cls = RingConvTranspose3d if circular else nn.ConvTranspose3d
    return cls(cin, cout, 4, stride=2, padding=1, bias=bias)


def ring_avg_pool2x(x: torch.Tensor, circular: bool) -> torch.Tensor:
    """The official ``pool2x`` (3x3 average, stride 2, padding 1, zeros counted) with H wrapped: ``(B, C, H, W)``
    -> ``(B, C, H/2, W/2)``."""
    if not circular:
        return F.avg_pool2d(x, 3, stride=2, padding=1)
    return F.avg_pool2d(ring_pad(x, 1, 1), 3, stride=2, padding=(0, 1))


def _size(x: torch.Tensor) -> tuple[int, int]:
    """``(H, W)`` of ``x`` as Python ints (constants in a traced graph)."""
    return int(x.shape[-2]), int(x.shape[-1])


def ring_interp(x: torch.Tensor, size: tuple[int, int], circular: bool) -> torch.Tensor:
    """The official ``interp`` (bilinear, ``align_corners=True``) to ``size``; periodic along H when ``circular``."""
    x = upsample_linear(x, size[0], 2, align_corners=True, circular=circular)
    return upsample_linear(x, size[1], 3, align_corners=True)


def context_upsample(x: torch.Tensor, weights: torch.Tensor, circular: bool) -> torch.Tensor:
    """Convex up-sampling: ``(B, 1, h, w)`` values, ``(B, 9, 4h, 4w)`` weights (summing to 1) -> ``(B, 4h, 4w)``.

    Each output pixel is the weighted sum of the 3x3 neighbourhood (row-major, offsets -1..1; H wrapped when
    ``circular``, W zero-padded) of the 1/4-scale pixel it lies in (the official ``context_upsample``, whose
    ``F.unfold`` order this keeps).
    """
    h, w = int(x.shape[-2]), int(x.shape[-1])
    padded = ring_pad(x, 1, 1) if circular else F.pad(x, (0, 0, 1, 1))
    padded = F.pad(padded, (1, 1))
    patches = torch.cat([padded[:, :, i:i + h, j:j + w] for i in range(3) for j in range(3)], dim=1)
    patches = F.interpolate(patches, scale_factor=4, mode="nearest")
    return (patches * weights).sum(1)


# --------------------------------------------------------------------------------------------- building blocks


class BasicConv(nn.Module):
    """Convolution (no bias) + norm + LeakyReLU: the official ``BasicConv`` (``norm="batch"``) and
    ``BasicConv_IN`` (``norm="instance"``, no parameters), 2D or 3D, optionally transposed (kernel 4, stride 2)."""

    def __init__(self, cin: int, cout: int, dims: int = 2, kernel_size=3, stride=1, padding=1, deconv_: bool = False,
                 norm: str | None = "batch", relu: bool = True, circular: bool = False):
        super().__init__()
        if deconv_:
            self.conv = deconv(dims, cin, cout, bias=False, circular=circular)
        else:
            self.conv = conv(dims, cin, cout, kernel_size, stride, padding, bias=False, circular=circular)
        self.norm_kind = norm
        if norm == "batch":
            self.bn = (nn.BatchNorm2d if dims == 2 else nn.BatchNorm3d)(cout)
        elif norm == "instance":
            self.IN = (nn.InstanceNorm2d if dims == 2 else nn.InstanceNorm3d)(cout)
        elif norm is not None:
            raise ValueError(f"norm must be 'batch', 'instance' or None, got {norm!r}")
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.norm_kind == "batch":
            x = self.bn(x)
        elif self.norm_kind == "instance":
            x = self.IN(x)
        return F.leaky_relu(x, LEAKY_SLOPE) if self.relu else x


class Conv2x(nn.Module):
    """The official ``Conv2x`` / ``Conv2x_IN`` (``deconv``, ``concat``): 2x up-sampling (or down-sampling)
    ``conv1``, concatenation with the skip ``rem``, then a 3x3 ``conv2`` keeping the doubled channels."""

    def __init__(self, cin: int, cout: int, deconv_: bool, norm: str, circular: bool):
        super().__init__()
        if deconv_:
            self.conv1 = BasicConv(cin, cout, 2, deconv_=True, norm=norm, circular=circular)
        else:
            self.conv1 = BasicConv(cin, cout, 2, 3, 2, 1, norm=norm, circular=circular)
        self.conv2 = BasicConv(2 * cout, 2 * cout, 2, 3, 1, 1, norm=norm, circular=circular)

    def forward(self, x: torch.Tensor, rem: torch.Tensor) -> torch.Tensor:
        return self.conv2(torch.cat([self.conv1(x), rem], dim=1))


class FeatureAtt(nn.Module):
    """Guided cost-volume excitation: ``sigmoid(MLP(features))`` ``(B, C_cv, 1, h, w)`` times the volume."""

    def __init__(self, cv_channels: int, feat_channels: int):
        super().__init__()
        self.feat_att = nn.Sequential(BasicConv(feat_channels, feat_channels // 2, 2, 1, 1, 0),
                                      nn.Conv2d(feat_channels // 2, cv_channels, 1))

    def forward(self, cv: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.feat_att(feat)).unsqueeze(2) * cv


class DepthwiseSeparable(nn.Module):
    """MobileNetV2's first block (timm ``DepthwiseSeparableConv``): 3x3 depthwise, BN, ReLU6, 1x1, BN."""

    def __init__(self, cin: int, cout: int, stride: int, circular: bool):
        super().__init__()
        self.conv_dw = conv(2, cin, cin, 3, stride, 1, bias=False, groups=cin, circular=circular)
        self.bn1 = nn.BatchNorm2d(cin)
        self.conv_pw = nn.Conv2d(cin, cout, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn2(self.conv_pw(F.relu6(self.bn1(self.conv_dw(x)))))
        return x + y if self.residual else y


class InvertedResidual(nn.Module):
    """MobileNetV2's inverted residual (timm names): 1x1 expand, 3x3 depthwise (stride), 1x1 project."""

    def __init__(self, cin: int, cout: int, stride: int, expansion: int, circular: bool):
        super().__init__()
        mid = cin * expansion
        self.conv_pw = nn.Conv2d(cin, mid, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(mid)
        self.conv_dw = conv(2, mid, mid, 3, stride, 1, bias=False, groups=mid, circular=circular)
        self.bn2 = nn.BatchNorm2d(mid)
        self.conv_pwl = nn.Conv2d(mid, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu6(self.bn1(self.conv_pw(x)))
        y = F.relu6(self.bn2(self.conv_dw(y)))
        y = self.bn3(self.conv_pwl(y))
        return x + y if self.residual else y


class Feature(nn.Module):
    """The matching encoder: ``(B, 3, H, W)`` in [-1, 1] -> ``[x4, x8, x16, x32]`` features at 1/4 .. 1/32.

    A MobileNetV2 (``conv_stem``, ``bn1``, ``block0..block4`` = timm stages 0, 1, 2, 3+4, 5) then the official
    up-sampling path ``deconv32_16``, ``deconv16_8``, ``deconv8_4``, ``conv4`` (instance norm). Channels of
    the outputs: :attr:`IGEVConfig.feature_channels`.
    """

    STRIDES = (1, 2, 2, 2, 1, 2)

    def __init__(self, channels: tuple[int, ...], repeats: tuple[int, ...], expansion: int, circular: bool):
        super().__init__()
        stem, *s = channels
        self.conv_stem = conv(2, 3, stem, 3, 2, 1, bias=False, circular=circular)
        self.bn1 = nn.BatchNorm2d(stem)
        stages, cin = [], stem
        for i, (cout, n, stride) in enumerate(zip(s, repeats, self.STRIDES)):
            blocks = []
            for j in range(n):
                st = stride if j == 0 else 1
                blocks.append(DepthwiseSeparable(cin, cout, st, circular) if i == 0
                              else InvertedResidual(cin, cout, st, expansion, circular))
                cin = cout
            stages.append(nn.Sequential(*blocks))
        self.block0 = nn.Sequential(stages[0])
        self.block1 = nn.Sequential(stages[1])
        self.block2 = nn.Sequential(stages[2])
        self.block3 = nn.Sequential(stages[3], stages[4])
        self.block4 = nn.Sequential(stages[5])
        self.deconv32_16 = Conv2x(s[5], s[4], True, "instance", circular)
        self.deconv16_8 = Conv2x(2 * s[4], s[2], True, "instance", circular)
        self.deconv8_4 = Conv2x(2 * s[2], s[1], True, "instance", circular)
        self.conv4 = BasicConv(2 * s[1], 2 * s[1], 2, 3, 1, 1, norm="instance", circular=circular)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = F.relu6(self.bn1(self.conv_stem(x)))
        x2 = self.block0(x)
        x4 = self.block1(x2)
        x8 = self.block2(x4)
        x16 = self.block3(x8)
        x32 = self.block4(x16)
        x16 = self.deconv32_16(x32, x16)
        x8 = self.deconv16_8(x16, x8)
        x4 = self.conv4(self.deconv8_4(x8, x4))
        return [x4, x8, x16, x32]


class Hourglass(nn.Module):
    """The official 3D ``hourglass(8)`` (``cost_agg``): three stride-2 stages guided by the 1/8, 1/16, 1/32
    features (``FeatureAtt``), two aggregation stages back up, a final transposed convolution.

    ``(B, c, D, h, w)`` -> ``(B, c, D, h, w)``; D, h and w must be multiples of 8.
    """

    def __init__(self, c: int, feat_channels: tuple[int, int, int, int], circular: bool):
        super().__init__()
        f8, f16, f32 = feat_channels[1:]

        def bc(cin, cout, k=3, s=1, p=1):
            return BasicConv(cin, cout, 3, k, s, p, norm="batch", circular=circular)

        self.conv1 = nn.Sequential(bc(c, 2 * c, s=2), bc(2 * c, 2 * c))
        self.conv2 = nn.Sequential(bc(2 * c, 4 * c, s=2), bc(4 * c, 4 * c))
        self.conv3 = nn.Sequential(bc(4 * c, 6 * c, s=2), bc(6 * c, 6 * c))
        self.conv3_up = BasicConv(6 * c, 4 * c, 3, deconv_=True, circular=circular)
        self.conv2_up = BasicConv(4 * c, 2 * c, 3, deconv_=True, circular=circular)
        self.conv1_up = BasicConv(2 * c, c, 3, deconv_=True, norm=None, relu=False, circular=circular)
        self.agg_0 = nn.Sequential(bc(8 * c, 4 * c, 1, 1, 0), bc(4 * c, 4 * c), bc(4 * c, 4 * c))
        self.agg_1 = nn.Sequential(bc(4 * c, 2 * c, 1, 1, 0), bc(2 * c, 2 * c), bc(2 * c, 2 * c))
        self.feature_att_8 = FeatureAtt(2 * c, f8)
        self.feature_att_16 = FeatureAtt(4 * c, f16)
        self.feature_att_32 = FeatureAtt(6 * c, f32)
        self.feature_att_up_16 = FeatureAtt(4 * c, f16)
        self.feature_att_up_8 = FeatureAtt(2 * c, f8)

    def forward(self, x: torch.Tensor, features: list[torch.Tensor]) -> torch.Tensor:
        c1 = self.feature_att_8(self.conv1(x), features[1])
        c2 = self.feature_att_16(self.conv2(c1), features[2])
        c3 = self.feature_att_32(self.conv3(c2), features[3])
        c2 = self.agg_0(torch.cat([self.conv3_up(c3), c2], dim=1))
        c2 = self.feature_att_up_16(c2, features[2])
        c1 = self.agg_1(torch.cat([self.conv2_up(c2), c1], dim=1))
        c1 = self.feature_att_up_8(c1, features[1])
        return self.conv1_up(c1)


class ResidualBlock(nn.Module):
    """The context network's residual block (RAFT's, batch norm): relu(x' + relu(BN(conv(relu(BN(conv(x))))))).

    The projection ``downsample = [1x1 conv, BN]`` exists when the stride or the channels change; the official
    module also registers that BN as ``norm3`` (the same tensors under two names): only ``downsample.1`` here.
    """

    def __init__(self, cin: int, cout: int, stride: int, circular: bool):
        super().__init__()
        self.conv1 = conv(2, cin, cout, 3, stride, 1, circular=circular)
        self.conv2 = conv(2, cout, cout, 3, 1, 1, circular=circular)
        self.norm1 = nn.BatchNorm2d(cout)
        self.norm2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        if self.downsample is not None:
            x = self.downsample(x)
        return F.relu(x + y)


class MultiBasicEncoder(nn.Module):
    """The context network ``cnet``: ``(B, 3, H, W)`` -> per level (1/4, 1/8, 1/16) ``(hidden, context)`` maps.

    The official layout with ``n_downsample=2``: 7x7 stem at full resolution, ``layer1`` (stride 1),
    ``layer2`` and ``layer3`` (stride 2 each: 1/4), ``layer4``, ``layer5`` (1/8, 1/16); two heads per level.
    """

    def __init__(self, channels: tuple[int, int, int], gru_channels: tuple[int, int, int], circular: bool):
        super().__init__()
        c0, c1, c2 = channels
        self.conv1 = conv(2, 3, c0, 7, 1, 3, circular=circular)
        self.norm1 = nn.BatchNorm2d(c0)

        def layer(cin, cout, stride):
            return nn.Sequential(ResidualBlock(cin, cout, stride, circular), ResidualBlock(cout, cout, 1, circular))

        self.layer1 = layer(c0, c0, 1)
        self.layer2 = layer(c0, c1, 2)
        self.layer3 = layer(c1, c2, 2)
        self.layer4 = layer(c2, c2, 2)
        self.layer5 = layer(c2, c2, 2)
        g4, g8, g16 = gru_channels
        self.outputs04 = nn.ModuleList([nn.Sequential(ResidualBlock(c2, c2, 1, circular),
                                                      conv(2, c2, g4, 3, 1, 1, circular=circular)) for _ in range(2)])
        self.outputs08 = nn.ModuleList([nn.Sequential(ResidualBlock(c2, c2, 1, circular),
                                                      conv(2, c2, g8, 3, 1, 1, circular=circular)) for _ in range(2)])
        self.outputs16 = nn.ModuleList([conv(2, c2, g16, 3, 1, 1, circular=circular) for _ in range(2)])

    def forward(self, x: torch.Tensor) -> list[list[torch.Tensor]]:
        x = F.relu(self.norm1(self.conv1(x)))
        x = self.layer3(self.layer2(self.layer1(x)))
        y = self.layer4(x)
        z = self.layer5(y)
        return [[f(x) for f in self.outputs04], [f(y) for f in self.outputs08], [f(z) for f in self.outputs16]]


class ConvGRU(nn.Module):
    """Convolutional GRU with context biases ``cz, cr, cq``: ``h' = (1 - z) h + z tanh(conv_q([r h, x]) + cq)``."""

    def __init__(self, hidden: int, inputs: int, circular: bool):
        super().__init__()
        self.convz = conv(2, hidden + inputs, hidden, 3, 1, 1, circular=circular)
        self.convr = conv(2, hidden + inputs, hidden, 3, 1, 1, circular=circular)
        self.convq = conv(2, hidden + inputs, hidden, 3, 1, 1, circular=circular)

    def forward(self, h: torch.Tensor, cz: torch.Tensor, cr: torch.Tensor, cq: torch.Tensor,
                *x_list: torch.Tensor) -> torch.Tensor:
        x = torch.cat(x_list, dim=1)
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz(hx) + cz)
        r = torch.sigmoid(self.convr(hx) + cr)
        q = torch.tanh(self.convq(torch.cat([r * h, x], dim=1)) + cq)
        return (1 - z) * h + z * q


class BasicMotionEncoder(nn.Module):
    """Encodes the looked-up volume features and the current disparity: ``-> (B, motion_channels[1], h, w)``
    (the disparity itself is the last channel)."""

    def __init__(self, planes: int, channels: tuple[int, int], circular: bool):
        super().__init__()
        m, out = channels
        self.convc1 = nn.Conv2d(planes, m, 1)
        self.convc2 = conv(2, m, m, 3, 1, 1, circular=circular)
        self.convd1 = conv(2, 1, m, 7, 1, 3, circular=circular)
        self.convd2 = conv(2, m, m, 3, 1, 1, circular=circular)
        self.conv = conv(2, 2 * m, out - 1, 3, 1, 1, circular=circular)

    def forward(self, disp: torch.Tensor, corr: torch.Tensor) -> torch.Tensor:
        c = F.relu(self.convc2(F.relu(self.convc1(corr))))
        d = F.relu(self.convd2(F.relu(self.convd1(disp))))
        return torch.cat([F.relu(self.conv(torch.cat([c, d], dim=1))), disp], dim=1)


class DispHead(nn.Module):
    """Two 3x3 convolutions: hidden state -> disparity update ``(B, 1, h, w)`` (1/4-scale pixels)."""

    def __init__(self, cin: int, hidden: int, circular: bool):
        super().__init__()
        self.conv1 = conv(2, cin, hidden, 3, 1, 1, circular=circular)
        self.conv2 = conv(2, hidden, 1, 3, 1, 1, circular=circular)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(F.relu(self.conv1(x)))


class BasicMultiUpdateBlock(nn.Module):
    """Three ConvGRUs (1/16, 1/8, 1/4, coarse first, each fed by its neighbours) and the disparity head."""

    def __init__(self, planes: int, cfg: IGEVConfig, circular: bool):
        super().__init__()
        g4, g8, g16 = cfg.gru_channels
        out = cfg.motion_channels[1]
        self.circular = circular
        self.encoder = BasicMotionEncoder(planes, cfg.motion_channels, circular)
        self.gru04 = ConvGRU(g4, out + g8, circular)
        self.gru08 = ConvGRU(g8, g4 + g16, circular)
        self.gru16 = ConvGRU(g16, g8, circular)
        self.disp_head = DispHead(g4, cfg.head_channels, circular)
        self.mask_feat_4 = nn.Sequential(conv(2, g4, cfg.stem_channels[0], 3, 1, 1, circular=circular),
                                         nn.ReLU(inplace=True))

    def forward(self, net: list[torch.Tensor], inp: list[list[torch.Tensor]], corr: torch.Tensor,
                disp: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        ring = self.circular
        n4, n8, n16 = net
        n16 = self.gru16(n16, *inp[2], ring_avg_pool2x(n8, ring))
        n8 = self.gru08(n8, *inp[1], ring_avg_pool2x(n4, ring), ring_interp(n16, _size(n8), ring))
        motion = self.encoder(disp, corr)
        n4 = self.gru04(n4, *inp[0], motion, ring_interp(n8, _size(n4), ring))
        return [n4, n8, n16], self.mask_feat_4(n4), self.disp_head(n4)


# --------------------------------------------------------------------------------------------- volumes


def correlation_volumes(left: torch.Tensor, right: torch.Tensor, groups: int, levels: int
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Group-wise correlation volume and the all-pairs correlation, from one batched matmul per row.

    Args:
        left, right: ``(B, C, h, w)`` matching descriptors (C divisible by ``groups``).
        groups: correlation groups ``G``.
        levels: disparity levels ``D`` (feature pixels).

    Returns:
        ``(B, G, D, h, w)``: level ``d`` at column ``u`` is the mean over each group's channels of
        ``left[u] * right[u - d]`` (0 where ``u < d``, as the official ``build_gwc_volume``); and
        ``(B, 1, h, w, w)``: ``sum_c left[c, u] * right[c, u']`` for every column pair (the official
        ``init_corr``, no normalization).
    """
    b, c, h, w = (int(s) for s in left.shape)
    cg = c // groups
    lf = left.reshape(-1, groups, cg, h, w).permute(0, 1, 3, 4, 2)          # (B, G, h, w, cg)
    rf = right.reshape(-1, groups, cg, h, w).permute(0, 1, 3, 2, 4)         # (B, G, h, cg, w')
    pairs = torch.matmul(lf, rf)                                            # (B, G, h, w, w')
    corr = pairs.sum(1, keepdim=True)
    # sizes only: host constants in an exported graph
    d = np.arange(levels)[None, :]
    u = np.arange(w)[:, None]
    index = torch.as_tensor(np.maximum(u - d, 0), device=left.device).view(1, 1, 1, w, levels)
    mask = torch.as_tensor(u >= d, device=left.device, dtype=left.dtype).view(1, 1, 1, w, levels)
    gwc = pairs.gather(-1, index.expand(pairs.shape[:-1] + (levels,))) * (mask / cg)
    return gwc.permute(0, 1, 4, 2, 3), corr


def sample_linear(volume: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of ``volume`` ``(B, C, h, w, N)`` along its last axis at positions ``x`` ``(B, 1, h, w, K)``.

    Samples outside ``[0, N - 1]`` blend with zeros (``grid_sample(..., align_corners=True)`` with zero padding,
    the official ``bilinear_sampler``). Two gathers: exports as ONNX GatherElements. Returns ``(B, C, h, w, K)``.
    """
    n = int(volume.shape[-1])
    x0 = torch.floor(x)
    frac = x - x0
    i0 = x0.long()
    i1 = i0 + 1
    w0 = (1 - frac) * ((i0 >= 0) & (i0 < n)).to(volume.dtype)
    w1 = frac * ((i1 >= 0) & (i1 < n)).to(volume.dtype)
    shape = volume.shape[:-1] + (int(x.shape[-1]),)
    v0 = volume.gather(-1, i0.clamp(0, n - 1).expand(shape))
    v1 = volume.gather(-1, i1.clamp(0, n - 1).expand(shape))
    return v0 * w0 + v1 * w1


def _pool_last(x: torch.Tensor) -> torch.Tensor:
    """Average of pairs of samples along the last axis (the official ``avg_pool2d([1, 2])``; an odd last one dropped)."""
    m = int(x.shape[-1]) // 2
    return 0.5 * (x[..., 0:2 * m:2] + x[..., 1:2 * m:2])


class CombinedGeoEncodingVolume:
    """The combined volume's pyramid and its lookup (the official ``Combined_Geo_Encoding_Volume``).

    Level ``i`` holds the GEV and the all-pairs correlation each average-pooled ``2^i`` times along
    disparity (resp. the right image's column). The lookup samples ``2r + 1`` points spaced one sample apart
    around the current disparity (GEV: at ``d / 2^i``; correlation: at column ``(u - d) / 2^i``) and stacks,
    per level, the GEV's ``C x (2r + 1)`` values then the correlation's ``2r + 1``.
    """

    def __init__(self, gev: torch.Tensor, corr: torch.Tensor, levels: int, radius: int):
        """``gev`` ``(B, C, D, h, w)``, ``corr`` ``(B, 1, h, w, w)``."""
        self.radius = radius
        g = gev.permute(0, 1, 3, 4, 2).contiguous()                        # (B, C, h, w, D)
        self.geo, self.corr = [g], [corr]
        for _ in range(levels - 1):
            self.geo.append(_pool_last(self.geo[-1]))
            self.corr.append(_pool_last(self.corr[-1]))

    @property
    def planes(self) -> int:
        return len(self.geo) * (2 * self.radius + 1) * (int(self.geo[0].shape[1]) + 1)

    def __call__(self, disp: torch.Tensor) -> torch.Tensor:
        """``disp`` ``(B, 1, h, w)`` (1/4-scale pixels) -> ``(B, planes, h, w)`` features."""
        h, w = int(disp.shape[-2]), int(disp.shape[-1])
        r = self.radius
        dx = torch.arange(-r, r + 1, device=disp.device, dtype=disp.dtype)
        u = torch.arange(w, device=disp.device, dtype=disp.dtype).view(1, 1, 1, w, 1)
        d = disp.unsqueeze(-1)                                              # (B, 1, h, w, 1)
        out = []
        for i, (geo, corr) in enumerate(zip(self.geo, self.corr)):
            scale = 1.0 / 2 ** i
            g = sample_linear(geo, d * scale + dx)                          # (B, C, h, w, K)
            out.append(g.permute(0, 1, 4, 2, 3).reshape(-1, int(g.shape[1]) * (2 * r + 1), h, w))
            cv = sample_linear(corr, (u - d) * scale + dx)                  # (B, 1, h, w, K)
            out.append(cv[:, 0].permute(0, 3, 1, 2))
        return torch.cat(out, dim=1)


# --------------------------------------------------------------------------------------------- the network


class IGEVStereo(nn.Module):
    """IGEV-Stereo for pair images whose rows (H) cover 360° around the baseline.

    ``model(left, right, iters=None)`` with float RGB in [0, 1], ``(B, 3, H, W)``; H a multiple of 32, W a
    multiple of 16 (zero-padded on the right to a multiple of 32 inside, cropped after). ``iters``: ConvGRU
    updates (default ``config.iters`` in eval, ``config.train_iters`` in train mode); 0 returns the GEV's
    initial disparity (up-sampled from the features).

    Returns:
        eval mode: ``(disparity, confidence)``, each ``(B, H, W)`` float32; disparity in input pixels, >= 0 (the
        updates may leave ``[0, max_disparity)``: the correlation covers the whole row); confidence in [0, 1]:
        the GEV's probability mass on the three levels nearest to the final disparity (levels are 4 input
        pixels apart: a window of +-4 px, where PSMNet's is +-1 px), convexly up-sampled like the disparity.
        train mode: a tuple of ``(B, H, W)`` disparities: the initial one (GEV soft-argmin), then one per
        update (for the sequence loss).
    """

    def __init__(self, config: IGEVConfig | None = None):
        super().__init__()
        self.config = cfg = config or IGEVConfig()
        ring = cfg.circular_padding
        f4 = cfg.context4_channels
        s2, s4 = cfg.stem_channels
        vc = cfg.volume_channels
        self.feature = Feature(cfg.mobilenet_channels, cfg.mobilenet_repeats, cfg.mobilenet_expansion, ring)
        self.stem_2 = nn.Sequential(BasicConv(3, s2, 2, 3, 2, 1, norm="instance", circular=ring),
                                    conv(2, s2, s2, 3, 1, 1, bias=False, circular=ring),
                                    nn.InstanceNorm2d(s2), nn.ReLU())
        self.stem_4 = nn.Sequential(BasicConv(s2, s4, 2, 3, 2, 1, norm="instance", circular=ring),
                                    conv(2, s4, s4, 3, 1, 1, bias=False, circular=ring),
                                    nn.InstanceNorm2d(s4), nn.ReLU())
        self.attention = (AttentionBlock(f4, cfg.attention_heads, cfg.attention_span, cfg.attention_wrap,
                                         cfg.attention_chunk) if cfg.attention else None)
        self.conv = BasicConv(f4, f4, 2, 3, 1, 1, norm="instance", circular=ring)
        self.desc = nn.Conv2d(f4, f4, 1)
        if f4 % vc:
            raise ValueError(f"the matching descriptors' {f4} channels are not divisible by volume_channels={vc}")
        self.corr_stem = BasicConv(vc, vc, 3, 3, 1, 1, circular=ring)
        self.corr_feature_att = FeatureAtt(vc, f4)
        self.cost_agg = Hourglass(vc, (f4, *cfg.feature_channels[1:]), ring)
        self.classifier = conv(3, vc, 1, 3, 1, 1, bias=False, circular=ring)
        self.spx = nn.Sequential(deconv(2, 2 * s2, 9, circular=ring))
        self.spx_2 = Conv2x(cfg.spx_channels, s2, True, "instance", ring)
        self.spx_4 = nn.Sequential(BasicConv(f4, cfg.spx_channels, 2, 3, 1, 1, norm="instance", circular=ring),
                                   conv(2, cfg.spx_channels, cfg.spx_channels, 3, 1, 1, bias=False, circular=ring),
                                   nn.InstanceNorm2d(cfg.spx_channels), nn.ReLU())
        self.spx_2_gru = Conv2x(s2, s2, True, "batch", ring)
        self.spx_gru = nn.Sequential(deconv(2, 2 * s2, 9, circular=ring))
        self.cnet = MultiBasicEncoder(cfg.context_channels, cfg.gru_channels, ring)
        self.context_zqr_convs = nn.ModuleList([conv(2, g, 3 * g, 3, 1, 1, circular=ring) for g in cfg.gru_channels])
        planes = cfg.corr_levels * (2 * cfg.corr_radius + 1) * (vc + 1)
        self.update_block = BasicMultiUpdateBlock(planes, cfg, ring)
        self._init_weights()

    def _init_weights(self) -> None:
        # the official: Kaiming normal (fan-out, ReLU gain) for the context network; the encoder here is random
        # too (no timm weights), initialized the same way; BN weight 1 / bias 0
        for module in (self.feature, self.cnet):
            for m in module.modules():
                if isinstance(m, nn.Conv2d):
                    # fan-out per group (timm's rule): a depthwise kernel's fan-out is its 3 x 3 window, not x channels
                    fan_out = m.out_channels // m.groups * m.kernel_size[0] * m.kernel_size[1]
                    nn.init.normal_(m.weight, 0.0, (2.0 / fan_out) ** 0.5)
                    if m.bias is not None:
                        nn.init.zeros_(m.bias)
                elif isinstance(m, nn.BatchNorm2d):
                    nn.init.ones_(m.weight)
                    nn.init.zeros_(m.bias)

    @property
    def size_multiple(self) -> int:
        """Input H must be a multiple of this (also the roll step the circular model commutes with)."""
        return IGEV_RING_MULTIPLE

    def check_inputs(self, left: torch.Tensor, right: torch.Tensor) -> None:
        """ValueError unless both are ``(B, 3, H, W)`` of one shape, H a multiple of 32 and W of 16."""
        if left.dim() != 4 or left.shape[1] != 3 or left.shape != right.shape:
            raise ValueError(f"expected left and right of one shape (B, 3, H, W), got {tuple(left.shape)} "
                             f"and {tuple(right.shape)}")
        h, w = int(left.shape[-2]), int(left.shape[-1])
        mh, mw = IGEV_RING_MULTIPLE, IGEV_WIDTH_MULTIPLE
        if h % mh or w % mw or h == 0 or w == 0:
            raise ValueError(f"image size {h}x{w} (HxW) is not allowed for IGEV: H must be a positive multiple of "
                             f"{mh} and W of {mw} (nearest: {max(mh, round(h / mh) * mh)}x"
                             f"{max(mw, round(w / mw) * mw)})")

    def _features(self, image: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """``(N, 3, H, W)`` in [-1, 1] -> the encoder's features (the 1/4 one with ``stem_4`` and attention) and
        the 1/2 stem ``(N, stem_channels[0], H/2, W/2)``."""
        feats = self.feature(image)
        stem2 = self.stem_2(image)
        f4 = torch.cat([feats[0], self.stem_4(stem2)], dim=1)
        if self.attention is not None:
            f4 = self.attention(f4)
        return [f4, *feats[1:]], stem2

    def _spx_weights(self, mask_feat: torch.Tensor, stem2: torch.Tensor) -> torch.Tensor:
        """Convex up-sampling weights ``(B, 9, H, W)`` from the GRU's mask features (eval and every update)."""
        return F.softmax(self.spx_gru[0](self.spx_2_gru(mask_feat, stem2)), dim=1)

    def forward(self, left: torch.Tensor, right: torch.Tensor, iters: int | None = None):
        cfg = self.config
        self.check_inputs(left, right)
        if iters is None:
            iters = cfg.train_iters if self.training else cfg.iters
        if iters < 0:
            raise ValueError(f"iters must be >= 0, got {iters}")
        if self.training and iters == 0:
            raise ValueError("train mode needs iters >= 1 (the sequence loss)")
        w_in = int(left.shape[-1])
        shift = int(cfg.input_shift)
        pad_w = (-w_in) % IGEV_RING_MULTIPLE
        img1, img2 = (F.pad(x.float()[..., shift:], (0, shift + pad_w)) * 2 - 1 for x in (left, right))
        if self.training:  # separate BN batch statistics per view
            (fl, stem2), (fr, _) = self._features(img1), self._features(img2)
        else:  # one batch of 2B images: the same numbers in eval
            both, stems = self._features(torch.cat([img1, img2]))
            fl, fr = [f.chunk(2)[0] for f in both], [f.chunk(2)[1] for f in both]
            stem2 = stems.chunk(2)[0]
        match_l, match_r = self.desc(self.conv(fl[0])), self.desc(self.conv(fr[0]))
        levels = cfg.max_disparity // 4
        gwc, corr = correlation_volumes(match_l, match_r, cfg.volume_channels, levels)
        gwc = self.corr_feature_att(self.corr_stem(gwc), fl[0])
        gev = self.cost_agg(gwc, fl)
        prob = F.softmax(self.classifier(gev).squeeze(1), dim=1)            # (B, D, h, w)
        values = torch.arange(levels, device=prob.device, dtype=prob.dtype).view(1, -1, 1, 1)
        disp = (prob * values).sum(1, keepdim=True)                        # (B, 1, h, w), 1/4-scale pixels
        ring = cfg.circular_padding
        outputs = []
        if self.training or iters == 0:
            xspx = self.spx_2(self.spx_4(fl[0]), stem2)
            spx_init = F.softmax(self.spx[0](xspx), dim=1)
            outputs.append(context_upsample(disp * 4, spx_init, ring))
        if iters:
            net, inp = self._context(img1)
            geo = CombinedGeoEncodingVolume(gev, corr, cfg.corr_levels, cfg.corr_radius)
            for itr in range(iters):
                disp = disp.detach()
                net, mask_feat, delta = self.update_block(net, inp, geo(disp), disp)
                disp = disp + delta
                if not self.training and itr < iters - 1:
                    continue
                weights = self._spx_weights(mask_feat, stem2)
                outputs.append(context_upsample(disp * 4, weights, ring))
        else:
            weights = spx_init
        outputs = [o[..., :w_in] for o in outputs]
        if self.training:
            return tuple(outputs)
        conf = confidence_from_probabilities(prob, disp[:, 0], dim=1)       # (B, h, w)
        conf = context_upsample(conf.unsqueeze(1), weights, ring)[..., :w_in]
        return outputs[-1].clamp(min=0), conf.clamp(0, 1)

    def _context(self, image: torch.Tensor) -> tuple[list[torch.Tensor], list[list[torch.Tensor]]]:
        """Initial hidden states (tanh) and the context's ``(z, r, q)`` biases per GRU level."""
        levels = self.cnet(image)
        net = [torch.tanh(x[0]) for x in levels]
        inp = [list(zqr(torch.relu(x[1])).chunk(3, dim=1)) for x, zqr in zip(levels, self.context_zqr_convs)]
        return net, inp


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters of ``model``."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


__all__ = ["IGEVStereo", "IGEVConfig", "CombinedGeoEncodingVolume", "correlation_volumes", "sample_linear",
           "context_upsample", "count_parameters"]
