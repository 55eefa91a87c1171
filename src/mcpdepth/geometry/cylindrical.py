"""Cylindrical projection of a stereo pair around its baseline (the paper's choice).

Same pair frame and rows as :mod:`.cassini` (360° of ``theta`` around the baseline). Columns are
linear along the baseline, as in a perspective image: the column coordinate is
``W/2 + R tan(phi)`` where a pixel u covers [u, u+1) — in index coordinates ``u = W/2 + R tan(phi) - 0.5``.
The default radius ``R = H / 2π`` makes rows and columns equally spaced at the cylinder's equator,
and the default ``W = H / 2`` covers a horizontal FoV of ``2 atan(π/2) ≈ 115°``.
Disparity ``d = R (tan phi_L - tan phi_R) = R B / rho`` is the perspective one, ``rho`` being the
distance of the point from the baseline line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .backend import Array, stack, xp_of, to_float, normalize
from .base import PeriodicAxis, Projection, inside
from .cassini import row_of_theta, theta_of_row


@dataclass(frozen=True)
class Cylindrical(Projection):
    """Cylinder of ``radius`` pixels (default ``H / 2π``) around the baseline; ``height`` x ``width``."""

    radius: float = 0.0
    periodic_axis: PeriodicAxis = "v"

    def __post_init__(self):
        super().__post_init__()
        if self.radius == 0.0:
            object.__setattr__(self, "radius", self.height / (2 * math.pi))
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise ValueError(f"Cylindrical: radius must be positive, got {self.radius}")

    @classmethod
    def for_pair(cls, height: int, width: int | None = None, fov_deg: float | None = None) -> "Cylindrical":
        """The paper's cylinder for an ``height``-row pair: R = H/2π, W = H/2 unless ``width``/``fov_deg`` say otherwise.

        With ``fov_deg`` the width is chosen so that the image spans that horizontal FoV at R = H/2π.
        """
        radius = height / (2 * math.pi)
        if fov_deg is not None:
            if not 0 < fov_deg < 180:
                raise ValueError(f"cylinder FoV must be in (0, 180) degrees, got {fov_deg}")
            width = int(round(2 * radius * math.tan(math.radians(fov_deg) / 2)))
        return cls(height=height, width=width if width is not None else height // 2, radius=radius)

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view (degrees) between the outer edges of the first and last columns."""
        return math.degrees(2 * math.atan(self.width / 2 / self.radius))

    def column_to_tan_phi(self, u: Array) -> Array:
        return (to_float(u) + 0.5 - self.width / 2) / self.radius

    def tan_phi_to_column(self, tan_phi: Array) -> Array:
        return self.width / 2 + self.radius * tan_phi - 0.5

    def pixel_to_ray(self, u: Array, v: Array) -> tuple[Array, Array]:
        xp = xp_of(u, v)
        u, v = to_float(u), to_float(v)
        t = self.column_to_tan_phi(u)
        theta = theta_of_row(v, self.height)
        rays = normalize(stack(xp, [t, xp.sin(theta), xp.cos(theta)]))
        return rays, inside(xp, u, v, self.height, self.width, "v")

    def ray_to_pixel(self, rays: Array) -> tuple[Array, Array, Array]:
        xp = xp_of(rays)
        x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
        rho = xp.sqrt(y * y + z * z)
        ok = rho > 1e-12
        safe = xp.where(ok, rho, xp.ones_like(rho))
        u = self.tan_phi_to_column(x / safe)
        u = xp.where(ok, u, xp.full_like(u, -1e6))
        v = row_of_theta(xp.arctan2(y, z), self.height)
        return u, v, ok & inside(xp, u, v, self.height, self.width, "v")
