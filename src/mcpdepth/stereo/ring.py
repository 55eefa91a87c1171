"""Convolutions that can wrap around the 360° axis ("ring") of pair images.

Pair images are ``(B, C, H, W)`` (2D) or cost volumes ``(B, C, D, H, W)`` (3D); in both the ring is
the second-to-last dimension (rows, H). With ``circular=True`` the padding along the ring copies rows
from the other end instead of zeros, so a layer commutes with ``torch.roll`` along H by a multiple of
its stride. The other axes keep zero padding. The modules subclass the plain torch layers so their
parameters keep the names ``weight``/``bias`` (PSMNet checkpoints load unchanged).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ..cpu import bf16_convolution_native

RING_DIM = -2  # the 360° axis: rows of (B, C, H, W) and (B, C, D, H, W)


def ring_pad(x: torch.Tensor, before: int, after: int) -> torch.Tensor:
    """Pad ``x`` along the ring axis (dim -2) by wrapping: ``before`` rows from the end, ``after`` from the start.

    Both counts must not exceed the ring length. Written with ``narrow``/``cat`` (not ``F.pad``) so it
    exports to plain ONNX Slice/Concat at any opset.
    """
    if before == 0 and after == 0:
        return x
    n = int(x.shape[RING_DIM])
    if before > n or after > n:
        raise ValueError(f"ring of {n} rows is too short to wrap-pad by ({before}, {after})")
    parts = [x.narrow(RING_DIM, n - before, before)] if before else []
    parts.append(x)
    if after:
        parts.append(x.narrow(RING_DIM, 0, after))
    return torch.cat(parts, dim=RING_DIM)


def is_exporting() -> bool:
    """True while tracing or exporting to ONNX: layers then build the plain graph (no in-place fixes)."""
    return torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()


def _onednn_conv(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride: tuple[int, ...],
                 padding: tuple[int, ...], dilation: tuple[int, ...], groups: int,
                 relu: bool = False) -> torch.Tensor:
    """``F.conv2d`` / ``F.conv3d`` (then ReLU when ``relu``), sent to oneDNN on the CPU for inference.

    PyTorch's heuristic picks its slow reference kernel when ``C * D * H`` of a 3D input is small (the
    thin wrapped slabs below, every layer of small-channel models); oneDNN is many times faster there,
    and applies the ReLU as a post-op (no extra pass over the tensor). Autograd, tracing and other
    devices keep ``F.conv*``, and so does bf16 on a CPU whose oneDNN has no bf16 convolution
    (:func:`mcpdepth.cpu.bf16_convolution_native`): PyTorch's reference kernels give the same numbers there.
    """
    needs_grad = torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad)
    fast = (x.device.type == "cpu" and torch.backends.mkldnn.is_available() and not needs_grad
            and not is_exporting()
            and (x.dtype == torch.float32 or (x.dtype == torch.bfloat16 and bf16_convolution_native())))
    if not fast:
        y = (F.conv3d if x.dim() == 5 else F.conv2d)(x, weight, bias, stride, padding, dilation, groups)
        return F.relu(y) if relu else y
    return torch.ops.mkldnn._convolution_pointwise(x, weight, bias, list(padding), list(stride), list(dilation), groups,
                                                   "relu" if relu else "none", [], "")


def _ring_split(padding: tuple[int, ...]) -> tuple[int, tuple[int, ...]]:
    """Split a padding tuple into the ring part (second to last) and the rest (ring set to 0)."""
    rest = list(padding)
    ring = rest[-2]
    rest[-2] = 0
    return ring, tuple(rest)


def _ring_conv(conv: nn.Module, x: torch.Tensor, ring_padding: int, other_padding: tuple[int, ...]) -> torch.Tensor:
    """``conv``'s convolution of ``x`` with ``ring_padding`` rows wrapped along H, ``other_padding`` zeros elsewhere.

    Instead of a wrap-padded copy of the input this runs the plain zero-padded convolution and recomputes
    only the few output rows whose window crosses the ring's ends from thin wrapped slabs of the input
    (same numbers, one input-sized copy less per layer).
    """
    p, s = ring_padding, conv.stride[-2]
    span = conv.dilation[-2] * (conv.kernel_size[-2] - 1)  # rows covered by one window, minus 1
    n = int(x.shape[RING_DIM])
    args = (conv.weight, conv.bias, conv.stride)
    tail = (conv.dilation, conv.groups, conv.relu)
    full_padding = other_padding[:-2] + (p,) + other_padding[-1:]
    if n < 2 * (span + s):  # short ring: windows may wrap at both ends, pad the whole input
        return _onednn_conv(ring_pad(x, p, p), *args, other_padding, *tail)
    y = _onednn_conv(x, *args, full_padding, *tail)
    m = int(y.shape[RING_DIM])
    top = -(-p // s)                                           # windows starting above row 0
    first_bottom = max(top, -(-(n + p - span) // s))           # windows ending below row n - 1
    fixes = []
    if top:
        rows = (top - 1) * s + span - p + 1
        slab = torch.cat([x.narrow(RING_DIM, n - p, p), x.narrow(RING_DIM, 0, rows)], dim=RING_DIM)
        fixes.append((0, slab))
    if first_bottom < m:
        start = first_bottom * s - p
        extra = (m - 1) * s + span - p - (n - 1)  # rows past the end, taken from the ring's start
        slab = torch.cat([x.narrow(RING_DIM, start, n - start), x.narrow(RING_DIM, 0, extra)], dim=RING_DIM)
        fixes.append((first_bottom, slab))
    fixed = [(row, _onednn_conv(slab, *args, other_padding, *tail)) for row, slab in fixes]
    if not is_exporting():
        for row, rows in fixed:  # in place: no copy of the (large) output
            y.narrow(RING_DIM, row, int(rows.shape[RING_DIM])).copy_(rows)
        return y
    parts, at = [], 0
    for row, rows in fixed:
        if row > at:
            parts.append(y.narrow(RING_DIM, at, row - at))
        parts.append(rows)
        at = row + int(rows.shape[RING_DIM])
    if at < m:
        parts.append(y.narrow(RING_DIM, at, m - at))
    return torch.cat(parts, dim=RING_DIM)


class RingConv2d(nn.Conv2d):
    """``nn.Conv2d`` whose padding along H (rows) wraps around; W keeps zero padding."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.ring_padding, self.padding = _ring_split(self.padding)
        #: apply ReLU to the output (set by ``prepare_for_inference`` when it folds a following ReLU in)
        self.relu = False
        if self.padding_mode != "zeros":
            raise ValueError("RingConv2d pads with zeros along W")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if is_exporting():  # the plain graph: Concat, then Conv
            y = super().forward(ring_pad(x, self.ring_padding, self.ring_padding))
            return F.relu(y) if self.relu else y
        return _ring_conv(self, x, self.ring_padding, self.padding)


