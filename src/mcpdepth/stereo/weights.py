"""Stereo weights: safetensors + JSON config (the project's format) and the public legacy checkpoints.

Legacy files (PSMNet's SceneFlow ``pretrained_sceneflow.tar``, the reference MCPDepth checkpoints) are
``torch.save`` dicts with a ``state_dict`` whose keys carry DataParallel's ``module.`` prefix. They are
read with ``torch.load(weights_only=True)`` (no unpickling of code) and mapped by name:

    module.feature_extraction.*              -> feature_extraction.*   (same layout)
    module.attention.*                        -> attention.*            (reference only)
      .height_block.kqv_conv.weight (2C, C, 1) -> (2C, C, 1, 1)        (Conv1d -> Conv2d)
      .height_block.distance_matrix            -> dropped (recomputed for any ring length)
    module.dres0..4.*, module.classif1..3.*   -> volume.dres0..4.*, volume.classif1..3.*
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ..errors import InputError
from ..io.atomic import atomic_path, write_text_atomic
from ..io.weights import check_weights_file
from .config import StereoConfig
from .igev_config import IGEVConfig, config_from_dict
from .model import MCPStereo

_VOLUME_PREFIXES = ("dres", "classif")
_SKIP = ("attention.height_block.distance_matrix",)


def _paths(path: str | Path) -> tuple[Path, Path]:
    """``x.safetensors`` / ``x.json`` / ``x`` -> (weights path, config path)."""
    path = Path(path)
    stem = path.with_suffix("") if path.suffix in (".safetensors", ".json") else path
    return stem.with_suffix(".safetensors"), stem.with_suffix(".json")


def save_model(model: MCPStereo, path: str | Path) -> tuple[Path, Path]:
    """Write ``<stem>.safetensors`` (float tensors as stored) and ``<stem>.json`` (the config), atomically.

    The config is also stored in the safetensors metadata, so the weights file alone is enough.
    """
    weights, config = _paths(path)
    text = model.config.to_json()
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(weights) as tmp:
        save_file(state, str(tmp), metadata={"format": "pt", "mcpdepth_stereo_config": text})
    write_text_atomic(config, text + "\n")
    return weights, config


def _read_config(weights: Path, config: Path) -> StereoConfig | IGEVConfig:
    try:
        if config.is_file():
            data = json.loads(config.read_text())
            source = config
        else:
            from safetensors import safe_open

            with safe_open(str(weights), framework="pt") as f:
                meta = f.metadata() or {}
            if "mcpdepth_stereo_config" not in meta:
                raise InputError("no config JSON beside the weights and none in their metadata", str(weights))
            data, source = json.loads(meta["mcpdepth_stereo_config"]), weights
    except (OSError, json.JSONDecodeError, SafetensorError) as e:
        raise InputError(f"cannot read the stereo config ({e})", str(config)) from None
    try:
        return config_from_dict(data)  # "arch": "igev" -> IGEVConfig, else StereoConfig
    except (TypeError, ValueError) as e:
        raise InputError(f"invalid stereo config ({e})", str(source)) from None


def load_model(path: str | Path, device: str | torch.device = "cpu") -> MCPStereo:
    """Rebuild a model saved by :func:`save_model` (``path`` = the .safetensors, the .json or their stem).

    The config's ``arch`` says which network: ``"igev"`` an :class:`~mcpdepth.stereo.igev.IGEVStereo`, else
    (``"psmnet"`` or none, every file written before IGEV existed) an :class:`MCPStereo`.

    Returns the model in eval mode on ``device``; InputError (naming the file) when files are missing,
    unreadable, not safetensors, or do not match the config.
    """
    weights = check_weights_file(_paths(path)[0] if Path(path).suffix in (".json", "") else path)
    _, config = _paths(weights)
    from .registry import build_model

    model = build_model(_read_config(weights, config))
    try:
        state = load_file(str(weights), device=str(device))
    except (OSError, SafetensorError) as e:
        raise InputError(f"cannot read safetensors ({e})", str(weights)) from None
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        raise InputError(f"weights do not match the config: {' '.join(s.strip() for s in first[:3])}",
                         str(weights)) from None
    return model.to(device).eval()


def map_reference_state_dict(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename a PSMNet / reference-MCPDepth state dict to this package's names (see module docstring)."""
    out: dict[str, torch.Tensor] = {}
    for key, value in state.items():
        name = key[len("module."):] if key.startswith("module.") else key
        if name in _SKIP:
            continue
        if name.startswith(_VOLUME_PREFIXES):
            name = "volume." + name
        if name == "attention.height_block.kqv_conv.weight" and value.dim() == 3:
            value = value.unsqueeze(-1)
        out[name] = value
    return out


