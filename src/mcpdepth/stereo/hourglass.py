"""PSMNet's stacked-hourglass 3D regularization (``dres0..dres4``, ``classif1..3``)."""

from __future__ import annotations

import torch
from torch import nn

from .cost_volume import concat_cost_volume, concat_volume_conv, fusable_first_conv
from .ring import conv3d, conv_bn3d, conv_transpose3d_up2, is_exporting


class Hourglass(nn.Module):
    """One PSMNet hourglass on a ``(B, C, D, H, W)`` volume: down 2x twice, up 2x twice.

    ``forward(x, presqu, postsqu)`` returns ``(out, pre, post)`` like PSMNet: ``pre`` (1/2 of the
    input size) and ``post`` (1/2) are the skip tensors the next hourglass takes. D, H and W of the
    input must be divisible by 4.
    """

    def __init__(self, channels: int, circular: bool = False):
        super().__init__()
        c2 = 2 * channels
        self.conv1 = nn.Sequential(conv_bn3d(channels, c2, 3, 2, 1, circular), nn.ReLU(inplace=True))
        self.conv2 = conv_bn3d(c2, c2, 3, 1, 1, circular)
        self.conv3 = nn.Sequential(conv_bn3d(c2, c2, 3, 2, 1, circular), nn.ReLU(inplace=True))
        self.conv4 = nn.Sequential(conv_bn3d(c2, c2, 3, 1, 1, circular), nn.ReLU(inplace=True))
        self.conv5 = nn.Sequential(conv_transpose3d_up2(c2, c2, circular), nn.BatchNorm3d(c2))
        self.conv6 = nn.Sequential(conv_transpose3d_up2(c2, channels, circular), nn.BatchNorm3d(channels))

    def forward(self, x: torch.Tensor, presqu: torch.Tensor | None,
                postsqu: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        # in-place sums and ReLUs on fresh conv/BN outputs (autograd-safe: neither saves its output): volumes are
        # large, a new one per sum costs an allocation and page faults
        pre = self.conv2(self.conv1(x))
        pre = (pre if postsqu is None else pre.add_(postsqu)).relu_()
        out = self.conv4(self.conv3(pre))
        post = self.conv5(out).add_(pre if presqu is None else presqu).relu_()
        return self.conv6(post), pre, post


def classifier(channels: int, circular: bool = False) -> nn.Sequential:
    """PSMNet's ``classif``: conv-BN-ReLU then a 1-channel conv (the matching score per disparity)."""
    return nn.Sequential(conv_bn3d(channels, channels, 3, 1, 1, circular), nn.ReLU(inplace=True),
                         conv3d(channels, 1, 3, 1, 1, circular=circular))


class StackedHourglass(nn.Module):
    """The 3D part of PSMNet: cost volume ``(B, 2F, D, H, W)`` -> one score volume per hourglass.

    Parameter names are PSMNet's (``dres0``, ``dres1``, ``dres2..``, ``classif1..``), so the public
    SceneFlow checkpoint's 3D part loads by name. With ``num_hourglasses != 3`` the names continue
    the same pattern (``dres{k+2}``, ``classif{k+1}``).

    Returns:
        list of ``(B, D, H, W)`` scores (logits over disparity levels), the last one the finest; each
        later output adds the previous one, as in PSMNet.
    """

    def __init__(self, in_channels: int, channels: int = 32, num_hourglasses: int = 3, circular: bool = False):
        super().__init__()
        self.num_hourglasses = num_hourglasses
        #: compute the stem's first convolution from the features (:meth:`stem_from_features`); False builds the
        #: concatenation volume first (the plain graph, which ONNX export always uses)
        self.fuse_first_conv = True
        self.dres0 = nn.Sequential(conv_bn3d(in_channels, channels, 3, 1, 1, circular), nn.ReLU(inplace=True),
                                   conv_bn3d(channels, channels, 3, 1, 1, circular), nn.ReLU(inplace=True))
        self.dres1 = nn.Sequential(conv_bn3d(channels, channels, 3, 1, 1, circular), nn.ReLU(inplace=True),
                                   conv_bn3d(channels, channels, 3, 1, 1, circular))
        for k in range(num_hourglasses):
            self.add_module(f"dres{k + 2}", Hourglass(channels, circular))
            self.add_module(f"classif{k + 1}", classifier(channels, circular))

    def stem(self, cost: torch.Tensor) -> torch.Tensor:
        """``dres0`` and the residual ``dres1``: volume ``(B, 2F, D, H, W)`` -> ``(B, C, D, H, W)``."""
        return self.stem_after_first_conv(self.dres0[0](cost))

    def stem_after_first_conv(self, x: torch.Tensor) -> torch.Tensor:
        """The stem after its first conv-BN: the rest of ``dres0``, then ``dres1`` with its residual."""
        cost0 = self.dres0[1:](x)
        return self.dres1(cost0).add_(cost0)  # in place on a fresh BN/conv output (see Hourglass.forward)

    def first_conv_from_features(self, left: torch.Tensor, right: torch.Tensor, levels: int) -> torch.Tensor:
        """The stem's first conv-BN of the concatenation volume, from ``(B, F, H, W)`` features."""
        return self.dres0[0][1](concat_volume_conv(left, right, levels, self.dres0[0][0]))  # BN, or Identity

    def stem_from_features(self, left: torch.Tensor, right: torch.Tensor, levels: int,
                           memory_format: torch.memory_format = torch.contiguous_format) -> torch.Tensor:
        """The concatenation volume of ``(B, F, H, W)`` features and :meth:`stem` on it -> ``(B, C, D, H, W)``.

        The volume is never built: its first convolution is computed from the features by
        :func:`concat_volume_conv` (same numbers up to float rounding, and differentiable: a training step of
        ``mcp-lite`` takes ~20 % less time, and the 2F-channel volume is not kept for the backward pass).
        ONNX export keeps the plain graph (volume, then convolution).
        """
        if not self.fuse_first_conv or is_exporting() or not fusable_first_conv(self.dres0[0][0]):
            return self.stem(concat_cost_volume(left, right, levels, memory_format))
        return self.stem_after_first_conv(self.first_conv_from_features(left, right, levels))

    def head(self, cost0: torch.Tensor) -> list[torch.Tensor]:
        """The stacked hourglasses and classifiers on the stem's output."""
        out, pre1, post = cost0, None, None
        scores: list[torch.Tensor] = []
        for k in range(self.num_hourglasses):
            hourglass: Hourglass = getattr(self, f"dres{k + 2}")
            # PSMNet feeds the first hourglass's `pre` as `presqu` of every later one
            out, pre, post = hourglass(out, pre1, post)
            pre1 = pre if k == 0 else pre1
            out = out.add_(cost0)
            score = getattr(self, f"classif{k + 1}")(out)
            # each classifier refines the previous score (PSMNet: cost2 = classif2(out2) + cost1)
            scores.append(score if not scores else score.add_(scores[-1]))
        return [s.squeeze(1) for s in scores]

    def forward(self, cost: torch.Tensor) -> list[torch.Tensor]:
        return self.head(self.stem(cost))
