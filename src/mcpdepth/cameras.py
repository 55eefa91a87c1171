"""Camera models a rig may name, each mapping a camera's pixels to rays in its own frame.

A model turns a rig camera (and its image size) into a :class:`~mcpdepth.geometry.base.Projection`,
so pair rectification works the same for every model. New models register in :data:`MODELS`.

Intrinsics sit next to ``"model"`` in the rig file (pixels are index coordinates, pixel centers at
integers, as OpenCV; angles in degrees):

- ``"erp"``: no fields; the image must be 2:1.
- ``"pinhole"``: ``fx, fy, cx, cy``; an undistorted perspective image.
- ``"equidistant"``: ``fx, fy, cx, cy``, optional ``fov_deg`` (full FoV, default 180), ``alpha`` (skew, 0).
- ``"opencv_fisheye"`` (Kannala–Brandt, ``cv2.fisheye``): as equidistant plus ``k: [k1, k2, k3, k4]``.
- ``"ocam"`` (OCamCalib): ``pol`` (cam2world, ascending powers), ``invpol`` (world2cam, ascending powers),
  ``xc, yc`` (distortion center **row, column**, 0-based), optional ``affine: [c, d, e]`` (default
  ``[1, 0, 0]``), ``fov_deg`` (default: the largest circle around the center inside the image).

Every non-ERP model takes ``image_size: [width, height]``, the size the intrinsics were calibrated at
(required for ``ocam``). Images of another size are accepted and the intrinsics rescaled, so a rig
calibrated at full resolution runs on downsampled images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable

from .errors import InputError
from .geometry.base import Projection
from .geometry.erp import ERP
from .geometry.fisheye import Equidistant, KannalaBrandt
from .geometry.ocam import OCam
from .geometry.perspective import Perspective

#: relative difference of aspect ratios beyond which an image cannot be the calibrated camera's, resized
ASPECT_TOL = 0.01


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


def _number(camera, key: str, where: str | None, default: Any = None, positive: bool = False) -> float:
    value = camera.params.get(key, default)
    if value is None:
        raise InputError(f"camera {camera.name!r} (model {camera.model}): missing field {key!r}", where)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"camera {camera.name!r}: {key} must be a finite number, got {value!r}", where)
    if positive and not value > 0:
        raise InputError(f"camera {camera.name!r}: {key} must be positive, got {value!r}", where)
    return float(value)


def _numbers(camera, key: str, where: str | None, length: int | None = None, default: Any = None) -> tuple[float, ...]:
    value = camera.params.get(key, default)
    if value is None:
        raise InputError(f"camera {camera.name!r} (model {camera.model}): missing field {key!r}", where)
    ok = isinstance(value, (list, tuple)) and len(value) > 0 and all(
        isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in value)
    if not ok or (length is not None and len(value) != length):
        size = f"{length} " if length is not None else ""
        raise InputError(f"camera {camera.name!r}: {key} must be a list of {size}finite numbers, got {value!r}", where)
    return tuple(float(a) for a in value)


def _image_size(camera, where: str | None, required: bool) -> tuple[int, int] | None:
    """Calibrated ``(height, width)`` from the ``image_size: [width, height]`` field."""
    value = camera.params.get("image_size")
    if value is None:
        if required:
            raise InputError(f"camera {camera.name!r} (model {camera.model}): missing field 'image_size' "
                             "([width, height] of the calibration images)", where)
        return None
    ok = isinstance(value, (list, tuple)) and len(value) == 2 and all(
        isinstance(a, int) and not isinstance(a, bool) and a > 0 for a in value)
    if not ok:
        raise InputError(f"camera {camera.name!r}: image_size must be [width, height] in pixels, got {value!r}", where)
    return int(value[1]), int(value[0])


def _fov(camera, where: str | None, default: float) -> float:
    fov = _number(camera, "fov_deg", where, default=default)
    if not 0 < fov <= 360 and not (default == 0 and fov == 0):
        raise InputError(f"camera {camera.name!r}: fov_deg must be in (0, 360] degrees, got {fov:g}", where)
    return fov


def _pinhole(camera, where: str | None, height: int, width: int) -> Projection:
    return Perspective(height=height, width=width, fx=_number(camera, "fx", where, positive=True),
                       fy=_number(camera, "fy", where, positive=True), cx=_number(camera, "cx", where),
                       cy=_number(camera, "cy", where))


def _fisheye(camera, where: str | None, height: int, width: int) -> Projection:
    kw = dict(height=height, width=width, fx=_number(camera, "fx", where, positive=True),
              fy=_number(camera, "fy", where, positive=True), cx=_number(camera, "cx", where),
              cy=_number(camera, "cy", where), alpha=_number(camera, "alpha", where, default=0.0),
              fov_deg=_fov(camera, where, 180.0))
    if camera.model == "equidistant":
        if "k" in camera.params:
            raise InputError(f"camera {camera.name!r}: an equidistant camera has no 'k' (use model opencv_fisheye)", where)
        return Equidistant(**kw)
    return KannalaBrandt(k=_numbers(camera, "k", where, length=4), **kw)


def _ocam(camera, where: str | None, height: int, width: int) -> Projection:
    pol = _numbers(camera, "pol", where)
    if not pol[0] < 0:
        raise InputError(f"camera {camera.name!r}: pol[0] must be negative (OCamCalib's z axis points backward), "
                         f"got {pol[0]:g}", where)
    c, d, e = _numbers(camera, "affine", where, length=3, default=[1.0, 0.0, 0.0])
    if abs(c - d * e) < 1e-6:
        raise InputError(f"camera {camera.name!r}: affine [c, d, e] is singular (c - d*e = {c - d * e:.3g})", where)
    return OCam(height=height, width=width, pol=pol, invpol=_numbers(camera, "invpol", where),
                xc=_number(camera, "xc", where), yc=_number(camera, "yc", where), c=c, d=d, e=e,
                fov_deg=_fov(camera, where, 0.0))


def _calibrated(build: Callable[..., Projection], size_required: bool = False):
    """A model's (validate, projection) pair: intrinsics at ``image_size``, rescaled to the actual image size."""

    def validate(camera, where: str | None) -> None:
        size = _image_size(camera, where, size_required) or (1000, 1000)
        try:
            build(camera, where, *size)
        except ValueError as e:  # a geometry check the field checks above did not catch
            if isinstance(e, InputError):
                raise
            raise InputError(f"camera {camera.name!r}: {e}", where) from None

    def projection(camera, height: int, width: int) -> Projection:
        size = _image_size(camera, camera.image, size_required)
        if size is None or size == (height, width):
            return build(camera, camera.image, height, width)
        h0, w0 = size
        if abs((width / height) / (w0 / h0) - 1) > ASPECT_TOL:
            raise InputError(f"camera {camera.name!r}: image is {width}x{height} but the calibration is for "
                             f"{w0}x{h0} (another aspect ratio)", camera.image)
        return _rescaled(build(camera, camera.image, h0, w0), height, width)

    return validate, projection


