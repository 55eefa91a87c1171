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

    def __init__(self, model: torch.nn.Module, flip_average: bool = False):
        """``flip_average``: also match the pair mirrored about its baseline plane and average (2x the time).

        Reversing the rows (the 360° axis, theta -> -theta) mirrors the scene about the plane through the
        baseline; the mirrored pair is rectified the same way and has the mirrored disparity, so the two
        estimates of each pixel differ only by the network's own errors.
        """
        self.model = model.eval()
        self.flip_average = bool(flip_average)

    @classmethod
    def from_file(cls, path: str | Path, device: torch.device, precision: str = "fp32",
                  flip_average: bool = False) -> "NetworkMatcher":
        from ..stereo import load_model, prepare_for_inference

        return cls(prepare_for_inference(load_model(path, device), precision, device), flip_average)

    @property
    def max_disparity(self) -> int:
        return int(self.model.config.max_disparity)

    def match(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float) -> tuple[torch.Tensor, torch.Tensor]:
        param = next(self.model.parameters())
        left_d, right_d = left.to(param.device), right.to(param.device)
        with torch.no_grad():
            disp, conf = self.model(left_d, right_d)
            if self.flip_average:
                d2, c2 = self.model(left_d.flip(-2), right_d.flip(-2))
                disp, conf = 0.5 * (disp + d2.flip(-2)), 0.5 * (conf + c2.flip(-2))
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
