"""PSMNet's concatenation cost volume, built with one gather instead of a loop over disparities."""

from __future__ import annotations

import numpy as np
import torch


def concat_cost_volume(left: torch.Tensor, right: torch.Tensor, levels: int,
                       memory_format: torch.memory_format = torch.contiguous_format) -> torch.Tensor:
    """Stack left features with right features shifted by each disparity level.

    Level ``d`` at column ``u`` holds ``left[..., u]`` and ``right[..., u - d]`` (the right image sees a
    point ``d`` columns to the left); where ``u < d`` both halves are 0, as in PSMNet.

    Args:
        left, right: ``(B, C, H, W)`` features (same shape, dtype, device).
        levels: number of disparity levels ``D`` (feature pixels).
        memory_format: layout of the result (``torch.channels_last_3d`` suits oneDNN convolutions).

    Returns:
        ``(B, 2C, D, H, W)`` volume: channels ``[:C]`` left, ``[C:]`` shifted right.
    """
    if left.shape != right.shape:
        raise ValueError(f"left and right features differ in shape: {tuple(left.shape)} vs {tuple(right.shape)}")
    c, h, w = (int(s) for s in left.shape[1:])
    # indices and mask depend on sizes only: host constants, no loop in the graph
    d = np.arange(levels)[:, None]
    u = np.arange(w)[None, :]
    index = torch.as_tensor(np.maximum(u - d, 0).reshape(-1), device=left.device)
    mask = torch.as_tensor((u >= d).reshape(1, levels, 1, w, 1), device=left.device, dtype=left.dtype)
    # built channels-last, (B, D, H, W, 2C), so the concatenation writes each voxel's channels contiguously
    lf = left.permute(0, 2, 3, 1).unsqueeze(1).expand(-1, levels, -1, -1, -1)
    rf = right.permute(0, 2, 3, 1).index_select(2, index).view(-1, h, levels, w, c).transpose(1, 2)
    volume = torch.cat([lf, rf], dim=-1)
    volume.mul_(mask)  # in place: the volume is the largest tensor of the network
    return volume.permute(0, 4, 1, 2, 3).contiguous(memory_format=memory_format)
