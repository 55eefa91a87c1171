"""Named configurations of the stereo networks, timm-style: ``create_model("mcp-deep360")``, ``create_model("igev-lite")``.

Two families: ``mcp-*`` (PSMNet with circular attention, :class:`~mcpdepth.stereo.model.MCPStereo`) and
``igev-*`` (IGEV-Stereo with circular attention on its 1/4 features, :class:`~mcpdepth.stereo.igev.IGEVStereo`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from .config import StereoConfig
from .igev import IGEVStereo
from .igev_config import IGEVConfig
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

#: IGEV-Stereo names -> IGEVConfig fields (defaults: the official Scene Flow network, 12.6 M parameters)
_IGEV_CONFIGS: dict[str, dict[str, Any]] = {
    # Deep360 cylindrical pairs 1024 x 512: the GEV covers 288 px (the paper's 272, rounded up to a multiple of 32)
    "igev-deep360": dict(max_disparity=288),
    # 3D60 pairs 512 x 256, 256 px
    "igev-3d60": dict(max_disparity=256),
    # < 1.5 M parameters, trainable on a 2-core CPU at 128-256-row pairs (Deep360 at 1/4 scale: disparities <= 68)
    "igev-lite": dict(max_disparity=96, iters=12, train_iters=8, mobilenet_channels=(16, 8, 16, 24, 32, 32, 48),
                      mobilenet_repeats=(1, 1, 2, 2, 1, 1), mobilenet_expansion=4, stem_channels=(16, 16),
                      volume_channels=4, spx_channels=16, context_channels=(32, 32, 48), gru_channels=(48, 32, 32),
                      motion_channels=(32, 48), head_channels=48, attention_span=64),
}

#: native input size (H, W) per base name, used by export and benchmarks as the default
NATIVE_SIZE: dict[str, tuple[int, int]] = {"mcp-deep360": (1024, 512), "mcp-3d60": (512, 256), "mcp-lite": (256, 128),
                                           "igev-deep360": (1024, 512), "igev-3d60": (512, 256), "igev-lite": (256, 128)}

_NOATTN = "-noattn"


def list_models() -> list[str]:
    """All registered names, each with and without attention."""
    names = [*_CONFIGS, *_IGEV_CONFIGS]
    return sorted([*names, *(n + _NOATTN for n in names)])


def _base_name(name: str) -> tuple[str, dict[str, Any]]:
    known = {**_CONFIGS, **_IGEV_CONFIGS}
    if name in known:
        return name, {}
    if name.endswith(_NOATTN) and name[: -len(_NOATTN)] in known:
        return name[: -len(_NOATTN)], {"attention": False}
    raise ValueError(f"unknown stereo model {name!r}; known: {', '.join(list_models())}")


def model_config(name: str, **kwargs: Any) -> StereoConfig | IGEVConfig:
    """The config (:class:`StereoConfig` or :class:`IGEVConfig`) of a registered name, fields overridden by ``kwargs``."""
    base, fields = _base_name(name)
    igev = base in _IGEV_CONFIGS
    cls = IGEVConfig if igev else StereoConfig
    merged = {**(_IGEV_CONFIGS if igev else _CONFIGS)[base], **fields, **kwargs, "name": name}
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(merged) - known)
    if unknown:
        raise TypeError(f"unknown keyword(s) for {name!r}: {', '.join(unknown)}")
    return cls(**merged)


def native_size(name: str) -> tuple[int, int]:
    """The pair-image size (H, W) a registered model is meant for."""
    return NATIVE_SIZE[_base_name(name)[0]]


def build_model(config: StereoConfig | IGEVConfig) -> MCPStereo | IGEVStereo:
    """The network a config describes (its class by ``arch``), randomly initialized."""
    return IGEVStereo(config) if isinstance(config, IGEVConfig) else MCPStereo(config)


def create_model(name: str, **kwargs: Any) -> MCPStereo | IGEVStereo:
    """Build a registered model (randomly initialized), e.g. ``create_model("mcp-lite", max_disparity=32)``.

    Keyword arguments override the config's fields (``attention=False``, ``circular_padding=False``,
    ``attention_wrap=False`` for the reference's linear offsets, ``iters=`` for IGEV, ...).
    """
    return build_model(model_config(name, **kwargs))
