"""Put a stereo model in its fastest inference form for a device and precision."""

from __future__ import annotations

import torch
from torch import nn

from .model import MCPStereo

PRECISIONS = ("fp32", "bf16")


def prepare_for_inference(model: MCPStereo, precision: str = "fp32", device: str | torch.device | None = None,
                          channels_last: bool = True) -> MCPStereo:
    """Eval mode, device, precision and memory layout, in place (returns the model).

    ``bf16`` stores every weight in bfloat16 (oneDNN runs the convolutions on AMX/AVX512-BF16 where the
    CPU has them); the soft-argmin regression still runs in fp32 and outputs stay float32. Inputs may
    stay float32: the model casts them. ``channels_last`` stores 3D weights channels-last-3d and 2D
    weights channels-last, and the cost volume is then built channels-last as well.

    Args:
        model: a model from ``create_model`` / ``load_model``.
        precision: ``"fp32"`` or ``"bf16"``.
        device: target device (default: where the model is).
        channels_last: use channels-last layouts.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    model.eval()
    if device is not None:
        model.to(device)
    if precision == "bf16":
        model.to(torch.bfloat16)
    if channels_last:
        for m in model.modules():
            if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d)):
                m.weight.data = m.weight.data.contiguous(memory_format=torch.channels_last_3d)
            elif isinstance(m, nn.Conv2d) and m.weight.shape[-1] > 1:
                m.weight.data = m.weight.data.contiguous(memory_format=torch.channels_last)
    return model
