"""Equirectangular projection (ERP), the default image of a 360° camera.

Conventions (``shared/spec/conventions.md``): camera frame x right, y down, z forward;
``lon = ((u + 0.5) / W) 2π - π``, ``lat = π/2 - ((v + 0.5) / H) π`` for pixel indices ``u, v``;
``ray = (cos lat sin lon, -sin lat, cos lat cos lon)``. The image center looks along +z,
the top row looks up (-y), columns 0 and W-1 meet at the seam behind the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .backend import Array, stack, xp_of, to_float
from .base import PeriodicAxis, Projection, inside


@dataclass(frozen=True)
class ERP(Projection):
    """Equirectangular image of ``height`` rows and ``width`` (normally ``2 * height``) columns."""

    periodic_axis: PeriodicAxis = "u"

    def pixel_to_ray(self, u: Array, v: Array) -> tuple[Array, Array]:
        xp = xp_of(u, v)
        u, v = to_float(u), to_float(v)
        lon = (u + 0.5) * (2 * math.pi / self.width) - math.pi
        lat = math.pi / 2 - (v + 0.5) * (math.pi / self.height)
        c = xp.cos(lat)
        rays = stack(xp, [c * xp.sin(lon), -xp.sin(lat), c * xp.cos(lon)])
        return rays, inside(xp, u, v, self.height, self.width, "u")

    def ray_to_pixel(self, rays: Array) -> tuple[Array, Array, Array]:
        xp = xp_of(rays)
        x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
        lon = xp.arctan2(x, z)
        lat = xp.arctan2(-y, xp.sqrt(x * x + z * z))
        u = (lon + math.pi) * (self.width / (2 * math.pi)) - 0.5
        v = (math.pi / 2 - lat) * (self.height / math.pi) - 0.5
        n2 = x * x + y * y + z * z
        return u, v, (n2 > 0) & xp.isfinite(n2)


def erp_lonlat(height: int, width: int | None = None):
    """Longitude ``(W,)`` and latitude ``(H,)`` of ERP pixel centers, radians (numpy float64)."""
    import numpy as np

    width = 2 * height if width is None else width
    lon = (np.arange(width) + 0.5) * (2 * np.pi / width) - np.pi
    lat = np.pi / 2 - (np.arange(height) + 0.5) * (np.pi / height)
    return lon, lat
