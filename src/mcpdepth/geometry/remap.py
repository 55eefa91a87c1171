"""One resampling entry point between any two projections, with a rotation between their frames.

:func:`build_map` computes, once per (source, destination, rotation), the source index coordinates of
every destination pixel and caches them read-only; :func:`remap` applies a map to numpy images (OpenCV,
float32 maps: fixed-point maps lose precision on depth; only uint8 pictures take the faster fixed-point
form) or to torch tensors (``grid_sample``), and the two paths agree. Images are bilinear; disparity, depth and masks take ``mode="nearest"`` so that
depth is never blended across an edge. The 360° axis of the source wraps around its seam; destination
pixels whose ray leaves the source image, or that have no ray, are ``fill`` and False in ``map.valid``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from .backend import Array, apply_rotation
from .base import Projection, cached_rays

Mode = Literal["bilinear", "nearest"]

#: the float type cached maps are computed in (see :func:`map_coordinates`)
MAP_DTYPE = np.float32


@dataclass(frozen=True, eq=False)
class SamplingMap:
    """Source index coordinates ``u, v`` (float32, ``(H_dst, W_dst)``) for every destination pixel.

    ``u`` and ``v`` already include the one-pixel pad that :func:`remap` adds around the source (so a
    coordinate of 0 is the pad), periodic coordinates are wrapped into range. All arrays are read-only.
    """

    src: Projection
    dst: Projection
    u: np.ndarray
    v: np.ndarray
    valid: np.ndarray
    _torch_grids: dict = field(default_factory=dict, repr=False)
    _fixed_point: list = field(default_factory=list, repr=False)

    def fixed_point_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The map in OpenCV's fixed-point form (``CV_16SC2`` + 1/32-pixel weight table), built once."""
        if not self._fixed_point:
            self._fixed_point.extend(cv2.convertMaps(self.u, self.v, cv2.CV_16SC2))
        return self._fixed_point[0], self._fixed_point[1]

    def torch_grid(self, device, dtype) -> torch.Tensor:
        """The map as a ``(1, H_dst, W_dst, 2)`` grid for ``grid_sample(align_corners=True)``, cached per device."""
        key = (str(device), dtype)
        if key not in self._torch_grids:
            hp, wp = self.src.height + 2, self.src.width + 2
            gx = self.u.astype(np.float64) * (2.0 / (wp - 1)) - 1.0
            gy = self.v.astype(np.float64) * (2.0 / (hp - 1)) - 1.0
            grid = np.stack([gx, gy], -1)[None]
            self._torch_grids[key] = torch.as_tensor(grid, dtype=dtype, device=device)
        return self._torch_grids[key]


def _torch_valid(self, device) -> torch.Tensor:
    key = (str(device), "valid")
    if key not in self._torch_grids:
        self._torch_grids[key] = torch.from_numpy(self.valid.copy()).to(device)
    return self._torch_grids[key]


SamplingMap.torch_valid = _torch_valid


def _rotation_key(rotation) -> tuple:
    if rotation is None:
        return ()
    r = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    return tuple(np.round(r, 12).ravel().tolist())


def build_map(src: Projection, dst: Projection, rotation=None) -> SamplingMap:
    """Sampling map from ``src`` into ``dst``; ``rotation`` (3x3) takes destination-frame rays into the source frame.

    Maps are cached: building the same map twice returns the same read-only object.
    """
    return _build_map_cached(src, dst, _rotation_key(rotation))


@lru_cache(maxsize=64)
def _build_map_cached(src: Projection, dst: Projection, rot_key: tuple) -> SamplingMap:
    rotation = np.asarray(rot_key, dtype=np.float64).reshape(3, 3) if rot_key else None
    u, v, valid = map_coordinates(src, dst, rotation, MAP_DTYPE)
    u = np.where(valid, u + 1, -10).astype(np.float32)  # + 1: the pad that remap adds
    v = np.where(valid, v + 1, -10).astype(np.float32)
    for a in (u, v, valid):
        a.flags.writeable = False
    return SamplingMap(src=src, dst=dst, u=u, v=v, valid=valid)


def map_coordinates(src: Projection, dst: Projection, rotation=None, dtype=MAP_DTYPE):
    """Source index coordinates ``u, v`` (unpadded, periodic ones wrapped) and ``valid``, each ``(H_dst, W_dst)``.

    Computed in ``dtype``: float32, where numpy has SIMD transcendentals for it (e.g. with AVX-512), is several
    times faster than float64 (on an AVX2-only CPU about as fast), and the cached map is stored in float32
    anyway; ``benchmarks/geometry.py`` times both. The destination's rays are cached (:func:`cached_rays`):
    a rig's pairs and a calibration's rotations share a few destinations. Against float64 it moves coordinates by ~1e-4 px at 1024 px, up to
    ~3e-3 px in ERP columns next to the poles, where a column spans a tiny angle (``benchmarks/geometry.py``
    prints the figures, ``tests/test_geometry_remap.py`` bounds them).
    """
    rays, valid = cached_rays(dst, dtype)  # one destination serves many rotations (a rig's pairs, a calibration)
    if rotation is not None:
        rays = apply_rotation(np.asarray(rotation, dtype=dtype).reshape(3, 3), rays)
    u, v, ok = src.ray_to_pixel(rays)
    valid = valid & ok
    if src.periodic_axis == "u":
        u = np.mod(u + 0.5, src.width) - 0.5
    elif src.periodic_axis == "v":
        v = np.mod(v + 0.5, src.height) - 0.5
    return u, v, valid


