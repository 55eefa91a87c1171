"""Export the stereo network to ONNX (standard operators only) and run it with onnxruntime.

The graph has a fixed input size (the cost volume's depth and the regression's tiles are unrolled
for it; for IGEV-Stereo also the ConvGRU updates, ``iters`` of them): inputs ``left``, ``right`` float32 ``(B, 3, H, W)`` RGB in [0, 1]; outputs ``disparity`` and
``confidence`` float32 ``(B, H, W)``. The batch dimension is dynamic.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from ..io.atomic import atomic_path
from ..stereo.model import MCPStereo

DEFAULT_OPSET = 17
INPUT_NAMES = ["left", "right"]
OUTPUT_NAMES = ["disparity", "confidence"]


def export_onnx(model: MCPStereo, path: str | Path, height: int, width: int, opset: int = DEFAULT_OPSET,
                check: bool = True, iters: int | None = None) -> Path:
    """Write ``model`` (eval mode, fp32) as an ONNX graph for ``height x width`` pairs, atomically.

    Uses the TorchScript-based exporter (``dynamo=False``): for this network it gives a compact graph
    of standard ops (Conv, ConvTranspose, Gather, Resize, Softmax, ...). The graph is validated with
    ``onnx.checker`` and must use the default domain only.

    Args:
        model: the stereo model (not modified: a float32 copy on the CPU is exported).
        path: output ``.onnx`` file.
        height, width: input size; multiples of ``model.size_multiple`` (ValueError otherwise).
        opset: ONNX opset (>= 17).
        check: run ``onnx.checker`` and the domain check.
        iters: IGEV-Stereo only: the updates to unroll (default the model's ``config.iters``).

    Returns:
        the written path.
    """
    if opset < 17:
        raise ValueError(f"opset must be >= 17, got {opset}")
    net = copy.deepcopy(model).float().cpu().eval()
    if iters is not None:
        if not hasattr(net.config, "iters"):
            raise ValueError(f"iters applies to iterative (IGEV) models only, not {type(model).__name__}")
        if iters < 0:
            raise ValueError(f"iters must be >= 0, got {iters}")
        net.config.iters = int(iters)  # the copy's config (deepcopy): the model keeps its own
    for p in net.parameters():
        p.data = p.data.contiguous()
    dummy = torch.rand(1, 3, height, width)
    net.check_inputs(dummy, dummy)
    path = Path(path)
    with atomic_path(path) as tmp, torch.no_grad(), warnings.catch_warnings():
        # sizes are baked into the graph on purpose (fixed H, W); the tracer warns about each of them
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(net, (dummy, dummy.clone()), str(tmp), input_names=INPUT_NAMES, output_names=OUTPUT_NAMES,
                          opset_version=opset, dynamo=False, do_constant_folding=True,
                          dynamic_axes={n: {0: "batch"} for n in INPUT_NAMES + OUTPUT_NAMES})
        _tidy(tmp)
        if check:
            check_onnx(tmp)
    return path


def _tidy(path: Path) -> None:
    """Drop the TorchScript exporter's Identity nodes and turn Constant nodes into initializers."""
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    graph = model.graph
    outputs = {o.name for o in graph.output}
    rename: dict[str, str] = {}
    keep = []
    for node in graph.node:
        if node.op_type == "Identity" and node.output[0] not in outputs:
            rename[node.output[0]] = rename.get(node.input[0], node.input[0])
        elif node.op_type == "Constant" and len(node.attribute) == 1 and node.attribute[0].name == "value":
            tensor = numpy_helper.from_array(numpy_helper.to_array(node.attribute[0].t), node.output[0])
            graph.initializer.append(tensor)
        else:
            keep.append(node)
    for node in keep:
        for i, name in enumerate(node.input):
            if name in rename:
                node.input[i] = rename[name]
    del graph.node[:]
    graph.node.extend(keep)
    onnx.save(model, str(path))


def check_onnx(path: str | Path) -> None:
    """``onnx.checker`` plus: every node in the default ONNX domain (no custom operators)."""
    import onnx

    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    custom = sorted({n.domain for n in model.graph.node if n.domain not in ("", "ai.onnx")})
    if custom:
        raise ValueError(f"{path}: graph uses non-standard operator domains {custom}")


class OnnxStereo:
    """Run an exported stereo graph with onnxruntime (CPU unless other providers are given).

    ``OnnxStereo(path)(left, right) -> (disparity, confidence)``: float RGB in [0, 1], ``(B, 3, H, W)``
    or ``(3, H, W)``; returns float32 numpy arrays ``(B, H, W)`` (or ``(H, W)``).
    """

    def __init__(self, path: str | Path, providers: list[str] | None = None, threads: int = 0):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError("ONNX file not found", str(self.path))
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        try:
            self.session = ort.InferenceSession(str(self.path), opts, providers=providers or ["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for bad files
            raise InputError(f"cannot load ONNX model ({str(e).splitlines()[0][:200]})", str(self.path)) from None
        shape = self.session.get_inputs()[0].shape
        self.height, self.width = int(shape[2]), int(shape[3])

    def __call__(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        single = np.ndim(left) == 3
        left = np.asarray(left, dtype=np.float32)[None] if single else np.asarray(left, dtype=np.float32)
        right = np.asarray(right, dtype=np.float32)[None] if single else np.asarray(right, dtype=np.float32)
        if left.shape != right.shape or left.shape[1:] != (3, self.height, self.width):
            raise ValueError(f"{self.path}: expects (B, 3, {self.height}, {self.width}) pairs, got "
                             f"{left.shape} and {right.shape}")
        disparity, confidence = self.session.run(OUTPUT_NAMES, {"left": left, "right": right})
        return (disparity[0], confidence[0]) if single else (disparity, confidence)
