"""Stage 1 by the stereo network (:mod:`mcpdepth.stereo`) or its ONNX export, behind the :class:`Matcher` protocol."""

from __future__ import annotations

from pathlib import Path

import torch

from ..errors import InputError


class NetworkMatcher:
    """The MCPDepth stereo network: ``(B, 3, H, W)`` RGB in [0, 1] -> disparity, confidence ``(B, H, W)``.

    H and W must be multiples of the network's stride (16); its disparity range is fixed by its config,
    so ``max_disparity`` only documents what the caller wants.
    """

    name = "net"
    #: a disparity for every pixel (see ``pipeline.FUSION_DEFAULTS``)
    dense = True

    def __init__(self, model: torch.nn.Module):
        self.model = model.eval()

    @classmethod
    def from_file(cls, path: str | Path, device: torch.device, precision: str = "fp32") -> "NetworkMatcher":
        from ..stereo import load_model, prepare_for_inference

        return cls(prepare_for_inference(load_model(path, device), precision, device))

    @property
    def max_disparity(self) -> int:
        return int(self.model.config.max_disparity)

    def match(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float) -> tuple[torch.Tensor, torch.Tensor]:
        param = next(self.model.parameters())
        with torch.no_grad():
            disp, conf = self.model(left.to(param.device), right.to(param.device))
        return disp.float().to(left.device), conf.float().clamp(0, 1).to(left.device)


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
