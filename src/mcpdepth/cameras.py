"""Camera models a rig may name, each mapping a camera's pixels to rays in its own frame.

A model turns a rig camera (and its image size) into a :class:`~mcpdepth.geometry.base.Projection`,
so pair rectification works the same for every model. New models register in :data:`MODELS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .errors import InputError
from .geometry.base import Projection
from .geometry.erp import ERP


@dataclass(frozen=True)
class CameraModel:
    name: str
    #: (camera, image height, image width) -> projection
    projection: Callable[..., Projection]
    #: raises InputError for bad intrinsics fields
    validate: Callable[..., None] = lambda camera, where: None
    #: True for 360° models whose images must be 2:1
    panoramic: bool = False


def _erp_projection(camera, height: int, width: int) -> Projection:
    if width != 2 * height:
        raise InputError(f"camera {camera.name!r}: an ERP image must be 2:1, got {width}x{height}", camera.image)
    return ERP(height=height, width=width)


MODELS: dict[str, CameraModel] = {"erp": CameraModel("erp", _erp_projection, panoramic=True)}


def register_model(model: CameraModel) -> None:
    MODELS[model.name] = model


def camera_projection(camera, height: int, width: int) -> Projection:
    """The projection of ``camera``'s image of ``height`` x ``width`` pixels."""
    return MODELS[camera.model].projection(camera, height, width)
