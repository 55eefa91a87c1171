"""Put a stereo model in its fastest inference form for a device and precision."""

from __future__ import annotations

import torch
from torch import nn

from .model import MCPStereo
from .ring import RingConv2d, RingConv3d

PRECISIONS = ("fp32", "bf16", "bf16-3d")


def prepare_for_inference(model: MCPStereo, precision: str = "fp32", device: str | torch.device | None = None,
                          channels_last: bool = True, fuse: bool = True) -> MCPStereo:
    """Eval mode, BN folded into the convolutions, device, precision and memory layout, in place.

    The returned model (the same object) is for inference only: with ``fuse`` its state dict no longer
    matches the config (save the model before preparing it).

    ``bf16`` stores the weights of the 3D network and of the feature CNN after its stem in bfloat16
    (oneDNN runs them on AMX/AVX512-BF16 where the CPU has them: ~97% of the FLOPs); accumulation-
    sensitive parts stay fp32: the stem (raw pixels), the residual sums between feature blocks (rounding
    them to bf16 is what made all-bf16 features drift), the attention (its softmax sharpens errors) and
    the soft-argmin regression; outputs stay float32. Measured with the shipped mcp-lite weights on
    rendered pairs: mean |disparity - fp32| 0.022 px (``bf16-3d``: 0.016 px). ``bf16-3d`` is the previous
    mode: only the 3D network in bf16. Inputs stay float32. ``channels_last`` stores 3D weights
    channels-last-3d and 2D weights channels-last, and the cost volume is then built channels-last.

    An :class:`~mcpdepth.stereo.igev.IGEVStereo` is put in eval mode on ``device`` with unfused BatchNorm
    (channels-last weights when ``channels_last``); ``bf16`` (and ``bf16-3d``) run its convolutions in bf16
    and everything else in fp32 (:func:`bf16_convolutions`, but :data:`IGEV_FP32_CONVOLUTIONS`).

    Args:
        model: a model from ``create_model`` / ``load_model``.
        precision: ``"fp32"``, ``"bf16"`` or ``"bf16-3d"``.
        device: target device (default: where the model is).
        channels_last: use channels-last layouts.
        fuse: fold BatchNorm into the preceding convolutions (:func:`fuse_batchnorm`).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    from .igev import IGEVStereo

    if isinstance(model, IGEVStereo):  # no BN folding for IGEV: its state dict still matches its config
        model.eval()
        if device is not None:
            model.to(device)
        if precision in ("bf16", "bf16-3d"):
            bf16_convolutions(model, IGEV_FP32_CONVOLUTIONS)
        if channels_last:  # oneDNN's channels-last kernels: ~20 % less time (igev-lite, 512 x 256, one thread)
            _channels_last_weights(model)
        return model
    model.eval()
    if fuse:
        fuse_batchnorm(model)
        fuse_relu(model)
    if device is not None:
        model.to(device)
    if precision in ("bf16", "bf16-3d"):
        model.volume.to(torch.bfloat16)
    if precision == "bf16":
        for name, child in model.feature_extraction.named_children():
            if name != "firstconv":  # the stem sees raw pixels at half resolution: fp32, ~2% of the FLOPs
                child.to(torch.bfloat16)
    if channels_last:
        _channels_last_weights(model)
    return model


#: IGEV's convolutions that stay fp32 under ``bf16``: those that see raw pixels (the encoder's, the stem's and
#: the context network's first), the one that reads the disparity itself (bf16 keeps 8 bits: 0.25 px at 64
#: px), the update's last (its delta is added to the disparity), the matching descriptors (correlated into
#: the lookups) and the heads whose outputs go through a softmax (the GEV's classifier, the up-sampling
#: weights); the attention stays fp32 as in PSMNet's bf16 mode. Together a few percent of the FLOPs.
IGEV_FP32_CONVOLUTIONS = ("feature.conv_stem", "stem_2.0", "cnet.conv1", "attention", "desc", "classifier",
                          "update_block.encoder.convd1", "update_block.disp_head.conv2", "spx", "spx_2",
                          "spx_4", "spx_2_gru", "spx_gru")


def _to_weight_dtype(module: nn.Module, args: tuple) -> tuple:
    return (args[0].to(module.weight.dtype),) + tuple(args[1:])


def _to_float32(module: nn.Module, args: tuple, out: torch.Tensor) -> torch.Tensor:
    return out.float()


def bf16_convolutions(model: nn.Module, keep: tuple[str, ...] = ()) -> nn.Module:
    """Store every convolution's weights in bf16 and run it on a bf16 copy of its input, returning float32.

    Convolutions are almost all of an iterative matcher's FLOPs, while its state must not be rounded: the
    norms, residual sums, GRU gates and hidden states, softmaxes, lookups and the disparity stay fp32
    (rounding the GRU's hidden state to 8 bits at each of its updates is what a whole-module bf16 would do).
    Convolutions under a name in ``keep`` (a module path or a prefix of one, dot-separated) stay fp32.
    In place, inference only (forward hooks; the state dict's dtypes change).
    """
    convs = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d)
    for name, m in model.named_modules():
        if not isinstance(m, convs) or any(name == k or name.startswith(k + ".") for k in keep):
            continue
        m.to(torch.bfloat16)
        m.register_forward_pre_hook(_to_weight_dtype)
        m.register_forward_hook(_to_float32)
    return model


def _channels_last_weights(model: nn.Module) -> None:
    """3D (transposed) convolution weights channels-last-3d, 2D ones (but 1x1) channels-last, in place."""
    for m in model.modules():
        if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d)):
            m.weight.data = m.weight.data.contiguous(memory_format=torch.channels_last_3d)
        elif isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)) and m.weight.shape[-1] > 1:
            m.weight.data = m.weight.data.contiguous(memory_format=torch.channels_last)


def fuse_batchnorm(model: nn.Module) -> nn.Module:
    """Fold every eval-mode BatchNorm that directly follows a convolution in an ``nn.Sequential`` into it.

    ``BN(conv(x)) = conv'(x)`` with per-output-channel scaled weights and a bias; the BN is replaced by
    ``nn.Identity`` (one pass less over each volume). Inference only: the state dict changes.
    """
    convs = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose3d)
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        for i in range(len(seq) - 1):
            conv, bn = seq[i], seq[i + 1]
            if not (isinstance(conv, convs) and isinstance(bn, nn.modules.batchnorm._BatchNorm)):
                continue
            with torch.no_grad():
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                shift = bn.bias - bn.running_mean * scale
                # weight layout: (out, in, ...) for convolutions, (in, out, ...) for transposed ones
                axis = 1 if isinstance(conv, nn.ConvTranspose3d) else 0
                shape = [1] * conv.weight.dim()
                shape[axis] = -1
                conv.weight.mul_(scale.view(shape).to(conv.weight.dtype))
                bias = shift if conv.bias is None else conv.bias * scale + shift
                conv.bias = nn.Parameter(bias.to(conv.weight.dtype))
            seq[i + 1] = nn.Identity()
    return model


def fuse_relu(model: nn.Module) -> nn.Module:
    """Let every :class:`RingConv2d`/:class:`RingConv3d` directly followed by a ReLU apply it (a oneDNN post-op).

    Matches ``[conv, ReLU]`` and ``[[conv, Identity], ReLU]`` (a conv-BN after :func:`fuse_batchnorm`)
    inside ``nn.Sequential``; the ReLU is replaced by ``nn.Identity``. Inference only.
    """
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        for i in range(len(seq) - 1):
            if not isinstance(seq[i + 1], nn.ReLU):
                continue
            conv = seq[i]
            if isinstance(conv, nn.Sequential) and len(conv) == 2 and isinstance(conv[1], nn.Identity):
                conv = conv[0]
            if isinstance(conv, (RingConv2d, RingConv3d)):
                conv.relu = True
                seq[i + 1] = nn.Identity()
    return model
