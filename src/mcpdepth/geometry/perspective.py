"""Pinhole (perspective) projection with OpenCV intrinsics (x right, y down, z forward).

``u = fx * x / z + cx``, ``v = fy * y / z + cy`` in index coordinates (pixel centers at integers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .backend import Array, stack, xp_of, to_float, normalize
from .base import Projection, inside


@dataclass(frozen=True)
class Perspective(Projection):
    fx: float = 1.0
    fy: float = 1.0
    cx: float = 0.0
    cy: float = 0.0

    @classmethod
    def from_fov(cls, height: int, width: int, hfov_deg: float) -> "Perspective":
        """Centered pinhole camera with horizontal FoV ``hfov_deg`` (square pixels)."""
        if not 0 < hfov_deg < 180:
            raise ValueError(f"perspective FoV must be in (0, 180) degrees, got {hfov_deg}")
        f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(height=height, width=width, fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2)

    def pixel_to_ray(self, u: Array, v: Array) -> tuple[Array, Array]:
        xp = xp_of(u, v)
        u, v = to_float(u), to_float(v)
        rays = normalize(stack(xp, [(u - self.cx) / self.fx, (v - self.cy) / self.fy, xp.ones_like(u)]))
        return rays, inside(xp, u, v, self.height, self.width, None)

    def ray_to_pixel(self, rays: Array) -> tuple[Array, Array, Array]:
        xp = xp_of(rays)
        x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
        front = z > 1e-9
        safe = xp.where(front, z, xp.ones_like(z))
        u = self.fx * x / safe + self.cx
        v = self.fy * y / safe + self.cy
        return u, v, front & inside(xp, u, v, self.height, self.width, None)
