"""The paper's own fusion network, layer for layer as MODE / MCPDepth build it (``arch="mode"``).

MCPDepth's stage 2 is MODE's ``ModeFusion``; its released checkpoint (``MCPDepth_fusion_Deep360.tar``) loads
here unchanged, key for key. What it is, read from the reference code (docs/reference-parity.md has the
commit and the parity test):

- a "basic block" is two 3x3 conv-BN-ReLU with no residual sum (the reference builds a ``downsample`` branch
  but never applies or stores it);
- a depth encoder of ``2n`` channels in the order ``d1, c1, d2, c2, ...`` (each pair's range in metres, then
  its confidence), an image encoder of ``3m`` channels (the m cameras' RGB, ImageNet-normalized), both
  ``channels[0..2]`` wide with 2x2 max-pooling between scales;
- at each of the three scales a fusion stage (two blocks over the concatenated maps) whose output is only
  a skip connection: the depth encoder runs on unfused, and a fourth depth stage (pool, block, 2x2
  transposed convolution) starts the decoder;
- a decoder of block + transposed convolution per scale over ``[fusion_k, decoder]``, two blocks, a 1x1
  convolution and ``sigmoid * max_depth``. ``channels`` must double from scale to scale (the decoder's
  concatenations rely on it), and H and W must be multiples of 8.

Deep360's network is ``channels = (32, 64, 128, 256)``, 6 pairs, 4 cameras, ``max_depth = 1000``; it fuses in
pair 12's Cassini grid (1024 x 512 rows x columns, the ring along the rows) and takes the cameras' colours
``12_rgb1, 12_rgb2, 34_rgb1, 34_rgb2``, which for that rig are the four cameras in the grid's orientation
(:func:`mcpdepth.fusion.panoramas_in_grid`). The reference's loader crops every image by 3 columns
(``image_shift``); its ranges are clipped to ``[0, max_depth]`` and NaN is 0, as here.

``periodic_axis`` (off for parity) wraps the 3x3 convolutions' padding around the grid's ring ("v" for
Cassini rows, "u" for ERP columns); pooling and the 2x2 transposed convolutions need no padding.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import InputError
from .network import check_fusion_inputs

#: ImageNet statistics: the reference normalizes the fusion's RGB as its stage 1 does
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: the grids a ``mode`` network can fuse in (pipeline side): the first pair's Cassini grid, or the reference ERP
GRIDS = ("cassini", "erp")


@dataclass(frozen=True)
class ModeFusionConfig:
    """Hyper-parameters of :class:`ModeFusionNet` (JSON-serializable; ``arch`` tells the loader which net)."""

    n_pairs: int = 6
    n_cameras: int = 4
    max_depth: float = 1000.0
    channels: tuple[int, ...] = (32, 64, 128, 256)
    #: "u" / "v" wrap the 3x3 padding around that axis; None: zero padding (the reference)
    periodic_axis: str | None = None
    #: columns the panoramas move toward column 0 (black entering on the right) before normalization
    image_shift: int = 0
    #: where the pipeline fuses: "cassini" (the first pair's Cassini grid, H = 2W) or "erp" (reference ERP)
    grid: str = "cassini"
    #: where the weights came from (informational; ``mcpdepth weights import`` fills it)
    origin: str = ""
    arch: str = "mode"

    @property
    def head(self) -> str:
        """The output is a range regressed through a sigmoid, as :class:`~mcpdepth.fusion.FusionNet`'s "range"."""
        return "range"

    @property
    def image_in(self) -> int:
        return 3 * self.n_cameras


class _RingConv2d(nn.Conv2d):
    """3x3 convolution, no bias, padding 1: zero all round, or wrapped around ``periodic_axis``."""

    def __init__(self, c_in: int, c_out: int, periodic_axis: str | None):
        super().__init__(c_in, c_out, 3, padding=0 if periodic_axis else 1, bias=False)
        self.periodic_axis = periodic_axis

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.periodic_axis == "u":
            x = F.pad(torch.cat([x[..., -1:], x, x[..., :1]], dim=-1), (0, 0, 1, 1))
        elif self.periodic_axis == "v":
            x = F.pad(torch.cat([x[..., -1:, :], x, x[..., :1, :]], dim=-2), (1, 1, 0, 0))
        return super().forward(x)


