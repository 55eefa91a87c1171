"""The learned fusion network (the paper follows MODE): aligned depth + confidence and panoramas -> one range map.

Inputs, all in the reference grid (ERP of the reference camera, or the first pair's Cassini grid):

- ``depth`` ``(B, n, H, W)``: the n pairs' aligned ranges in meters (0 = none), scaled by ``1 / max_depth``
  inside the network;
- ``confidence`` ``(B, n, H, W)`` in [0, 1];
- ``panoramas`` ``(B, 3m, H, W)`` in [0, 1]: the RGB image of every one of the m cameras, turned into the
  reference grid by rotation only (:func:`mcpdepth.fusion.splat.panoramas_in_grid`), cameras in rig order.
  The paper's supplement feeds "6 depth maps, 6 confidence maps, and 4 panoramas" for Deep360's 4 cameras
  (and 3/3/3 for 3D60), i.e. one panorama per camera, not per pair: so the channel counts are
  ``2n`` into the depth encoder and ``3m`` into the image encoder.

Two heads (``head``):

- ``"range"`` (the paper's): a 3x3 head gives ``sigmoid(.) · max_depth``, so the output is in (0, max_depth).
  Depth enters as ``depth / max_depth``.
- ``"select"``: the network chooses among the candidates instead of regressing depth. Its depth encoder takes,
  for every pair and for the classical fusion (the *prior*, :func:`~mcpdepth.fusion.classical.fuse_classical`),
  the log range ``log r / log max_depth``, the confidence and the relative precision
  (:func:`~mcpdepth.fusion.precision.relative_precision`; 1 for the prior): ``3 (n + 1)`` channels. The head gives ``n + 1`` logits and a correction ``t``; the range is
  ``exp(Σ_k softmax(logits)_k log r_k + residual · tanh t)``, the softmax over the valid candidates only, and
  0 where there is none. The head starts at zero with the prior's logit at :data:`PRIOR_LOGIT`, so an
  untrained network returns the classical fusion blended (in log range) with weight 1 / (1 + n e^-6) = 0.985
  for 6 pairs; the output always stays within ``exp(±residual)`` of the candidates' range. Depth regressed
  through a sigmoid over 0..max_depth has poor relative precision at indoor ranges (1 m is 1 % of the output
  range at 100 m); this head trains in minutes on CPU and never does worse than its candidates allow.

Architecture: two encoders (depth+confidence, panoramas) of ``channels`` = 32/64/128/256 (two 3x3
conv-BN-ReLU per scale, stride 2 between scales); at each scale the two are fused (concat, 1x1 conv) and
the fused map feeds the next depth stage and the decoder's skip; a U-Net decoder (bilinear x2, concat
skip, two 3x3 convs) and a 3x3 head. Convolutions wrap around the grid's 360° axis (``periodic_axis``:
"u" for ERP, "v" for Cassini) by concatenating slices, which exports to standard ONNX ops. H and W must be
multiples of ``2 ** (len(channels) - 1)``.

Weights are stored as safetensors next to a JSON config (:func:`save_fusion_net`, :func:`load_fusion_net`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

from ..errors import InputError
from ..io.weights import check_weights_file
from ..io.atomic import atomic_path, write_text_atomic

FORMAT = "mcpdepth.fusion/1"
HEADS = ("range", "select")
#: the prior's initial logit in the "select" head: softmax weight 1 / (1 + n e^-6) (0.985 for 6 pairs)
PRIOR_LOGIT = 6.0


@dataclass(frozen=True)
class FusionConfig:
    n_pairs: int
    n_cameras: int
    max_depth: float
    channels: tuple[int, ...] = (32, 64, 128, 256)
    image_channels: int = 3
    periodic_axis: str | None = "u"
    head: str = "range"
    #: "select" head: bound of the log-range correction
    residual: float = 0.2

    @property
    def depth_in(self) -> int:
        return 2 * self.n_pairs if self.head == "range" else 3 * (self.n_pairs + 1)

    @property
    def head_out(self) -> int:
        return 1 if self.head == "range" else self.n_pairs + 2

    @property
    def image_in(self) -> int:
        return self.image_channels * self.n_cameras


def check_fusion_inputs(depth: torch.Tensor, confidence: torch.Tensor, panoramas: torch.Tensor, n_pairs: int,
                        n_cameras: int, image_channels: int, multiple: int) -> None:
    """ValueError naming the mismatch unless ``depth``, ``confidence`` are ``(B, n_pairs, H, W)``, ``panoramas``
    ``(B, n_cameras * image_channels, H, W)`` and H, W multiples of ``multiple``: the inputs of both fusion nets."""
    if depth.ndim != 4 or depth.shape[1] != n_pairs or confidence.shape != depth.shape:
        raise ValueError(f"depth and confidence must be (B, {n_pairs}, H, W), got {tuple(depth.shape)} and "
                         f"{tuple(confidence.shape)}")
    if panoramas.shape != (depth.shape[0], n_cameras * image_channels, *depth.shape[2:]):
        raise ValueError(f"panoramas must be (B, {n_cameras * image_channels}, H, W) = {n_cameras} cameras x "
                         f"{image_channels}, got {tuple(panoramas.shape)}")
    h, w = depth.shape[2:]
    if h % multiple or w % multiple:
        raise ValueError(f"H and W must be multiples of {multiple}, got {h}x{w}")


class PeriodicConv(nn.Module):
    """3x3 (or kxk) conv-BN-ReLU whose padding wraps around ``periodic_axis`` and is zero on the other axis."""

    def __init__(self, c_in: int, c_out: int, kernel: int = 3, stride: int = 1, periodic_axis: str | None = "u",
                 act: bool = True):
        super().__init__()
        self.pad = kernel // 2
        self.periodic_axis = periodic_axis
        self.conv = nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=0, bias=False)
        self.bn = nn.BatchNorm2d(c_out)
        self.act = act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.pad
        if p:
            if self.periodic_axis == "u":
                x = F.pad(torch.cat([x[..., -p:], x, x[..., :p]], dim=-1), (0, 0, p, p))
            elif self.periodic_axis == "v":
                x = F.pad(torch.cat([x[..., -p:, :], x, x[..., :p, :]], dim=-2), (p, p, 0, 0))
            else:
                x = F.pad(x, (p, p, p, p))
        x = self.bn(self.conv(x))
        return F.relu(x) if self.act else x


def _block(c_in: int, c_out: int, stride: int, axis: str | None) -> nn.Sequential:
    return nn.Sequential(PeriodicConv(c_in, c_out, 3, stride, axis), PeriodicConv(c_out, c_out, 3, 1, axis))


class FusionNet(nn.Module):
    """MODE-style fusion for a rig of ``n_cameras`` cameras and ``n_pairs`` pairs (``head``: see the module doc)."""

    def __init__(self, n_pairs: int, n_cameras: int, max_depth: float, channels: tuple[int, ...] = (32, 64, 128, 256),
                 image_channels: int = 3, periodic_axis: str | None = "u", head: str = "range", residual: float = 0.2):
        super().__init__()
        if head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {head!r}")
        if n_pairs < 1 or n_cameras < 2 or not max_depth > 0:
            raise ValueError(f"FusionNet needs n_pairs >= 1, n_cameras >= 2, max_depth > 0; got {n_pairs}, "
                             f"{n_cameras}, {max_depth}")
        if periodic_axis not in ("u", "v", None):
            raise ValueError(f"periodic_axis must be 'u', 'v' or None, got {periodic_axis!r}")
        self.config = FusionConfig(int(n_pairs), int(n_cameras), float(max_depth), tuple(int(c) for c in channels),
                                   int(image_channels), periodic_axis, head, float(residual))
        cfg, ax = self.config, periodic_axis
        ch = cfg.channels
        self.depth_encoder = nn.ModuleList(
            [_block(cfg.depth_in if s == 0 else ch[s - 1], ch[s], 1 if s == 0 else 2, ax) for s in range(len(ch))])
        self.image_encoder = nn.ModuleList(
            [_block(cfg.image_in if s == 0 else ch[s - 1], ch[s], 1 if s == 0 else 2, ax) for s in range(len(ch))])
        self.fuse = nn.ModuleList([PeriodicConv(2 * c, c, 1, 1, ax) for c in ch])
        self.decoder = nn.ModuleList([_block(ch[s + 1] + ch[s], ch[s], 1, ax) for s in range(len(ch) - 1)])
        self.head = nn.Conv2d(ch[0], cfg.head_out, 3, padding=0)
        if head == "select":
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)
            with torch.no_grad():
                self.head.bias[cfg.n_pairs] = PRIOR_LOGIT

    @property
    def multiple(self) -> int:
        """H and W must be multiples of this."""
        return 2 ** (len(self.config.channels) - 1)

    def forward(self, depth: torch.Tensor, confidence: torch.Tensor, panoramas: torch.Tensor,
                precision: torch.Tensor | None = None, prior: torch.Tensor | None = None,
                prior_confidence: torch.Tensor | None = None) -> torch.Tensor:
        """Range ``(B, H, W)`` in meters from the pairs' ``depth``, ``confidence`` ``(B, n, H, W)`` and ``panoramas``.

        ``panoramas`` is ``(B, 3m, H, W)``. The "select" head also takes the pairs' relative ``precision``
        ``(B, n, H, W)`` and the classical fusion's ``prior`` range and ``prior_confidence`` ``(B, H, W)``.
        """
        cfg = self.config
        if cfg.head == "range":
            return torch.sigmoid(self._head(torch.cat([depth / cfg.max_depth, confidence], dim=1), panoramas))[:, 0] \
                * cfg.max_depth
        if precision is None or prior is None or prior_confidence is None:
            raise ValueError("the 'select' head needs precision, prior and prior_confidence")
        r = torch.cat([depth, prior[:, None]], dim=1)
        valid = torch.isfinite(r) & (r > 0)
        vf = valid.to(r.dtype)
        log_r = torch.log(torch.where(valid, r, torch.ones_like(r)).clamp_min(1e-3))  # 0 where no candidate
        c = torch.cat([confidence, prior_confidence[:, None]], dim=1)
        p = torch.cat([precision, torch.ones_like(prior[:, None])], dim=1)
        x = torch.cat([log_r / math.log(cfg.max_depth), c * vf, p * vf], dim=1)
        h = self._head(x, panoramas)
        weights = h[:, : cfg.n_pairs + 1].masked_fill(~valid, -1e4).softmax(dim=1)
        out = torch.exp((weights * log_r).sum(1) + cfg.residual * torch.tanh(h[:, cfg.n_pairs + 1]))
        return out * valid.any(1).to(out.dtype)

    def _head(self, x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """The two encoders, their fusion per scale, the U-Net decoder and the head's convolution."""
        cfg = self.config
        skips = []
        for s in range(len(cfg.channels)):
            x = self.depth_encoder[s](x)
            g = self.image_encoder[s](g)
            x = self.fuse[s](torch.cat([x, g], dim=1))
            skips.append(x)
        for s in range(len(cfg.channels) - 2, -1, -1):
            x = self._upsample(x)
            x = self.decoder[s](torch.cat([x, skips[s]], dim=1))
        return self.head(self._pad_head(x))

    def _upsample(self, x: torch.Tensor) -> torch.Tensor:
        """Bilinear x2 that interpolates across the seam of the periodic axis (wrap one pixel, crop two)."""
        ax = self.config.periodic_axis
        if ax == "u":
            x = torch.cat([x[..., -1:], x, x[..., :1]], dim=-1)
        elif ax == "v":
            x = torch.cat([x[..., -1:, :], x, x[..., :1, :]], dim=-2)
        x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
        if ax == "u":
            return x[..., 2:-2]
        if ax == "v":
            return x[..., 2:-2, :]
        return x

    def _pad_head(self, x: torch.Tensor) -> torch.Tensor:
        ax = self.config.periodic_axis
        if ax == "u":
            return F.pad(torch.cat([x[..., -1:], x, x[..., :1]], dim=-1), (0, 0, 1, 1))
        if ax == "v":
            return F.pad(torch.cat([x[..., -1:, :], x, x[..., :1, :]], dim=-2), (1, 1, 0, 0))
        return F.pad(x, (1, 1, 1, 1))

    def check_inputs(self, depth: torch.Tensor, confidence: torch.Tensor, panoramas: torch.Tensor,
                     precision: torch.Tensor | None = None, prior: torch.Tensor | None = None,
                     prior_confidence: torch.Tensor | None = None) -> None:
        """Raise ValueError naming the mismatch when the inputs do not fit this network."""
        cfg = self.config
        check_fusion_inputs(depth, confidence, panoramas, cfg.n_pairs, cfg.n_cameras, cfg.image_channels,
                            self.multiple)
        h, w = depth.shape[2:]
        if cfg.head == "select":
            if precision is None or precision.shape != depth.shape:
                raise ValueError(f"precision must be (B, {cfg.n_pairs}, H, W) like depth, got "
                                 f"{None if precision is None else tuple(precision.shape)}")
            for name, t in (("prior", prior), ("prior_confidence", prior_confidence)):
                if t is None or t.shape != (depth.shape[0], h, w):
                    raise ValueError(f"{name} must be (B, H, W) = {(depth.shape[0], h, w)}, got "
                                     f"{None if t is None else tuple(t.shape)}")

    def example_inputs(self, height: int, width: int, batch: int = 1) -> tuple[torch.Tensor, ...]:
        """Plausible random inputs (for shape checks and ONNX export) on the network's device.

        ``(depth, confidence, panoramas)``, and for the "select" head also ``(precision, prior, prior_confidence)``.
        """
        p = next(self.parameters())
        gen = torch.Generator().manual_seed(0)
        cfg = self.config
        d = torch.rand(batch, cfg.n_pairs, height, width, generator=gen) * cfg.max_depth
        c = torch.rand(batch, cfg.n_pairs, height, width, generator=gen)
        img = torch.rand(batch, cfg.image_in, height, width, generator=gen)
        out = (d, c, img)
        if cfg.head == "select":
            prec = torch.rand(batch, cfg.n_pairs, height, width, generator=gen)
            out = out + (prec, d.median(dim=1).values, c.mean(dim=1))
        return tuple(t.to(device=p.device, dtype=p.dtype) for t in out)


