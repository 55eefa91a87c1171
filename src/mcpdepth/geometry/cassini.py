"""Cassini projection of a stereo pair, in the pair frame.

The pair frame has its x axis on the baseline, pointing from the left camera L to the right camera R.
For a ray, ``phi`` is its signed angle to the plane perpendicular to the baseline (positive toward R)
and ``theta`` its angle around the baseline, measured from +z toward +y:
``ray = (sin phi, cos phi sin theta, cos phi cos theta)``.

Columns span ``phi`` in [-π/2, π/2], increasing toward R: ``phi = (u + 0.5) π / W - π/2``.
Rows span the full 360° of ``theta``: ``theta = (v + 0.5) 2π / H - π``, so the middle row looks
along +z and, for a pair frame whose y axis points down, the image is upright in its center.
Epipolar lines are rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .backend import Array, stack, xp_of, to_float
from .base import PeriodicAxis, Projection, inside


def theta_of_row(v: Array, height: int) -> Array:
    """Angle around the baseline of (fractional) row index ``v``, radians in [-π, π)."""
    return (v + 0.5) * (2 * math.pi / height) - math.pi


def row_of_theta(theta: Array, height: int) -> Array:
    return (theta + math.pi) * (height / (2 * math.pi)) - 0.5


@dataclass(frozen=True)
class Cassini(Projection):
    """Cassini image: ``height`` rows (360° around the baseline) by ``width`` columns (180°, normally H/2)."""

    periodic_axis: PeriodicAxis = "v"

    def column_to_phi(self, u: Array) -> Array:
        return (to_float(u) + 0.5) * (math.pi / self.width) - math.pi / 2

    def phi_to_column(self, phi: Array) -> Array:
        return (phi + math.pi / 2) * (self.width / math.pi) - 0.5

    def pixel_to_ray(self, u: Array, v: Array) -> tuple[Array, Array]:
        xp = xp_of(u, v)
        u, v = to_float(u), to_float(v)
        phi = self.column_to_phi(u)
        theta = theta_of_row(v, self.height)
        c = xp.cos(phi)
        rays = stack(xp, [xp.sin(phi), c * xp.sin(theta), c * xp.cos(theta)])
        return rays, inside(xp, u, v, self.height, self.width, "v")

    def ray_to_pixel(self, rays: Array) -> tuple[Array, Array, Array]:
        xp = xp_of(rays)
        x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
        phi = xp.arctan2(x, xp.sqrt(y * y + z * z))
        theta = xp.arctan2(y, z)
        u = self.phi_to_column(phi)
        v = row_of_theta(theta, self.height)
        n2 = x * x + y * y + z * z
        # phi in [-pi/2, pi/2] always lands on the image; a range check would drop the ray along +x
        return u, v, (n2 > 0) & xp.isfinite(n2)
