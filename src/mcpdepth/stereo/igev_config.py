"""The IGEV-Stereo network's configuration (:class:`IGEVConfig`), JSON-serializable like :class:`StereoConfig`.

The JSON of a saved model carries ``"arch": "igev"``; :func:`config_from_dict` builds the right class from it
(``"psmnet"`` or no ``arch``: :class:`~mcpdepth.stereo.config.StereoConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .config import JsonConfig

#: input rows (the ring) must be a multiple of this: the encoder and the 3D hourglass reach 1/32 of the input
IGEV_RING_MULTIPLE = 32
#: input columns must be a multiple of this; they are zero-padded on the right to a multiple of 32 inside
IGEV_WIDTH_MULTIPLE = 16
#: ``max_disparity`` must be a multiple of this: the GEV has ``max_disparity / 4`` levels, halved three times
IGEV_DISPARITY_MULTIPLE = 32


@dataclass
class IGEVConfig(JsonConfig):
    """Hyper-parameters of :class:`~mcpdepth.stereo.igev.IGEVStereo` (Xu et al., CVPR 2023).

    Defaults are the official Scene Flow model (``igev_stereo.py`` / ``train_stereo.py`` of gangweiX/IGEV:
    ``max_disp 192, hidden_dims 128 x 3, corr_levels 2, corr_radius 4, n_downsample 2, n_gru_layers 3,
    train_iters 22, valid_iters 32``), the encoder being a randomly initialized MobileNetV2 of the same
    layout as the official's timm ``mobilenetv2_100``, plus the project's circular additions.

    Attributes:
        arch: always ``"igev"`` (tells :func:`mcpdepth.stereo.weights.load_model` which network to build).
        name: registry name the config came from (informational).
        max_disparity: range of the geometry encoding volume (GEV), input pixels; a multiple of 32. The
            iterative updates may go beyond it (the all-pairs correlation covers the whole row).
        iters: ConvGRU updates at inference (``forward(..., iters=None)`` uses it; the official's
            ``valid_iters``); also what an ONNX export unrolls.
        train_iters: updates in train mode (the official's ``train_iters``).
        attention: the circular attention block on the 1/4-scale features (before the matching descriptor).
        attention_wrap, attention_heads, attention_span, attention_chunk: as in
            :class:`~mcpdepth.stereo.config.StereoConfig`; the 1/4 features' channels
            (``2 * mobilenet_channels[2] + stem_channels[1]``) must be divisible by ``2 * heads``.
        circular_padding: wrap every 2D/3D (transposed) convolution, pooling, unfolding and up-sampling along H.
        mobilenet_channels: the encoder's stem and its six inverted-residual stages (timm mobilenetv2_100:
            32, 16, 24, 32, 64, 96, 160); stages 1..6 have strides 1, 2, 2, 2, 1, 2.
        mobilenet_repeats: blocks per stage (1, 2, 3, 4, 3, 3).
        mobilenet_expansion: expansion ratio of the inverted residuals (6).
        stem_channels: channels of ``stem_2`` (1/2) and ``stem_4`` (1/4) (32, 48).
        volume_channels: groups of the group-wise correlation = channels of the GEV (8).
        spx_channels: channels of ``spx_4`` (24).
        context_channels: the context network's stem/layer1, layer2 and layer3..5 channels (64, 96, 128).
        gru_channels: hidden (= context) channels of the ConvGRUs at 1/4, 1/8 and 1/16 (128, 128, 128).
        motion_channels: the motion encoder's inner and output channels (64, 128).
        head_channels: hidden channels of the disparity head (256).
        corr_levels: levels of the combined-volume pyramid (2), each pooled 2x along disparity.
        corr_radius: lookup radius in samples per level (4: 9 samples).
        trained_pair_height, input_shift, origin: as in :class:`~mcpdepth.stereo.config.StereoConfig`.
    """

    arch: str = "igev"
    name: str = "custom"
    max_disparity: int = 192
    iters: int = 32
    train_iters: int = 22
    attention: bool = True
    attention_wrap: bool = True
    attention_heads: int = 8
    attention_span: int = 256
    attention_chunk: int = 16
    circular_padding: bool = True
    mobilenet_channels: tuple[int, ...] = (32, 16, 24, 32, 64, 96, 160)
    mobilenet_repeats: tuple[int, ...] = (1, 2, 3, 4, 3, 3)
    mobilenet_expansion: int = 6
    stem_channels: tuple[int, int] = (32, 48)
    volume_channels: int = 8
    spx_channels: int = 24
    context_channels: tuple[int, int, int] = (64, 96, 128)
    gru_channels: tuple[int, int, int] = (128, 128, 128)
    motion_channels: tuple[int, int] = (64, 128)
    head_channels: int = 256
    corr_levels: int = 2
    corr_radius: int = 4
    trained_pair_height: int | None = None
    input_shift: int = 0
    origin: str = ""

    def __post_init__(self) -> None:
        for f in ("mobilenet_channels", "mobilenet_repeats", "stem_channels", "context_channels", "gru_channels",
                  "motion_channels"):
            setattr(self, f, tuple(int(c) for c in getattr(self, f)))
        if self.arch != "igev":
            raise ValueError(f"IGEVConfig.arch must be 'igev', got {self.arch!r}")
        lengths = {"mobilenet_channels": 7, "mobilenet_repeats": 6, "stem_channels": 2, "context_channels": 3,
                   "gru_channels": 3, "motion_channels": 2}
        for f, n in lengths.items():
            if len(getattr(self, f)) != n:
                raise ValueError(f"{f} needs {n} entries, got {len(getattr(self, f))}")
        positive = [*self.mobilenet_channels, *self.mobilenet_repeats, *self.stem_channels, *self.context_channels,
                    *self.gru_channels, *self.motion_channels, self.mobilenet_expansion, self.volume_channels,
                    self.spx_channels, self.head_channels, self.corr_levels]
        if min(positive) < 1 or self.motion_channels[1] < 2:
            raise ValueError("channel counts, repeats, expansion and corr_levels must be >= 1 (motion output >= 2)")
        if self.max_disparity <= 0 or self.max_disparity % IGEV_DISPARITY_MULTIPLE:
            raise ValueError(f"max_disparity must be a positive multiple of {IGEV_DISPARITY_MULTIPLE}, "
                             f"got {self.max_disparity}")
        if self.iters < 0 or self.train_iters < 1:
            raise ValueError(f"iters must be >= 0 and train_iters >= 1, got {self.iters} and {self.train_iters}")
        if self.corr_radius < 0:
            raise ValueError(f"corr_radius must be >= 0, got {self.corr_radius}")
        c4 = self.context4_channels
        if self.attention and c4 % (2 * self.attention_heads):
            raise ValueError(f"the 1/4 features' channels ({c4} = 2 x mobilenet_channels[2] + stem_channels[1]) "
                             f"must be divisible by 2 * attention_heads ({2 * self.attention_heads})")
        if self.trained_pair_height is not None and (int(self.trained_pair_height) < IGEV_RING_MULTIPLE
                                                     or int(self.trained_pair_height) % IGEV_RING_MULTIPLE):
            raise ValueError(f"trained_pair_height must be a positive multiple of {IGEV_RING_MULTIPLE}, "
                             f"got {self.trained_pair_height}")
        if not 0 <= int(self.input_shift) < 64:
            raise ValueError(f"input_shift must be in 0..63 columns, got {self.input_shift}")
        if self.attention_span < 1 or self.attention_chunk < 0:
            raise ValueError("attention_span must be >= 1, attention_chunk >= 0")

    @property
    def feature_channels(self) -> tuple[int, int, int, int]:
        """Channels of the encoder's outputs at 1/4, 1/8, 1/16, 1/32 (official: 48, 64, 192, 160)."""
        s = self.mobilenet_channels[1:]
        return 2 * s[1], 2 * s[2], 2 * s[4], s[5]

    @property
    def context4_channels(self) -> int:
        """Channels of the 1/4 features after the ``stem_4`` concatenation (official: 96): attention, matching."""
        return self.feature_channels[0] + self.stem_channels[1]


def config_from_dict(d: dict[str, Any]):
    """:class:`IGEVConfig` when ``d["arch"] == "igev"``, else :class:`~mcpdepth.stereo.config.StereoConfig`
    (``"arch": "psmnet"`` or none); ValueError for another ``arch``, TypeError for unknown fields."""
    from .config import StereoConfig

    arch = d.get("arch", "psmnet")
    if arch == "igev":
        return IGEVConfig.from_dict(d)
    if arch == "psmnet":
        return StereoConfig.from_dict({k: v for k, v in d.items() if k != "arch"})
    raise ValueError(f"unknown stereo arch {arch!r} (known: psmnet, igev)")