def _conv_bn_relu(c_in: int, c_out: int, axis: str | None) -> nn.Sequential:
    # nested as the reference's Sequential(convbn(...), ReLU) so the keys read conv1.0.0.weight, conv1.0.1.*
    return nn.Sequential(nn.Sequential(_RingConv2d(c_in, c_out, axis), nn.BatchNorm2d(c_out)), nn.ReLU())


class _Block(nn.Module):
    """The reference's ``BasicBlock``: two 3x3 conv-BN-ReLU, no residual sum."""

    def __init__(self, c_in: int, c_out: int, axis: str | None):
        super().__init__()
        self.conv1 = _conv_bn_relu(c_in, c_out, axis)
        self.conv2 = _conv_bn_relu(c_out, c_out, axis)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.conv1(x))


def _up(c_in: int) -> list[nn.Module]:
    """2x2 stride-2 transposed convolution halving the channels, BN, ReLU."""
    return [nn.ConvTranspose2d(c_in, c_in // 2, 2, 2), nn.BatchNorm2d(c_in // 2), nn.ReLU()]


class ModeFusionNet(nn.Module):
    """MODE's / MCPDepth's fusion network (see the module doc); parameter names are the reference's.

    ``state_dict()`` keys are the reference checkpoint's without its ``module.feature_extraction.`` prefix
    (:func:`map_reference_fusion_state_dict`).
    """

    def __init__(self, n_pairs: int = 6, n_cameras: int = 4, max_depth: float = 1000.0,
                 channels: tuple[int, ...] = (32, 64, 128, 256), periodic_axis: str | None = None,
                 image_shift: int = 0, grid: str = "cassini", origin: str = ""):
        super().__init__()
        ch = tuple(int(c) for c in channels)
        if len(ch) != 4 or any(ch[k + 1] != 2 * ch[k] for k in range(3)) or ch[0] < 2:
            raise ValueError(f"channels must be four widths, each twice the one before (e.g. 32, 64, 128, 256), "
                             f"got {channels}")
        if n_pairs < 1 or n_cameras < 1 or not max_depth > 0:
            raise ValueError(f"ModeFusionNet needs n_pairs >= 1, n_cameras >= 1, max_depth > 0; got {n_pairs}, "
                             f"{n_cameras}, {max_depth}")
        if periodic_axis not in ("u", "v", None):
            raise ValueError(f"periodic_axis must be 'u', 'v' or None, got {periodic_axis!r}")
        if grid not in GRIDS:
            raise ValueError(f"grid must be one of {GRIDS}, got {grid!r}")
        if not 0 <= int(image_shift) < 64:
            raise ValueError(f"image_shift must be in 0..63 columns, got {image_shift}")
        self.config = ModeFusionConfig(int(n_pairs), int(n_cameras), float(max_depth), ch, periodic_axis,
                                       int(image_shift), grid, str(origin))
        ax = periodic_axis
        c0, c1, c2, c3 = ch
        self.depth_layer1 = nn.Sequential(_Block(2 * n_pairs, c0, ax), _Block(c0, c0, ax))
        self.depth_layer2 = nn.Sequential(nn.MaxPool2d(2), _Block(c0, c1, ax))
        self.depth_layer3 = nn.Sequential(nn.MaxPool2d(2), _Block(c1, c2, ax))
        self.rgb_layer1 = nn.Sequential(_Block(3 * n_cameras, c0, ax), _Block(c0, c0, ax))
        self.rgb_layer2 = nn.Sequential(nn.MaxPool2d(2), _Block(c0, c1, ax))
        self.rgb_layer3 = nn.Sequential(nn.MaxPool2d(2), _Block(c1, c2, ax))
        self.fusion_layer1 = nn.Sequential(_Block(2 * c0, c0, ax), _Block(c0, c0, ax))
        self.fusion_layer2 = nn.Sequential(_Block(2 * c1, c1, ax), _Block(c1, c1, ax))
        self.fusion_layer3 = nn.Sequential(_Block(2 * c2, c2, ax), _Block(c2, c2, ax))
        self.depth_layer4 = nn.Sequential(nn.MaxPool2d(2), _Block(c2, c3, ax), *_up(c3))
        self.depth_layer5 = nn.Sequential(_Block(c3, c2, ax), *_up(c2))  # in: fusion3 (c2) + depth4 (c3 / 2)
        self.depth_layer6 = nn.Sequential(_Block(c2, c1, ax), *_up(c1))
        self.depth_layer7 = nn.Sequential(_Block(c1, c0, ax), _Block(c0, c0, ax), nn.Conv2d(c0, 1, 1), nn.Sigmoid())

    @property
    def multiple(self) -> int:
        """H and W must be multiples of this (three 2x2 poolings)."""
        return 8

    def forward(self, depth: torch.Tensor, confidence: torch.Tensor, panoramas: torch.Tensor) -> torch.Tensor:
        """Range ``(B, H, W)`` in metres, in (0, max_depth).

        Args:
            depth: ``(B, n, H, W)`` the pairs' aligned ranges in metres (0 = none; NaN is taken as 0,
                values are clipped to ``[0, max_depth]`` as the reference's inputs are).
            confidence: ``(B, n, H, W)`` in [0, 1].
            panoramas: ``(B, 3m, H, W)`` RGB in [0, 1], cameras in rig order (normalized here).
        """
        cfg = self.config
        d = torch.nan_to_num(depth, nan=0.0, posinf=cfg.max_depth, neginf=0.0).clamp(0.0, cfg.max_depth)
        x = torch.stack([d, torch.nan_to_num(confidence, nan=0.0)], dim=2).flatten(1, 2)  # d1, c1, d2, c2, ...
        g = panoramas
        if cfg.image_shift:  # the reference loader's crop: content toward column 0, black on the right
            s = cfg.image_shift
            g = F.pad(g[..., s:], (0, s))
        mean = torch.tensor(IMAGENET_MEAN * cfg.n_cameras, dtype=g.dtype, device=g.device).view(1, -1, 1, 1)
        std = torch.tensor(IMAGENET_STD * cfg.n_cameras, dtype=g.dtype, device=g.device).view(1, -1, 1, 1)
        g = (g - mean) / std
        d1 = self.depth_layer1(x)
        d2 = self.depth_layer2(d1)
        d3 = self.depth_layer3(d2)
        d4 = self.depth_layer4(d3)
        g1 = self.rgb_layer1(g)
        g2 = self.rgb_layer2(g1)
        g3 = self.rgb_layer3(g2)
        f1 = self.fusion_layer1(torch.cat([d1, g1], dim=1))
        f2 = self.fusion_layer2(torch.cat([d2, g2], dim=1))
        f3 = self.fusion_layer3(torch.cat([d3, g3], dim=1))
        y = self.depth_layer5(torch.cat([f3, d4], dim=1))
        y = self.depth_layer6(torch.cat([f2, y], dim=1))
        y = self.depth_layer7(torch.cat([f1, y], dim=1))
        return y[:, 0] * cfg.max_depth

    def check_inputs(self, depth: torch.Tensor, confidence: torch.Tensor, panoramas: torch.Tensor, *_,
                     **__) -> None:
        """Raise ValueError naming the mismatch when the inputs do not fit this network."""
        check_fusion_inputs(depth, confidence, panoramas, self.config.n_pairs, self.config.n_cameras, 3,
                            self.multiple)

    def example_inputs(self, height: int, width: int, batch: int = 1) -> tuple[torch.Tensor, ...]:
        """Plausible random ``(depth, confidence, panoramas)`` on the network's device (shape checks, export)."""
        p = next(self.parameters())
        gen = torch.Generator().manual_seed(0)
        cfg = self.config
        d = torch.rand(batch, cfg.n_pairs, height, width, generator=gen) * min(cfg.max_depth, 50.0)
        c = torch.rand(batch, cfg.n_pairs, height, width, generator=gen)
        img = torch.rand(batch, cfg.image_in, height, width, generator=gen)
        return tuple(t.to(device=p.device, dtype=p.dtype) for t in (d, c, img))


def for_inference(net: ModeFusionNet) -> ModeFusionNet:
    """An eval-only copy of ``net`` with every BatchNorm folded into the convolution before it, in channels-last
    memory: the same function (float rounding aside), 2.6x faster on this CPU at 1024 x 512 (docs/results.md).

    Its state dict is no longer the reference's layout: keep ``net`` for saving and training.
    """
    import copy

    out = copy.deepcopy(net).eval()
    with torch.no_grad():
        for seq in [m for m in out.modules() if isinstance(m, nn.Sequential)]:
            for i in range(len(seq) - 1):
                conv, bn = seq[i], seq[i + 1]
                if not isinstance(bn, nn.BatchNorm2d) or not isinstance(conv, (nn.Conv2d, nn.ConvTranspose2d)):
                    continue
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
                shape = (-1, 1, 1, 1) if isinstance(conv, nn.Conv2d) else (1, -1, 1, 1)  # out channels' axis
                conv.weight.mul_(scale.view(shape))
                conv.bias = nn.Parameter((bias - bn.running_mean) * scale + bn.bias)
                seq[i + 1] = nn.Identity()
    return out.to(memory_format=torch.channels_last)


_PREFIXES = ("module.", "feature_extraction.")


def map_reference_fusion_state_dict(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The reference ``ModeFusion`` state dict with this module's names: ``module.`` (DataParallel) and
    ``feature_extraction.`` dropped; nothing else changes."""
    out = {}
    for key, value in state.items():
        for prefix in _PREFIXES:
            if key.startswith(prefix):
                key = key[len(prefix):]
        out[key] = value
    return out


def is_reference_fusion_state(state: Mapping[str, torch.Tensor]) -> bool:
    """True when ``state`` holds a ``ModeFusion`` (its first depth convolution is there)."""
    return "depth_layer1.0.conv1.0.0.weight" in map_reference_fusion_state_dict(state)


def mode_fusion_from_state(state: Mapping[str, torch.Tensor], source: str | Path, max_depth: float = 1000.0,
                           **kwargs) -> ModeFusionNet:
    """A :class:`ModeFusionNet` sized from a reference state dict and loaded with it (strict).

    Pairs, cameras and channels are read off the first depth, image and decoder layers; ``max_depth`` is not
    stored by the reference (Deep360's is 1000 m). ``kwargs`` go to the constructor (``periodic_axis``,
    ``image_shift``, ``grid``, ``origin``). InputError naming ``source`` when the tensors do not fit.
    """
    mapped = map_reference_fusion_state_dict(state)
    try:
        d0 = mapped["depth_layer1.0.conv1.0.0.weight"]
        r0 = mapped["rgb_layer1.0.conv1.0.0.weight"]
        widths = [mapped[f"depth_layer{k}.{i}.conv1.0.0.weight"].shape[0]
                  for k, i in ((1, 0), (2, 1), (3, 1), (4, 1))]
    except KeyError as e:
        raise InputError(f"not a reference ModeFusion state dict (no {e.args[0]})", str(source)) from None
    if d0.shape[1] % 2 or r0.shape[1] % 3:
        raise InputError(f"a ModeFusion takes 2n depth and 3m image channels, this one {d0.shape[1]} and "
                         f"{r0.shape[1]}", str(source))
    try:
        net = ModeFusionNet(d0.shape[1] // 2, r0.shape[1] // 3, max_depth, tuple(widths), **kwargs)
    except ValueError as e:
        raise InputError(str(e), str(source)) from None
    own = net.state_dict()
    missing = sorted(k for k in own if k not in mapped and not k.endswith("num_batches_tracked"))
    unexpected = sorted(k for k in mapped if k not in own)
    bad = sorted(k for k in own if k in mapped and mapped[k].shape != own[k].shape)
    if missing or unexpected or bad:
        first = (missing or unexpected or bad)[0]
        raise InputError(f"ModeFusion weights do not fit ({len(missing)} missing, {len(unexpected)} unexpected, "
                         f"{len(bad)} of another shape; first: {first})", str(source))
    with torch.no_grad():
        for key, value in mapped.items():
            own[key].copy_(value)
    return net
