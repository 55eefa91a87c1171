"""Named configurations of the stereo network, timm-style: ``create_model("mcp-deep360")``."""

from __future__ import annotations

import dataclasses
from typing import Any

from .config import StereoConfig
from .model import MCPStereo

#: name -> config fields; every name also exists with the suffix "-noattn" (attention=False)
_CONFIGS: dict[str, dict[str, Any]] = {
    # Deep360 cylindrical pairs: 1024 x 512 (H ring x W), max disparity 272 (paper)
    "mcp-deep360": dict(max_disparity=272),
    # 3D60 pairs: 512 x 256, max disparity 256 (paper)
    "mcp-3d60": dict(max_disparity=256),
    # small enough to train on a 2-core CPU on 256 x 128 pairs (Deep360 at 1/4 scale: disparities <= 68)
    "mcp-lite": dict(max_disparity=80, stem_channels=16, layer_channels=(16, 32, 48, 48), layer_blocks=(1, 2, 1, 1),
                     spp_channels=8, spp_kernels=(32, 16, 8, 4), feature_channels=16, volume_channels=8,
                     attention_span=64),
}

#: native input size (H, W) per base name, used by export and benchmarks as the default
NATIVE_SIZE: dict[str, tuple[int, int]] = {"mcp-deep360": (1024, 512), "mcp-3d60": (512, 256), "mcp-lite": (256, 128)}

_NOATTN = "-noattn"


def list_models() -> list[str]:
    """All registered names, each with and without attention."""
    return sorted([*_CONFIGS, *(n + _NOATTN for n in _CONFIGS)])


def _base_name(name: str) -> tuple[str, dict[str, Any]]:
    if name in _CONFIGS:
        return name, {}
    if name.endswith(_NOATTN) and name[: -len(_NOATTN)] in _CONFIGS:
        return name[: -len(_NOATTN)], {"attention": False}
    raise ValueError(f"unknown stereo model {name!r}; known: {', '.join(list_models())}")


def model_config(name: str, **kwargs: Any) -> StereoConfig:
    """The :class:`StereoConfig` of a registered name, with fields overridden by ``kwargs``."""
    base, fields = _base_name(name)
    merged = {**_CONFIGS[base], **fields, **kwargs, "name": name}
    known = {f.name for f in dataclasses.fields(StereoConfig)}
    unknown = sorted(set(merged) - known)
    if unknown:
        raise TypeError(f"unknown keyword(s) for {name!r}: {', '.join(unknown)}")
    return StereoConfig(**merged)


def native_size(name: str) -> tuple[int, int]:
    """The pair-image size (H, W) a registered model is meant for."""
    return NATIVE_SIZE[_base_name(name)[0]]


def create_model(name: str, **kwargs: Any) -> MCPStereo:
    """Build a registered model (randomly initialized), e.g. ``create_model("mcp-lite", max_disparity=32)``.

    Keyword arguments override :class:`StereoConfig` fields (``attention=False``,
    ``circular_padding=False``, ``attention_wrap=False`` for the reference's linear offsets, ...).
    """
    return MCPStereo(model_config(name, **kwargs))
