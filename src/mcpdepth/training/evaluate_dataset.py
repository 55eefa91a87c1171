"""The paper's evaluation protocol over a dataset split (``mcpdepth evaluate --data KIND --root R --weights W``).

- Disparity (stage 1): every (frame, pair) item; the prediction is taken into the Cassini domain of the
  pair and compared with the Cassini ground truth on the central columns the cylinder covers
  (:func:`mcpdepth.training.stereo.validate_stereo`), metrics averaged over the items.
- Depth (stage 2, with ``fusion_weights``): the stage-1 predictions are aligned and cached
  (:func:`mcpdepth.training.fusion.build_cache`), fused, and prediction and ground truth are resampled
  (nearest) to the reference camera's ERP; :func:`mcpdepth.metrics.depth_metrics` on ``gt <= max_depth``.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch

from ..errors import InputError
from .config import default_config
from .data import make_pair_dataset
from .ddp import DistContext, resolve_device

#: per dataset: (default test split, max disparity for the disparity metrics, max depth m)
PROTOCOL = {"deep360": ("testing", 192, 1000.0), "3d60": ("", 256, 20.0), "sd360": ("test", 256, 20.0),
            "native": ("", 256, 100.0), "prepared": ("", 256, 1000.0)}
#: MCPDepth's test script on Deep360 with a cylindrical model (``test_disparity.sh``): ground truth masked at
#: ``dispMap <= 272`` (MODE's Cassini test: 192) and the fixed column crop 93:419
REFERENCE_CYLINDRICAL_MAX_DISP = 272


def evaluate_dataset(kind: str, root: str | Path, weights: str | Path, split: str | None = None,
                     fusion_weights: str | Path | None = None, device: str = "auto", limit: int = 0,
                     max_disp: float | None = None, projection: str = "cylindrical",
                     cache_dir: str | Path | None = None, protocol: str = "reference") -> dict[str, dict[str, float]]:
    """Evaluate stereo ``weights`` (and optionally ``fusion_weights``) on ``kind``'s ``split``.

    Args:
        kind: deep360 | 3d60 | sd360 | native | prepared.
        root: the dataset root.
        weights: stage-1 safetensors (with its JSON config, :func:`mcpdepth.stereo.save_model`).
        split: default the protocol's test split (Deep360 ``testing``, 360SD-Net ``test``); 3D60 needs a split
            file (none ships with it). ``"all"``: every frame.
        fusion_weights: stage-2 safetensors; when given, depth metrics are computed too.
        limit: evaluate the first ``limit`` items (stereo) / frames (fusion); 0 = all.
        max_disp: ground-truth disparity limit (Cassini pixels); default the protocol's.
        protocol: ``"reference"`` (default): on Deep360 with cylindrical pairs, MCPDepth's own test, with which
            the paper's numbers were made (gt <= 272 px, Cassini columns 93:419); ``"project"``: gt <= 192 px
            and the columns the cylinder covers (92..419). Other datasets have one protocol.
        cache_dir: where the fusion inputs are cached (default a temporary folder).

    Returns:
        ``{"disparity": {...}}`` and, with ``fusion_weights``, ``"depth": {...}`` (metric name -> value).
    """
    if kind not in PROTOCOL:
        raise InputError(f"unknown dataset {kind!r} (known: {', '.join(PROTOCOL)})")
    default_split, default_disp, max_depth = PROTOCOL[kind]
    if kind == "3d60" and split is None:  # no split ships with 3D60: scoring every frame would mix train and test
        raise InputError("3D60 has no default test split: pass --split FILE (VCL3D's splits/3dv19/test.txt or "
                         "MODE's copy, see docs/datasets.md), or --split all to score every frame", str(root))
    split = default_split if split is None else ("" if split == "all" else split)
    dev = resolve_device(device)
    from ..stereo import load_model
    from .stereo import validate_stereo

    cfg = default_config("stereo")
    cfg.data.kind, cfg.data.root, cfg.data.projection, cfg.data.limit = kind, str(root), projection, limit
    if protocol not in ("reference", "project"):
        raise InputError(f"protocol must be 'reference' or 'project', got {protocol!r}")
    columns = "central"
    if kind == "deep360" and projection == "cylindrical" and protocol == "reference":
        default_disp, columns = REFERENCE_CYLINDRICAL_MAX_DISP, "reference"
    model = load_model(weights, dev).eval()
    out = {"disparity": validate_stereo(model, make_pair_dataset(cfg.data, split), dev, projection,
                                        max_disp or default_disp, columns=columns)}
    if fusion_weights is not None:
        out["depth"] = _evaluate_fusion(cfg, split, weights, fusion_weights, dev, max_depth, cache_dir)
    return out


@torch.no_grad()
def _evaluate_fusion(cfg, split: str, weights, fusion_weights, dev: torch.device, max_depth: float,
                     cache_dir) -> dict[str, float]:
    from ..fusion import load_fusion_net
    from .fusion import FusionCache, FusionTask, build_fusion_cache

    cfg.stage = "fusion"
    cfg.model.stereo_weights, cfg.model.max_depth = str(weights), max_depth
    ctx = DistContext(device=dev)
    net = load_fusion_net(fusion_weights, dev).eval()
    with tempfile.TemporaryDirectory(prefix="mcpdepth-eval-") as tmp:
        folder = build_fusion_cache(cfg, split, ctx, Path(cache_dir) if cache_dir else Path(tmp))
        cfg.data.train_split = split
        return FusionTask(cfg, ctx).validate(net, FusionCache(folder), dev)