class RingConv3d(nn.Conv3d):
    """``nn.Conv3d`` on ``(B, C, D, H, W)`` whose padding along H wraps around; D and W keep zeros.

    See :func:`_ring_conv` for how the wrapped rows are computed without a padded copy of the volume.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.ring_padding, self.padding = _ring_split(self.padding)
        #: apply ReLU to the output (set by ``prepare_for_inference`` when it folds a following ReLU in)
        self.relu = False
        if self.padding_mode != "zeros":
            raise ValueError("RingConv3d pads with zeros along D and W")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _ring_conv(self, x, self.ring_padding, self.padding)


class RingConvTranspose3d(nn.ConvTranspose3d):
    """``nn.ConvTranspose3d`` (kernel 3, stride 2, padding 1, output_padding 1) that wraps along H.

    A transposed convolution scatters input row ``i`` to output rows ``2i - 1 .. 2i + 1``; the plain
    layer drops row ``-1``. On a ring that contribution belongs to the last output row. Appending input
    row 0 after the last row, running the plain layer and keeping the first ``2n`` rows puts it there.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        ok = (self.kernel_size[-2], self.stride[-2], self.padding[-2], self.output_padding[-2]) == (3, 2, 1, 1)
        if not ok:
            raise ValueError("RingConvTranspose3d supports kernel 3, stride 2, padding 1, output_padding 1 along H")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = int(x.shape[RING_DIM])
        if is_exporting() or n < 2:  # the plain graph: Concat, ConvTranspose, Slice
            return super().forward(ring_pad(x, 0, 1)).narrow(RING_DIM, 0, 2 * n)
        # only the last output row misses its wrapped term; it depends on input rows n-1 and 0 alone, so it is
        # recomputed from that 2-row slab and written in place (a narrowed output would be copied by every
        # convolution that reads it)
        y = super().forward(x)
        slab = torch.cat([x.narrow(RING_DIM, n - 1, 1), x.narrow(RING_DIM, 0, 1)], dim=RING_DIM)
        y.narrow(RING_DIM, 2 * n - 1, 1).copy_(super().forward(slab).narrow(RING_DIM, 1, 1))
        return y