def config_path(weights: str | Path) -> Path:
    """The JSON config next to a weights file: ``fusion.safetensors`` -> ``fusion.json``."""
    return Path(weights).with_suffix(".json")


def save_fusion_net(net: nn.Module, path: str | Path) -> Path:
    """Write ``path`` (safetensors, CPU tensors) and its JSON config (:func:`config_path`), both atomically.

    ``net`` is a :class:`FusionNet` or a :class:`~mcpdepth.fusion.mode.ModeFusionNet` (its config says
    ``"arch": "mode"``, which :func:`load_fusion_net` reads).
    """
    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    with atomic_path(path, suffix=".safetensors") as tmp:
        save_file(state, str(tmp), metadata={"format": FORMAT})
    cfg = {"format": FORMAT, **asdict(net.config)}
    cfg["channels"] = list(cfg["channels"])
    write_text_atomic(config_path(path), json.dumps(cfg, indent=2) + "\n")
    return path


def load_fusion_net(path: str | Path, device: str | torch.device = "cpu") -> nn.Module:
    """Read a network written by :func:`save_fusion_net`; InputError naming the file on any problem."""
    path = check_weights_file(path)
    cpath = config_path(path)
    try:
        cfg = json.loads(cpath.read_text())
    except FileNotFoundError:
        raise InputError("fusion config not found (expected next to the weights)", str(cpath)) from None
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read fusion config ({e.__class__.__name__})", str(cpath)) from None
    if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
        raise InputError(f"not a fusion config (format should be {FORMAT!r})", str(cpath))
    try:
        if cfg.get("arch", "unet") == "mode":  # the reference's network (fusion/mode.py)
            from .mode import ModeFusionNet

            net = ModeFusionNet(cfg["n_pairs"], cfg["n_cameras"], cfg["max_depth"], tuple(cfg["channels"]),
                                cfg.get("periodic_axis"), cfg.get("image_shift", 0), cfg.get("grid", "cassini"),
                                cfg.get("origin", ""))
        elif cfg.get("arch", "unet") != "unet":
            raise ValueError(f"unknown arch {cfg['arch']!r} (known: unet, mode)")
        else:
            net = FusionNet(cfg["n_pairs"], cfg["n_cameras"], cfg["max_depth"], tuple(cfg["channels"]),
                            cfg.get("image_channels", 3), cfg.get("periodic_axis", "u"), cfg.get("head", "range"),
                            cfg.get("residual", 0.2))
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"bad fusion config ({e})".splitlines()[0], str(cpath)) from None
    try:
        state = load_file(str(path), device=str(device))
    except Exception as e:  # safetensors raises its own error types for corrupt files
        raise InputError(f"not a readable safetensors file ({e.__class__.__name__})", str(path)) from None
    try:
        missing, unexpected = net.load_state_dict(state, strict=False)
    except RuntimeError:  # a tensor of the wrong shape
        raise InputError("weights do not fit the config (tensor shapes differ)", str(path)) from None
    if missing or unexpected:
        raise InputError(f"weights do not fit the config ({len(missing)} missing, {len(unexpected)} unexpected "
                         f"tensors)", str(path))
    return net.to(device)