def clear_cache() -> None:
    _build_map_cached.cache_clear()


def _pad_numpy(image: np.ndarray, periodic_axis) -> np.ndarray:
    """One-pixel pad: circular along the 360° axis, edge-replicated along the other."""
    pad = [(1, 1), (1, 1)] + [(0, 0)] * (image.ndim - 2)
    if periodic_axis == "u":
        image = np.concatenate([image[:, -1:], image, image[:, :1]], axis=1)
        return np.pad(image, [(1, 1), (0, 0)] + pad[2:], mode="edge")
    if periodic_axis == "v":
        image = np.concatenate([image[-1:], image, image[:1]], axis=0)
        return np.pad(image, [(0, 0), (1, 1)] + pad[2:], mode="edge")
    return np.pad(image, pad, mode="edge")


def _pad_torch(image: torch.Tensor, periodic_axis) -> torch.Tensor:
    if periodic_axis == "u":
        image = torch.cat([image[..., -1:], image, image[..., :1]], dim=-1)
        return F.pad(image, (0, 0, 1, 1), mode="replicate")
    if periodic_axis == "v":
        image = torch.cat([image[..., -1:, :], image, image[..., :1, :]], dim=-2)
        return F.pad(image, (1, 1, 0, 0), mode="replicate")
    return F.pad(image, (1, 1, 1, 1), mode="replicate")


def remap(image: Array, smap: SamplingMap, mode: Mode = "bilinear", fill: float = 0.0) -> Array:
    """Resample ``image`` from ``smap.src`` into ``smap.dst``.

    numpy: ``(H, W)`` or ``(H, W, C)``, any dtype OpenCV remaps (bool is handled), result of the same dtype.
    torch: ``(..., H, W)`` channels first (e.g. ``(B, C, H, W)``), floating, on any device; result on it.
    """
    if mode not in ("bilinear", "nearest"):
        raise ValueError(f"mode must be 'bilinear' or 'nearest', got {mode!r}")
    if isinstance(image, torch.Tensor):
        return _remap_torch(image, smap, mode, fill)
    return _remap_numpy(np.asarray(image), smap, mode, fill)


def _check_size(shape, smap: SamplingMap) -> None:
    if tuple(shape) != (smap.src.height, smap.src.width):
        raise ValueError(f"image is {shape[0]}x{shape[1]} but the map expects {smap.src.height}x{smap.src.width}")


def _remap_numpy(image: np.ndarray, smap: SamplingMap, mode: Mode, fill: float) -> np.ndarray:
    _check_size(image.shape[:2], smap)
    dtype = image.dtype
    work = image.astype(np.uint8) if dtype == np.bool_ else image
    if work.dtype not in (np.uint8, np.uint16, np.int16, np.float32, np.float64):
        work = work.astype(np.float32)
    padded = _pad_numpy(work, smap.src.periodic_axis)
    interp = cv2.INTER_LINEAR if mode == "bilinear" else cv2.INTER_NEAREST
    # 8-bit pictures: fixed-point maps are ~3x faster and quantize the weights to 1/32 pixel, below the 8-bit
    # step on natural images; depth, disparity and 16-bit data keep the exact float maps
    map1, map2 = smap.fixed_point_maps() if mode == "bilinear" and dtype == np.uint8 else (smap.u, smap.v)
    chans = [padded] if padded.ndim == 2 or padded.shape[2] <= 4 else [padded[..., i] for i in range(padded.shape[2])]
    outs = [cv2.remap(np.ascontiguousarray(c), map1, map2, interp, borderMode=cv2.BORDER_REPLICATE) for c in chans]
    out = outs[0] if len(outs) == 1 else np.stack(outs, -1)
    if out.ndim < image.ndim:  # OpenCV drops a trailing channel axis of size 1
        out = out[..., None]
    if work.dtype != dtype and np.issubdtype(dtype, np.integer):  # e.g. int32 went through float32
        out = np.rint(out)
    out = out.astype(dtype, copy=False) if dtype != np.bool_ else out.astype(bool)
    out[~smap.valid] = fill
    return out


def _remap_torch(image: torch.Tensor, smap: SamplingMap, mode: Mode, fill: float) -> torch.Tensor:
    _check_size(image.shape[-2:], smap)
    lead = image.shape[:-2]
    x = image.reshape(1, -1, *image.shape[-2:])
    work = x if x.is_floating_point() else x.float()
    padded = _pad_torch(work, smap.src.periodic_axis)
    grid = smap.torch_grid(work.device, work.dtype)
    out = F.grid_sample(padded, grid, mode=mode, padding_mode="border", align_corners=True)
    valid = smap.torch_valid(work.device)
    out = torch.where(valid, out, torch.full_like(out, fill))
    if not image.is_floating_point():  # round as OpenCV does, instead of truncating toward 0
        info = torch.iinfo(image.dtype) if image.dtype != torch.bool else None
        out = out.round() if info is None else out.round().clamp(info.min, info.max)
    return out.to(image.dtype).reshape(*lead, smap.dst.height, smap.dst.width)