def _rescaled(proj: Projection, height: int, width: int) -> Projection:
    """``proj`` for its image resized to ``height`` x ``width`` (pixel centers map as OpenCV's resize)."""
    if isinstance(proj, Perspective):
        sx, sy = width / proj.width, height / proj.height
        return Perspective(height=height, width=width, fx=proj.fx * sx, fy=proj.fy * sy,
                           cx=(proj.cx + 0.5) * sx - 0.5, cy=(proj.cy + 0.5) * sy - 0.5)
    return proj.scaled(height, width)


def _model(name: str, build: Callable[..., Projection], size_required: bool = False) -> CameraModel:
    validate, projection = _calibrated(build, size_required)
    return CameraModel(name, projection, validate)


MODELS: dict[str, CameraModel] = {
    "erp": CameraModel("erp", _erp_projection, panoramic=True),
    "pinhole": _model("pinhole", _pinhole),
    "equidistant": _model("equidistant", _fisheye),
    "opencv_fisheye": _model("opencv_fisheye", _fisheye),
    "ocam": _model("ocam", _ocam, size_required=True),
}


def register_model(model: CameraModel) -> None:
    MODELS[model.name] = model


def camera_projection(camera, height: int, width: int) -> Projection:
    """The projection of ``camera``'s image of ``height`` x ``width`` pixels."""
    return MODELS[camera.model].projection(camera, height, width)


class ImageSizes:
    """Checks the image sizes of a rig's cameras as they are read: an ERP image is 2:1, the ERP images of one
    rig have one size, and each image fits its camera model (:func:`camera_projection`). Errors name the file.

    ``noun`` names what is checked in the messages ("image", or "video frame" for a video).
    """

    def __init__(self, noun: str = "image"):
        self.noun = noun
        self._erp: tuple[tuple[int, int], Any] | None = None

    def check(self, camera, height: int, width: int, path) -> None:
        if MODELS[camera.model].panoramic:
            if width != 2 * height:
                raise InputError(f"an ERP {self.noun} must be 2:1 (width = 2 x height), got {width}x{height}",
                                 str(path))
            if self._erp is not None and (height, width) != self._erp[0]:
                (h0, w0), first = self._erp
                raise InputError(f"{self.noun} is {width}x{height} but {first}'s is {w0}x{h0}: ERP {self.noun}s "
                                 "of one rig must have one size", str(path))
            self._erp = self._erp or ((height, width), path)
        camera_projection(replace(camera, image=str(path)), height, width)
