"""The stereo network's configuration: a JSON-serializable dataclass kept on the model as ``model.config``."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

#: total stride of the network along H and W (feature extractor 4 x hourglass 4); input sizes must be multiples
SIZE_MULTIPLE = 16
#: stride of the feature maps (the cost volume's resolution) relative to the input
FEATURE_STRIDE = 4


class JsonConfig:
    """JSON round trip and the ring test shared by the stereo families' config dataclasses."""

    @property
    def circular(self) -> bool:
        """True when the whole network commutes with rolls along the ring (attention and padding wrap)."""
        return self.circular_padding and (self.attention_wrap or not self.attention)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]):
        """Build from a dict; unknown keys raise ``TypeError`` naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise TypeError(f"unknown {cls.__name__} fields: {', '.join(unknown)}")
        return cls(**d)


@dataclass
class StereoConfig(JsonConfig):
    """Hyper-parameters of :class:`~mcpdepth.stereo.model.MCPStereo`.

    Sizes are in input pixels unless named otherwise. Defaults reproduce the reference MCPDepth network
    (PSMNet feature extractor, 32-channel features, one circular-attention block, three hourglasses),
    with the project's circular additions switched on.

    Attributes:
        name: registry name the config came from (informational).
        max_disparity: number of disparity hypotheses ``0 .. max_disparity - 1`` (input pixels);
            a multiple of 16 (the cost volume has ``max_disparity / 4`` levels, halved twice).
        attention: use the circular attention block between features and cost volume.
        attention_wrap: relative offsets taken modulo the ring (True) or linear like the reference (False).
        attention_heads: heads of the attention; ``feature_channels`` must be divisible by ``2 * heads``.
        attention_span: relative-position tables hold offsets ``-(span-1) .. span-1`` (feature rows);
            larger offsets are clamped to the table's ends. The reference uses 256.
        circular_padding: wrap the padding of every 2D/3D convolution and the up-sampling along H.
        stem_channels: channels of PSMNet's ``firstconv`` (32).
        layer_channels: channels of PSMNet's ``layer1..layer4`` (32, 64, 128, 128).
        layer_blocks: residual blocks per layer (3, 16, 3, 3).
        spp_channels: channels of each spatial-pyramid branch (32).
        spp_kernels: pooling windows of the four branches, feature pixels (64, 32, 16, 8), clipped to the map.
        feature_channels: channels of the matching features (32).
        volume_channels: channels of the 3D network (32; the hourglasses use twice that inside).
        num_hourglasses: stacked hourglasses (3); train mode returns one disparity per hourglass.
        regression_tile_rows: output rows per tile of the full-resolution softmax regression (memory bound;
            32 keeps a Deep360 band, 272 x 512 x 32 floats, near the L2 cache: 0.59 -> 0.38 CPU-s vs 64).
        attention_chunk: columns per chunk of the attention in eval mode (memory bound; 0 = all at once).
        trained_pair_height: ring rows of the pairs the weights were trained on (None: not recorded).
            ``predict --matcher net`` matches at this size by default: the disparity range and receptive
            field are tied to it.
        input_shift: columns both input images are moved toward column 0 before matching, black entering on
            the right. MCPDepth's Deep360 loader crops its images with the box ``(3, 0, 516, 1024)`` and
            leaves the disparity as it is, so its checkpoints learned disparity 3 px off their input: 3
            (:data:`mcpdepth.stereo.weights.REFERENCE_INPUT_SHIFT`) reproduces that for them; 0 otherwise.
        origin: where the weights came from (informational, shown by ``predict``), e.g. a reference
            checkpoint imported by ``mcpdepth weights import``; empty for the project's own.
    """

    name: str = "custom"
    max_disparity: int = 192
    attention: bool = True
    attention_wrap: bool = True
    attention_heads: int = 8
    attention_span: int = 256
    circular_padding: bool = True
    stem_channels: int = 32
    layer_channels: tuple[int, int, int, int] = (32, 64, 128, 128)
    layer_blocks: tuple[int, int, int, int] = (3, 16, 3, 3)
    spp_channels: int = 32
    spp_kernels: tuple[int, int, int, int] = (64, 32, 16, 8)
    feature_channels: int = 32
    volume_channels: int = 32
    num_hourglasses: int = 3
    regression_tile_rows: int = 32
    attention_chunk: int = 16
    trained_pair_height: int | None = None
    input_shift: int = 0
    origin: str = ""

    def __post_init__(self) -> None:
        self.layer_channels = tuple(int(c) for c in self.layer_channels)
        self.layer_blocks = tuple(int(b) for b in self.layer_blocks)
        self.spp_kernels = tuple(int(k) for k in self.spp_kernels)
        if self.max_disparity <= 0 or self.max_disparity % SIZE_MULTIPLE:
            raise ValueError(f"max_disparity must be a positive multiple of {SIZE_MULTIPLE}, got {self.max_disparity}")
        if len(self.layer_channels) != 4 or len(self.layer_blocks) != 4 or len(self.spp_kernels) != 4:
            raise ValueError("layer_channels, layer_blocks and spp_kernels need four entries each")
        if min(self.layer_blocks) < 1 or min(self.spp_kernels) < 1:
            raise ValueError("layer_blocks and spp_kernels must be >= 1")
        if self.attention and self.feature_channels % (2 * self.attention_heads):
            raise ValueError(f"feature_channels ({self.feature_channels}) must be divisible by 2 * attention_heads "
                             f"({2 * self.attention_heads})")
        if self.num_hourglasses < 1:
            raise ValueError("num_hourglasses must be >= 1")
        if self.trained_pair_height is not None and (int(self.trained_pair_height) < 16
                                                     or int(self.trained_pair_height) % SIZE_MULTIPLE):
            raise ValueError(f"trained_pair_height must be a positive multiple of {SIZE_MULTIPLE}, "
                             f"got {self.trained_pair_height}")
        if not 0 <= int(self.input_shift) < 64:
            raise ValueError(f"input_shift must be in 0..63 columns, got {self.input_shift}")
        if self.regression_tile_rows < 1 or self.attention_span < 1 or self.attention_chunk < 0:
            raise ValueError("regression_tile_rows and attention_span must be >= 1, attention_chunk >= 0")

