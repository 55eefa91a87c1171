"""The projection protocol every image model implements (ERP, Cassini, cylindrical, fisheye ...).

Pixel coordinates are *index* coordinates: ``u`` is the column and ``v`` the row, and the center of
pixel (row i, column j) is at ``(u, v) = (j, i)``, as in OpenCV. A pixel covers ``[j - 0.5, j + 0.5)``.
Rays are unit 3-vectors in the projection's own frame, shape ``(..., 3)``.

Each projection is a frozen, hashable dataclass so that sampling maps built from it can be cached.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from .backend import Array

PeriodicAxis = Literal["u", "v"] | None


@dataclass(frozen=True)
class Projection:
    """Base class. Subclasses implement :meth:`pixel_to_ray` and :meth:`ray_to_pixel`."""

    height: int
    width: int

    #: which pixel axis wraps around the full 360° (None when none does)
    periodic_axis: PeriodicAxis = None

    def __post_init__(self):
        if int(self.height) <= 0 or int(self.width) <= 0:
            raise ValueError(f"{type(self).__name__}: image size must be positive, got {self.height}x{self.width}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    def pixel_to_ray(self, u: Array, v: Array) -> tuple[Array, Array]:
        """Pixel index coordinates ``(...)`` -> unit rays ``(..., 3)`` and a boolean validity mask ``(...)``."""
        raise NotImplementedError

    def ray_to_pixel(self, rays: Array) -> tuple[Array, Array, Array]:
        """Rays ``(..., 3)`` (any length > 0) -> ``u, v`` index coordinates and a validity mask ``(...)``.

        ``valid`` is False where the ray falls outside the image; u, v are then unspecified but finite.
        """
        raise NotImplementedError

    def pixel_grid(self, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
        """Index coordinates of every pixel center, two ``(H, W)`` arrays ``u, v``."""
        v, u = np.meshgrid(np.arange(self.height, dtype=dtype), np.arange(self.width, dtype=dtype), indexing="ij")
        return u, v

    def rays(self, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
        """Rays of every pixel center: ``(H, W, 3)`` and validity ``(H, W)``."""
        u, v = self.pixel_grid(dtype)
        return self.pixel_to_ray(u, v)


def inside(xp, u: Array, v: Array, height: int, width: int, periodic_axis: PeriodicAxis) -> Array:
    """True where index coordinates fall on the image (a pixel covers [j-0.5, j+0.5)); periodic axes always do."""
    ok_u = (u >= -0.5) & (u < width - 0.5)
    ok_v = (v >= -0.5) & (v < height - 0.5)
    if periodic_axis == "u":
        return ok_v & xp.isfinite(u)
    if periodic_axis == "v":
        return ok_u & xp.isfinite(v)
    return ok_u & ok_v


@lru_cache(maxsize=16)
def cached_rays(projection: Projection, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    """``projection.rays(dtype)`` computed once per projection and dtype: read-only ``(H, W, 3)`` rays and validity."""
    rays, valid = projection.rays(dtype)
    for a in (rays, valid):
        a.flags.writeable = False
    return rays, valid
