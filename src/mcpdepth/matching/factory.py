"""Choose a stage-1 backend by name: ``sgbm`` (no weights), ``net`` (the stereo network), ``onnx`` (its export).

The network backends live in other packages (:mod:`mcpdepth.stereo`, :mod:`mcpdepth.export`); they are
imported only when asked for, so the classical path works without them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import torch

from ..errors import InputError
from .base import Matcher
from .sgbm import SGBMMatcher

if TYPE_CHECKING:
    from ..rig import Rig

#: where the package ships weights (``pyproject.toml`` package data)
WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"


def shipped_weights(kind: str = "stereo") -> Path | None:
    """The first shipped ``*.safetensors`` whose name contains ``kind`` (sorted), or None."""
    if not WEIGHTS_DIR.is_dir():
        return None
    found = sorted(p for p in WEIGHTS_DIR.glob("*.safetensors") if kind in p.name)
    return found[0] if found else None


def create_matcher(name: str, weights: str | Path | None = None, device: str = "cpu",
                   precision: str = "fp32", flip_average: bool = False,
                   match_height: int | str | None = None, scale_range: bool = True) -> Matcher:
    """A :class:`Matcher` for ``name`` in ``sgbm | net | onnx``; raises InputError when its weights are missing.

    ``precision`` (``net``): ``auto`` (:func:`mcpdepth.cpu.resolve_precision`), ``fp32`` or ``bf16``.
    ``flip_average``, ``match_height`` and ``scale_range`` (``net`` only): see :class:`~mcpdepth.matching.network.NetworkMatcher`;
    ``match_height="trained"`` is the pair height the weights were trained at (None when not recorded), ``"auto"``
    the pairs as given up to ``network.AUTO_SCALE`` times that height (``NetworkMatcher.from_file``).
    """
    if name == "sgbm":
        return SGBMMatcher()
    if name in ("net", "onnx"):
        from .network import NetworkMatcher, OnnxMatcher

        path = Path(weights) if weights is not None else (shipped_weights("stereo") if name == "net" else None)
        if path is None:
            raise InputError(f"--matcher {name} needs --weights (no shipped weights found in {WEIGHTS_DIR})")
        if not path.is_file():
            raise InputError("weights file not found", str(path))
        if name == "net":
            from ..cpu import resolve_precision

            return NetworkMatcher.from_file(path, torch.device(device), resolve_precision(precision, device),
                                            flip_average, match_height, scale_range)
        return OnnxMatcher(path)
    raise InputError(f"unknown matcher {name!r} (sgbm, net, onnx)")


def load_fusion_model(weights: str | Path | None, device: str = "cpu", rig: Rig | None = None) -> torch.nn.Module:
    """The learned fusion network from ``weights``, or the shipped one that fits ``rig``, in eval mode on ``device``.

    A reference ``ModeFusionNet`` comes prepared for inference once here (BatchNorm folded, channels-last:
    :func:`mcpdepth.fusion.mode.for_inference`), as the stereo network is in ``NetworkMatcher.from_file``.
    """
    from ..weights import shipped_fusion_weights

    if weights is not None:
        path = Path(weights)
    elif rig is not None:
        path = shipped_fusion_weights(len(rig.cameras), len(rig.pairs()))
        if path is None:
            raise InputError(f"no shipped fusion network fits a rig of {len(rig.cameras)} cameras and "
                             f"{len(rig.pairs())} pairs; give --fusion-weights or use --fusion classical",
                             str(rig.path) if getattr(rig, "path", None) else None)
    else:
        path = shipped_weights("fusion")
    if path is None:
        raise InputError(f"--fusion net needs --fusion-weights (no shipped fusion weights in {WEIGHTS_DIR})")
    if not path.is_file():
        raise InputError("fusion weights file not found", str(path))
    from ..fusion import load_fusion_net
    from ..fusion.mode import ModeFusionNet, for_inference

    net = load_fusion_net(path, device).eval()
    return for_inference(net) if isinstance(net, ModeFusionNet) else net
