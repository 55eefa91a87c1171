"""PSMNet's concatenation cost volume, built with one gather instead of a loop over disparities.

:func:`concat_cost_volume` builds the volume; :func:`concat_volume_conv` computes the first 3D convolution
of that volume directly from the two feature maps (the same numbers, without the 2C-channel volume).
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .ring import RingConv3d, _onednn_conv, ring_pad


def concat_cost_volume(left: torch.Tensor, right: torch.Tensor, levels: int,
                       memory_format: torch.memory_format = torch.contiguous_format, first_level: int = 0,
                       columns: tuple[int, int] | None = None) -> torch.Tensor:
    """Stack left features with right features shifted by each disparity level.

    Level ``d`` at column ``u`` holds ``left[..., u]`` and ``right[..., u - d]`` (the right image sees a
    point ``d`` columns to the left); where ``u < d`` both halves are 0, as in PSMNet.

    Args:
        left, right: ``(B, C, H, W)`` features (same shape, dtype, device).
        levels: number of disparity levels ``D`` (feature pixels).
        memory_format: layout of the result (``torch.channels_last_3d`` suits oneDNN convolutions).
        first_level, columns: build only levels ``first_level .. first_level + levels - 1`` and columns
            ``[columns[0], columns[1])`` of the full volume (thin blocks of it, same values).

    Returns:
        ``(B, 2C, D, H, W)`` volume: channels ``[:C]`` left, ``[C:]`` shifted right.
    """
    if left.shape != right.shape:
        raise ValueError(f"left and right features differ in shape: {tuple(left.shape)} vs {tuple(right.shape)}")
    c, h, w = (int(s) for s in left.shape[1:])
    u0, u1 = columns if columns is not None else (0, w)
    w = u1 - u0
    # indices and mask depend on sizes only: host constants, no loop in the graph
    d = np.arange(first_level, first_level + levels)[:, None]
    u = np.arange(u0, u1)[None, :]
    index = torch.as_tensor(np.maximum(u - d, 0).reshape(-1), device=left.device)
    mask = torch.as_tensor((u >= d).reshape(1, levels, 1, w, 1), device=left.device, dtype=left.dtype)
    # built channels-last, (B, D, H, W, 2C), so the concatenation writes each voxel's channels contiguously
    lf = left[..., u0:u1].permute(0, 2, 3, 1).unsqueeze(1).expand(-1, levels, -1, -1, -1)
    rf = right.permute(0, 2, 3, 1).index_select(2, index).view(-1, h, levels, w, c).transpose(1, 2)
    volume = torch.cat([lf, rf], dim=-1)
    volume.mul_(mask)  # in place: the volume is the largest tensor of the network
    return volume.permute(0, 4, 1, 2, 3).contiguous(memory_format=memory_format)


def fusable_first_conv(conv: nn.Module) -> bool:
    """True when :func:`concat_volume_conv` can stand in for ``conv`` (3x3x3, stride 1, padding 1, no groups)."""
    if not isinstance(conv, nn.Conv3d) or conv.groups != 1 or tuple(conv.kernel_size) != (3, 3, 3):
        return False
    ring = conv.ring_padding if isinstance(conv, RingConv3d) else conv.padding[1]
    padding = (conv.padding[0], ring, conv.padding[2])
    return tuple(conv.stride) == (1, 1, 1) and tuple(conv.dilation) == (1, 1, 1) and padding == (1, 1, 1)


def concat_volume_conv(left: torch.Tensor, right: torch.Tensor, levels: int, conv: nn.Conv3d) -> torch.Tensor:
    """``conv(concat_cost_volume(left, right, levels))`` without building the volume (differentiable).

    The volume is linear in the features and each level is the right map shifted, so a 3x3x3 convolution
    of it is a sum of 2D convolutions of ``left`` and ``right`` read at shifted columns. Writing
    ``t = u - d`` (column minus level), the right half contributes ``P(h, t)``: ``right`` convolved with
    a 3x5 kernel (the three level taps folded onto column offsets ``j - a``; PSMNet's mask ``u >= d`` is
    the zero padding left of column 0). The left half contributes ``C_m(h, u)`` with ``m = clip(t, -3, 2)``:
    for ``t >= 2`` the whole 3x3x3 window lies inside the mask, for ``t <= -3`` outside, in between the
    mask cuts the window; six 2D maps hold these cases. One gather-and-add (``embedding_bag``) writes each
    output voxel once. This holds inside the level range and left of the last column; there the
    zero padding along D and W cuts windows the 2D maps do not know about, so levels ``0``, ``D - 1`` and
    column ``W - 1`` are computed exactly from thin blocks of the volume.

    Compared with building the ``(B, 2C, D, H, W)`` volume and convolving it, this moves half the bytes
    and replaces the largest 3D convolution of the network (2C input channels) by 2D ones. Same values
    up to float rounding (in bf16 the two halves are rounded before their sum).

    Args:
        left, right: ``(B, C, H, W)`` features in ``conv``'s dtype (H is the ring).
        levels: disparity levels ``D`` (at least 2).
        conv: the first convolution, ``2C -> O`` channels, with :func:`fusable_first_conv`; a
            :class:`RingConv3d` wraps along H and applies its ReLU post-op when set.

    Returns:
        ``(B, O, D, H, W)`` in ``channels_last_3d`` layout.
    """
    if not fusable_first_conv(conv):
        raise ValueError("concat_volume_conv needs a 3x3x3 convolution with stride 1 and padding 1")
    b, c, h, w = (int(s) for s in left.shape)
    if right.shape != left.shape or conv.in_channels != 2 * c or levels < 2:
        raise ValueError(f"features {tuple(left.shape)} / {tuple(right.shape)} and {levels} levels do not fit a "
                         f"convolution with {conv.in_channels} input channels")
    ring = isinstance(conv, RingConv3d)
    o = conv.out_channels
    weight = conv.weight.to(torch.float32)
    wl, wr = weight[:, :c], weight[:, c:]                       # (O, C, a, i, j): level, row, column taps
    # left: E_k = taps with column offset minus level offset k = j - a; C_m sums E_k for k >= -m
    e = torch.zeros(5, o, c, 3, 3, dtype=weight.dtype, device=weight.device)
    for k in range(-2, 3):
        for j in range(3):
            a = j - k                                           # index of the level tap (offset a - 1)
            if 0 <= a <= 2:
                e[k + 2, :, :, :, j] = wl[:, :, a, :, j]
    cumulative = e.flip(0).cumsum(0)                            # m = -2 .. 2: sum over k >= -m
    # right: 3x5 kernel over column offsets k = j - a in -2 .. 2
    p_kernel = torch.zeros(o, c, 3, 5, dtype=weight.dtype, device=weight.device)
    for a in range(3):
        for j in range(3):
            p_kernel[:, :, :, j - a + 2] += wr[:, :, a, :, j]
    dtype = conv.weight.dtype
    kernels = [cumulative.reshape(5 * o, c, 3, 3).to(dtype), p_kernel.to(dtype)]
    padded = [ring_pad(x, 1, 1) if ring else F.pad(x, (0, 0, 1, 1)) for x in (left, right)]
    c_maps = _onednn_conv(padded[0], kernels[0], None, (1, 1), (0, 1), (1, 1), 1)       # (B, 5O, H, W)
    # P at t = -2 .. W - 1 (t < -2 reads only the mask: 0)
    p_map = _onednn_conv(F.pad(padded[1], (2, 0)), kernels[1], None, (1, 1), (0, 2), (1, 1), 1)  # (B, O, H, W+2)
    bias = torch.zeros(o, dtype=dtype, device=left.device) if conv.bias is None else conv.bias
    # one table of rows (channels last): per batch H x 6 x W left rows (level 0 = outside the mask, bias only;
    # the bias rides on the left rows) then H x (W + 3) right rows (column 0 = t = -3, zero)
    c_rows = torch.cat([bias.view(1, 1, 1, 1, o).expand(b, h, 1, w, o),
                        c_maps.view(b, 5, o, h, w).permute(0, 3, 1, 4, 2) + bias], dim=2)
    p_rows = F.pad(p_map.permute(0, 2, 3, 1), (0, 0, 1, 0))
    table = torch.cat([c_rows.reshape(b, -1, o), p_rows.reshape(b, -1, o)], dim=1).reshape(-1, o)
    index = _gather_index(b, levels, h, w, str(left.device))
    out = F.embedding_bag(index, table, mode="sum").view(b, levels, h, w, o).permute(0, 4, 1, 2, 3)
    # levels 0 and D - 1 and column W - 1: exact, from thin blocks of the volume
    fmt = torch.channels_last_3d
    out[:, :, :1] = conv(concat_cost_volume(left, right, 2, fmt))[:, :, :1]
    out[:, :, -1:] = conv(concat_cost_volume(left, right, 2, fmt, first_level=levels - 2))[:, :, 1:]
    out[..., -1:] = conv(concat_cost_volume(left, right, levels, fmt, columns=(w - 2, w)))[..., 1:]
    if getattr(conv, "relu", False):
        out.relu_()
    return out


@functools.lru_cache(maxsize=8)
def _gather_index(batch: int, levels: int, h: int, w: int, device: str) -> torch.Tensor:
    """``(B * D * H * W, 2)`` rows of the table of :func:`concat_volume_conv` summed into each output voxel."""
    d = np.arange(levels)[:, None, None]
    r = np.arange(h)[None, :, None]
    u = np.arange(w)[None, None, :]
    t = u - d
    left_rows = (r * 6 + np.clip(t, -3, 2) + 3) * w + u
    right_rows = h * 6 * w + r * (w + 3) + np.maximum(t, -3) + 3
    per_batch = h * 6 * w + h * (w + 3)
    rows = np.stack(np.broadcast_arrays(left_rows, right_rows), axis=-1).reshape(1, -1, 2)
    rows = rows + (np.arange(batch) * per_batch).reshape(-1, 1, 1)
    return torch.as_tensor(rows.reshape(-1, 2), device=device)
