"""MCPStereo: PSMNet with circular attention on cylindrical pair images (MCPDepth stage 1)."""

from __future__ import annotations

import math

import torch
from torch import nn

from .attention import AttentionBlock
from .config import FEATURE_STRIDE, SIZE_MULTIPLE, StereoConfig
from .features import FeatureExtraction, run_in_weight_dtype
from .hourglass import StackedHourglass
from .regression import regress_disparity

#: ImageNet statistics (PSMNet's input normalization)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class MCPStereo(nn.Module):
    """Stereo network for pair images whose rows (H) cover 360° around the baseline.

    ``model(left, right)`` with float RGB in [0, 1], ``(B, 3, H, W)``, H and W multiples of 16;
    disparity is along W (a point at column ``u`` in left is at ``u - d`` in right).

    Returns:
        eval mode: ``(disparity, confidence)``, each ``(B, H, W)`` float32; disparity in input pixels in
        ``[0, max_disparity - 1]``, confidence in [0, 1] (probability mass of the three hypotheses
        nearest to the estimate).
        train mode: a tuple with one ``(B, H, W)`` disparity per hourglass (coarse to final).

    Submodule names follow PSMNet / the reference MCPDepth code (``feature_extraction``, ``attention``,
    ``dres0..``, ``classif1..``) so their checkpoints map by name (see ``weights.py``).
    """

    def __init__(self, config: StereoConfig | None = None):
        super().__init__()
        self.config = cfg = config or StereoConfig()
        self.feature_extraction = FeatureExtraction(cfg.stem_channels, cfg.layer_channels, cfg.layer_blocks,
                                                    cfg.spp_channels, cfg.spp_kernels, cfg.feature_channels,
                                                    circular=cfg.circular_padding)
        self.attention = (AttentionBlock(cfg.feature_channels, cfg.attention_heads, cfg.attention_span,
                                         cfg.attention_wrap, cfg.attention_chunk) if cfg.attention else None)
        self.volume = StackedHourglass(2 * cfg.feature_channels, cfg.volume_channels, cfg.num_hourglasses,
                                       circular=cfg.circular_padding)
        self._init_weights()

    @property
    def size_multiple(self) -> int:
        """Input H and W must be multiples of this (also the roll step the circular model commutes with)."""
        return SIZE_MULTIPLE

    def _init_weights(self) -> None:
        # PSMNet's initialization: He-normal over fan-out, BN weight 1 / bias 0
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose3d)):
                n = math.prod(m.kernel_size) * m.out_channels
                nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / n))
            elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def check_inputs(self, left: torch.Tensor, right: torch.Tensor) -> None:
        """ValueError unless both are ``(B, 3, H, W)`` of one shape with H, W multiples of 16."""
        if left.dim() != 4 or left.shape[1] != 3 or left.shape != right.shape:
            raise ValueError(f"expected left and right of one shape (B, 3, H, W), got {tuple(left.shape)} "
                             f"and {tuple(right.shape)}")
        h, w = int(left.shape[-2]), int(left.shape[-1])
        m = self.size_multiple
        if h % m or w % m or h == 0 or w == 0:
            raise ValueError(f"image size {h}x{w} (HxW) is not allowed: H and W must be positive multiples of {m}"
                             f" (nearest: {max(m, round(h / m) * m)}x{max(m, round(w / m) * m)})")

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` RGB in [0, 1] -> ``(B, F, H/4, W/4)`` matching features (after attention)."""
        # normalized in fp32; the feature convolutions run in their weights' precision (bf16 after
        # prepare_for_inference) with fp32 sums between them, the attention in its own
        mean = torch.tensor(IMAGENET_MEAN, device=image.device).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, device=image.device).view(1, 3, 1, 1)
        f = self.feature_extraction((image.float() - mean) / std)
        if self.attention is None:
            return f
        return run_in_weight_dtype(self.attention, f)

    def scores(self, left: torch.Tensor, right: torch.Tensor) -> list[torch.Tensor]:
        """Score volumes ``(B, max_disparity/4, H/4, W/4)``, one per hourglass (logits over disparity levels)."""
        self.check_inputs(left, right)
        shift = int(self.config.input_shift)
        if shift:  # the reference loader's crop: content moves toward column 0, black comes in on the right
            left, right = (torch.nn.functional.pad(x[..., shift:], (0, shift)) for x in (left, right))
        # the 3D network may run in another precision than the features (bf16 after prepare_for_inference)
        dtype = self.volume.dres0[0][0].weight.dtype
        if self.training:  # separate BN batch statistics per view, as PSMNet trains
            fl, fr = self.features(left).to(dtype), self.features(right).to(dtype)
        else:  # one batch of 2B images: larger convolutions and matmuls, same numbers in eval
            fl, fr = self.features(torch.cat([left, right])).to(dtype).chunk(2)
        cost0 = self.volume.stem_from_features(fl, fr, self.config.max_disparity // FEATURE_STRIDE,
                                               self._volume_format())
        del fl, fr
        return self.volume.head(cost0)

    def _volume_format(self) -> torch.memory_format:
        """Build the cost volume in the layout of the 3D weights (channels-last after prepare_for_inference)."""
        w = self.volume.dres0[0][0].weight
        channels_last = w.is_contiguous(memory_format=torch.channels_last_3d) and not w.is_contiguous()
        return torch.channels_last_3d if channels_last else torch.contiguous_format

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        cfg = self.config
        h, w = int(left.shape[-2]), int(left.shape[-1])
        scores = self.scores(left, right)
        circular = cfg.circular_padding
        if self.training:
            return tuple(regress_disparity(s, cfg.max_disparity, h, w, circular, cfg.regression_tile_rows,
                                           with_confidence=False)[0] for s in scores)
        return regress_disparity(scores[-1], cfg.max_disparity, h, w, circular, cfg.regression_tile_rows)