#: :attr:`~mcpdepth.stereo.config.StereoConfig.input_shift` that reproduces MCPDepth's Deep360 loader for its
#: checkpoints (its images are cropped to ``(3, 0, 516, 1024)``; the disparity is not)
REFERENCE_INPUT_SHIFT = 3


def read_checkpoint_state(path: str | Path) -> Mapping[str, torch.Tensor]:
    """The tensors of a legacy ``torch.save`` checkpoint (its ``state_dict``, or the dict itself).

    Read with ``torch.load(weights_only=True)``: no code is unpickled. InputError naming ``path`` when the file
    is missing, unreadable, pickles anything but tensors and plain containers, or holds no dict of tensors.
    """
    path = Path(path)
    try:
        ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise InputError("checkpoint not found", str(path)) from None
    except Exception as e:  # pickle errors, refused globals, truncated files
        raise InputError(f"cannot read checkpoint ({type(e).__name__}: {str(e).splitlines()[0][:200]})",
                         str(path)) from None
    state = ckpt.get("state_dict", ckpt) if isinstance(ckpt, dict) else None
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError("not a state dict (expected a dict of tensors, or a dict with 'state_dict')", str(path))
    return state


def load_reference_checkpoint(model: MCPStereo, path: str | Path | Mapping[str, torch.Tensor],
                              parts: tuple[str, ...] | None = None, source: str | None = None) -> list[str]:
    """Load a legacy ``.tar``/``.pth`` checkpoint (PSMNet or reference MCPDepth) into ``model``, in place.

    For an :class:`~mcpdepth.stereo.igev.IGEVStereo` ``model`` this reads the official IGEV-Stereo layout instead
    (:func:`mcpdepth.stereo.igev_weights.load_official_igev_checkpoint`; ``parts`` is ignored).

    Args:
        model: a model whose config matches the checkpoint's network (channels, blocks, attention).
        path: the checkpoint, read with ``torch.load(weights_only=True)``; or its state dict, already read
            (:func:`read_checkpoint_state`).
        parts: which parts to load: any of ``"features"``, ``"attention"``, ``"volume"``. Default: every
            part the checkpoint has (PSMNet has no attention). Pass ``("volume",)`` for the paper's start
            from PSMNet's SceneFlow 3D network.
        source: the file errors name (default: ``path``, or "state dict").

    The reference's checkpoints expect their loader's 3-px column shift: build ``model`` with
    ``input_shift=REFERENCE_INPUT_SHIFT`` to check their published numbers (docs/datasets.md).

    Returns:
        the model keys that were loaded. Missing BN ``num_batches_tracked`` counters (old PyTorch) are
        fine; any other missing key of a requested part, or a shape mismatch, raises InputError.
    """
    from .igev import IGEVStereo

    if isinstance(model, IGEVStereo):  # the official IGEV-Stereo layout
        from .igev_weights import load_official_igev_checkpoint

        return load_official_igev_checkpoint(model, path).loaded
    state = path if isinstance(path, Mapping) else read_checkpoint_state(path)
    where = source or ("state dict" if isinstance(path, Mapping) else str(path))
    mapped = map_reference_state_dict(state)
    prefixes = {"features": "feature_extraction.", "attention": "attention.", "volume": "volume."}
    present = tuple(p for p, pre in prefixes.items() if any(k.startswith(pre) for k in mapped))
    parts = present if parts is None else parts
    unknown = set(parts) - set(prefixes)
    if unknown:
        raise ValueError(f"unknown parts {sorted(unknown)}; choose from {sorted(prefixes)}")
    own = model.state_dict()
    wanted = tuple(prefixes[p] for p in parts)
    loaded: dict[str, torch.Tensor] = {}
    for key, target in own.items():
        if not key.startswith(wanted):
            continue
        if key not in mapped:
            if key.endswith("num_batches_tracked"):
                continue
            raise InputError(f"checkpoint lacks {key} (does the config match the checkpoint's network?)", where)
        if mapped[key].shape != target.shape:
            raise InputError(f"{key} has shape {tuple(mapped[key].shape)}, the model expects {tuple(target.shape)}",
                             where)
        loaded[key] = mapped[key]
    if not loaded:
        raise InputError(f"no weights for parts {parts} in this checkpoint", where)
    with torch.no_grad():
        for key, value in loaded.items():
            own[key].copy_(value)
    return sorted(loaded)
