"""Stage 1 by the stereo network (:mod:`mcpdepth.stereo`) or its ONNX export, behind the :class:`Matcher` protocol."""

from __future__ import annotations

from pathlib import Path

import torch
from torch.nn import functional as F

from ..errors import InputError
from ..stereo.disparity_range import disparity_range, scaled_disparity_range


#: ``match_height="auto"`` matches pairs of up to this many times the trained height as given (the disparity
#: range grown with them), larger ones at it: measured in docs/results.md section (f) and (o)
AUTO_SCALE = 4

#: the network's disparity precision (px) at the size it matches at, for the range limit of
#: :func:`~mcpdepth.matching.base.min_resolvable_disparity` (the same quarter pixel as SGBM's)
NETWORK_DISPARITY_PRECISION = 0.25


class NetworkMatcher:
    """The MCPDepth stereo network: ``(B, 3, H, W)`` RGB in [0, 1] -> disparity, confidence ``(B, H, W)``.

    H and W must be multiples of the network's stride (16) unless ``match_height`` is set. It searches its
    config's disparity range at the pair height it was trained at, and that range grown with the size at
    any other (``scale_range``); ``max_disparity`` only documents what the caller wants.
    """

    name = "net"
    #: a disparity for every pixel (see ``pipeline.FUSION_DEFAULTS``)
    dense = True

    def __init__(self, model: torch.nn.Module, flip_average: bool = False, match_height: int | None = None,
                 precision: str = "fp32", scale_range: bool = True, max_match_height: int | None = None):
        """``flip_average``: also match the pair mirrored about its baseline plane and average (2x the time).

        Reversing the rows (the 360° axis, theta -> -theta) mirrors the scene about the plane through the
        baseline; the mirrored pair is rectified the same way and has the mirrored disparity, so the two
        estimates of each pixel differ only by the network's own errors.

        ``match_height``: run the network on pairs resized to this many rows (area-averaged, the width to
        the nearest multiple of 16) and scale its disparity back to the given pairs (bilinear, times the
        width ratio). Pairs whose rows are no multiple of the network's ``size_multiple`` (IGEV: 32) are
        matched that way at the nearest multiple even when ``match_height`` is None. A network's receptive field
        ties it to the size it was trained at (``StereoConfig.trained_pair_height``); None matches at the size
        given.
        ``precision`` only records what :func:`prepare_for_inference` was given (for summaries).

        ``scale_range``: at a matched height other than ``trained_pair_height``, search the range that covers
        the trained range's angles (:func:`~mcpdepth.stereo.disparity_range.scaled_disparity_range`): on
        pairs k times the trained height every disparity is k times longer, and the config's range alone
        would cut off the near field. False keeps the config's range at every size.

        ``max_match_height`` (with ``match_height`` None): pairs of more rows are matched at this many, smaller
        ones as given (``from_file(match_height="auto")``: :data:`AUTO_SCALE` times the trained height).
        """
        ring = int(getattr(model, "size_multiple", 16))  # rows the network needs a multiple of (IGEV: 32)
        for name, rows in (("match_height", match_height), ("max_match_height", max_match_height)):
            if rows is not None and (rows < ring or rows % ring):
                raise ValueError(f"{name} must be a positive multiple of {ring}, got {rows}")
        self.model = model.eval()
        self.flip_average = bool(flip_average)
        self.match_height = match_height
        self.precision = precision
        self.scale_range = bool(scale_range)
        self.max_match_height = max_match_height

    @classmethod
    def from_file(cls, path: str | Path, device: torch.device, precision: str = "fp32",
                  flip_average: bool = False, match_height: int | str | None = None,
                  scale_range: bool = True) -> "NetworkMatcher":
        """``match_height="trained"``: the pair height the weights were trained at (None when not recorded);
        ``"auto"``: pairs as given up to :data:`AUTO_SCALE` times that height, larger ones at it."""
        from ..stereo import load_model, prepare_for_inference

        model = prepare_for_inference(load_model(path, device), precision, device)
        trained = getattr(model.config, "trained_pair_height", None)
        most = None
        if match_height == "auto":
            match_height, most = None, (AUTO_SCALE * trained if trained else None)
        elif match_height == "trained":
            match_height = trained
        return cls(model, flip_average, match_height, precision, scale_range, most)

    @property
    def max_disparity(self) -> int:
        return int(self.model.config.max_disparity)

    def search_range(self, rows: int) -> int:
        """Disparities (px of the network's input) searched on ``rows``-row inputs."""
        if not self.scale_range:
            return self.max_disparity
        return scaled_disparity_range(self.model.config, rows)

    @property
    def trained_pair_height(self) -> int | None:
        """The pair height the weights were trained at (from their config), or None when not recorded."""
        return getattr(self.model.config, "trained_pair_height", None)

    def match_rows(self, pair_height: int) -> int:
        """Rows the network runs at on ``pair_height``-row pairs."""
        if self.match_height is not None:
            return self.match_height
        if self.max_match_height is not None and pair_height > self.max_match_height:
            return self.max_match_height
        ring = int(getattr(self.model, "size_multiple", 16))
        # e.g. IGEV (rows a multiple of 32) on 80-row pairs: match at the nearest multiple
        return pair_height if pair_height % ring == 0 else max(ring, int(round(pair_height / ring)) * ring)

    def scale(self, pair_height: int) -> float:
        """Pixels of ``pair_height``-row pairs per pixel of the pairs the network sees."""
        return pair_height / self.match_rows(pair_height)

    def disparity_precision(self, pair_height: int) -> float:
        """:data:`NETWORK_DISPARITY_PRECISION` at the matched size, in pixels of ``pair_height``-row pairs."""
        return NETWORK_DISPARITY_PRECISION * self.scale(pair_height)

    def _run(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        disp, conf = self.model(left, right)
        if self.flip_average:
            d2, c2 = self.model(left.flip(-2), right.flip(-2))
            disp, conf = 0.5 * (disp + d2.flip(-2)), 0.5 * (conf + c2.flip(-2))
        return disp, conf

    def match(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float) -> tuple[torch.Tensor, torch.Tensor]:
        param = next(self.model.parameters())
        left_d, right_d = left.to(param.device), right.to(param.device)
        h, w = int(left.shape[-2]), int(left.shape[-1])
        target = self.match_rows(h)
        with torch.no_grad(), disparity_range(self.model, self.search_range(target)):
            if target == h:
                disp, conf = self._run(left_d, right_d)
            else:
                size = (target, max(16, int(round(w * target / h / 16)) * 16))
                mode = "area" if size[0] < h else "bilinear"
                small = [F.interpolate(x, size=size, mode=mode) for x in (left_d, right_d)]
                disp, conf = self._run(*small)
                disp, conf = _upsample_ring(disp, h, w) * (w / size[1]), _upsample_ring(conf, h, w)
        return disp.float().to(left.device), conf.float().clamp(0, 1).to(left.device)


def _upsample_ring(x: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Bilinear ``(B, h0, w0)`` -> ``(B, h, w)``; the ring (rows) wraps when ``h`` is a multiple of ``h0``.

    One wrapped row on each end before an integer-factor upsampling puts the seam's rows between the last
    and the first row, where a clamped interpolation would repeat the edge rows.
    """
    h0 = int(x.shape[-2])
    x = x[:, None].float()
    if h % h0 == 0 and h0 > 1:
        k = h // h0
        x = torch.cat([x[..., -1:, :], x, x[..., :1, :]], dim=-2)
        x = F.interpolate(x, size=((h0 + 2) * k, w), mode="bilinear", align_corners=False)
        return x[:, 0, k:k + h]
    return F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)[:, 0]


class OnnxMatcher:
    """An exported stereo graph run by onnxruntime; its input size is fixed (``input_size = (H, W)``)."""

    name = "onnx"
    dense = True

    def __init__(self, path: str | Path):
        from ..export.onnx import OnnxStereo

        self.runner = OnnxStereo(path)
        self.input_size = (self.runner.height, self.runner.width)

    def match(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float) -> tuple[torch.Tensor, torch.Tensor]:
        if tuple(left.shape[-2:]) != self.input_size:
            raise InputError(f"the ONNX graph takes {self.input_size[1]}x{self.input_size[0]} pair images, got "
                             f"{left.shape[-1]}x{left.shape[-2]} (set --pair-height to {self.input_size[0]})",
                             str(self.runner.path))
        disp, conf = self.runner(left.detach().float().cpu().numpy(), right.detach().float().cpu().numpy())
        return torch.from_numpy(disp).to(left.device), torch.from_numpy(conf).clamp(0, 1).to(left.device)