def conv2d(cin: int, cout: int, kernel_size: int, stride: int = 1, padding: int = 0, dilation: int = 1,
           bias: bool = False, circular: bool = False) -> nn.Conv2d:
    """A 2D convolution, wrapping along H when ``circular``."""
    cls = RingConv2d if circular and padding else nn.Conv2d
    return cls(cin, cout, kernel_size, stride=stride, padding=padding, dilation=dilation, bias=bias)


def conv3d(cin: int, cout: int, kernel_size: int, stride: int = 1, padding: int = 0, bias: bool = False,
           circular: bool = False) -> nn.Conv3d:
    """A 3D convolution over ``(D, H, W)``, wrapping along H when ``circular``."""
    cls = RingConv3d if circular and padding else nn.Conv3d
    return cls(cin, cout, kernel_size, stride=stride, padding=padding, bias=bias)


def conv_transpose3d_up2(cin: int, cout: int, circular: bool = False) -> nn.ConvTranspose3d:
    """PSMNet's 2x up-sampling transposed convolution (kernel 3, stride 2, padding 1, output_padding 1)."""
    cls = RingConvTranspose3d if circular else nn.ConvTranspose3d
    return cls(cin, cout, 3, stride=2, padding=1, output_padding=1, bias=False)


def conv_bn2d(cin: int, cout: int, kernel_size: int, stride: int, padding: int, dilation: int = 1,
              circular: bool = False) -> nn.Sequential:
    """Conv2d (no bias) + BatchNorm2d; PSMNet's ``convbn`` (padding = dilation when dilated)."""
    pad = dilation if dilation > 1 else padding
    return nn.Sequential(conv2d(cin, cout, kernel_size, stride, pad, dilation, circular=circular), nn.BatchNorm2d(cout))


def conv_bn3d(cin: int, cout: int, kernel_size: int = 3, stride: int = 1, padding: int = 1,
              circular: bool = False) -> nn.Sequential:
    """Conv3d (no bias) + BatchNorm3d; PSMNet's ``convbn_3d``."""
    return nn.Sequential(conv3d(cin, cout, kernel_size, stride, padding, circular=circular), nn.BatchNorm3d(cout))


def upsample_linear(x: torch.Tensor, size: int, dim: int, align_corners: bool, circular: bool = False,
                    start: int = 0, stop: int | None = None) -> torch.Tensor:
    """Linear interpolation of ``x`` along ``dim`` to ``size`` samples, returning output samples ``[start, stop)``.

    Same values as ``F.interpolate(..., mode='linear'/'bilinear'/'trilinear')`` along that axis for
    ``circular=False``; with ``circular=True`` the axis is periodic (sample ``n`` is sample 0) and
    output sample ``o`` sits at input coordinate ``(o + 0.5) n / size - 0.5`` modulo ``n``
    (``align_corners`` is ignored, a ring has no corners). Returning a window of the output lets
    callers process a large up-sampled tensor in tiles with identical results.
    """
    n = int(x.shape[dim])
    stop = size if stop is None else stop
    # indices depend on sizes only: computed on the host in float64 (constants in an exported graph)
    o = np.arange(start, stop, dtype=np.float64)
    if circular:
        src = (o + 0.5) * (n / size) - 0.5
        i0 = np.floor(src)
        frac = src - i0
        i0 = np.mod(i0, n).astype(np.int64)
        i1 = np.mod(i0 + 1, n)
    else:
        if align_corners:
            src = o * ((n - 1) / (size - 1)) if size > 1 else np.zeros_like(o)
        else:
            src = np.maximum((o + 0.5) * (n / size) - 0.5, 0.0)
        i0 = np.minimum(np.floor(src), n - 1)
        frac = src - i0
        i0 = i0.astype(np.int64)
        i1 = np.minimum(i0 + 1, n - 1)
    shape = [1] * x.dim()
    shape[dim] = -1
    w = torch.as_tensor(frac, dtype=x.dtype, device=x.device).view(shape)
    a = x.index_select(dim, torch.as_tensor(i0, device=x.device))
    b = x.index_select(dim, torch.as_tensor(i1, device=x.device))
    return a + (b - a) * w
