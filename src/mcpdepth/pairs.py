"""Rectify a camera pair into panoramas around its baseline (cylindrical by default, or Cassini).

The pair's images have ``height`` rows covering 360° around the baseline; by default ``height`` is the
ERP width of the cameras (a 512x1024 ERP gives 1024x512 pair images, as in Deep360).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from .cameras import camera_projection
from .geometry.backend import Array
from .geometry.base import Projection
from .geometry.cassini import Cassini
from .geometry.cylindrical import Cylindrical
from .geometry.remap import SamplingMap, build_map, remap
from .rig import Camera, StereoPair

PairKind = Literal["cylindrical", "cassini"]


def pair_projection(height: int, kind: PairKind = "cylindrical", width: int | None = None,
                    fov_deg: float | None = None) -> Projection:
    """The pair image: ``height`` rows (360°) and ``width`` columns (default ``height // 2``)."""
    if kind == "cylindrical":
        return Cylindrical.for_pair(height, width=width, fov_deg=fov_deg)
    if kind == "cassini":
        return Cassini(height=height, width=width if width is not None else height // 2)
    raise ValueError(f"pair projection must be 'cylindrical' or 'cassini', got {kind!r}")


def rectification_map(camera: Camera, image_shape: tuple[int, int], pair: StereoPair, dst: Projection) -> SamplingMap:
    """Map from ``camera``'s image (``(H, W)``) into the pair image ``dst`` (cached)."""
    src = camera_projection(camera, *image_shape)
    return build_map(src, dst, rotation=pair.camera_to_pair(camera).T)


def rectify(image: Array, camera: Camera, pair: StereoPair, dst: Projection, mode: str = "bilinear") -> Array:
    """Resample ``camera``'s image (numpy ``(H, W[, C])`` or torch ``(..., H, W)``) into the pair image ``dst``."""
    shape = tuple(image.shape[:2]) if isinstance(image, np.ndarray) else tuple(image.shape[-2:])
    return remap(image, rectification_map(camera, shape, pair, dst), mode=mode)


def rectify_pair(left: Array, right: Array, pair: StereoPair, dst: Projection, mode: str = "bilinear"):
    """Both images of ``pair`` in the pair projection ``dst``: ``(left_pair, right_pair)``."""
    return rectify(left, pair.left, pair, dst, mode), rectify(right, pair.right, pair, dst, mode)
