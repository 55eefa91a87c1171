"""OCamCalib (Scaramuzza) omnidirectional camera model, in our camera frame (x right, y down, z forward).

OCamCalib works in its own frame: pixel ``(row, col)`` (0-based, "C convention"), sensor axes
``x_o`` along rows (down), ``y_o`` along columns (right) and ``z_o`` *backward* (``pol[0] < 0`` makes the
image center look along ``-z_o``). The two frames differ by a proper rotation:
``(x, y, z)_ours = (y_o, x_o, -z_o)``.

- ``cam2world`` (pixel -> ray) uses ``pol`` (``ocam_model.ss``, ascending powers of the radius ``r``):
  ``[x_o, y_o] = A^-1 [row - xc, col - yc]`` with ``A = [[c, d], [e, 1]]``, ``z_o = pol(r)``.
- ``world2cam`` (ray -> pixel) uses ``invpol`` (ascending powers of ``t = atan(z_o / |(x_o, y_o)|)``):
  ``rho = invpol(t)``, ``[row - xc, col - yc] = A [x_o, y_o] rho / |(x_o, y_o)|``.

OCamCalib's text files print ``invpol`` with 6 significant digits, which leaves it a few pixels off the
inverse of ``pol`` near the rim; ``refine_steps`` Newton steps on ``pol`` (started at ``invpol``) make
``ray_to_pixel`` the exact inverse of ``pixel_to_ray``. ``refine_steps=0`` is OCamCalib's ``world2cam``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .backend import Array, stack, to_float, xp_of
from .base import Projection, inside


def polyval(coeffs, x: Array) -> Array:
    """``sum_i coeffs[i] x^i`` (ascending powers, Horner) for numpy arrays or torch tensors."""
    out = x * 0.0 + coeffs[-1]
    for c in coeffs[-2::-1]:
        out = out * x + c
    return out


def _polyder(coeffs) -> tuple[float, ...]:
    return tuple(i * c for i, c in enumerate(coeffs))[1:] or (0.0,)


@dataclass(frozen=True)
class OCam(Projection):
    """OCamCalib camera of ``height`` x ``width`` pixels.

    ``pol``: cam2world polynomial (ascending powers of the radius in pixels; ``pol[0] < 0``).
    ``invpol``: world2cam polynomial (ascending powers of the angle in radians; result in pixels).
    ``xc, yc``: distortion center, **row** and **column**, 0-based. ``c, d, e``: affine sensor terms.
    ``fov_deg``: full field of view (degrees, may exceed 180); 0 picks the largest circle around the
    center that fits in the image. ``refine_steps``: Newton steps refining ``invpol`` (see module doc).
    """

    pol: tuple[float, ...] = (-1.0,)
    invpol: tuple[float, ...] = (0.0,)
    xc: float = 0.0
    yc: float = 0.0
    c: float = 1.0
    d: float = 0.0
    e: float = 0.0
    fov_deg: float = 0.0
    refine_steps: int = 2

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "pol", tuple(float(a) for a in self.pol))
        object.__setattr__(self, "invpol", tuple(float(a) for a in self.invpol))
        if not self.pol or not self.pol[0] < 0:
            raise ValueError(f"OCam: pol[0] must be negative (the image center looks forward), got {self.pol[:1]}")
        if not self.invpol:
            raise ValueError("OCam: invpol is empty")
        det = self.c - self.d * self.e
        if not abs(det) > 1e-9:
            raise ValueError(f"OCam: affine matrix [[c, d], [e, 1]] is singular (c - d e = {det:.3g})")
        if not 0 <= self.fov_deg <= 360:
            raise ValueError(f"OCam: fov_deg must be in [0, 360], got {self.fov_deg}")

    def angle_of_radius(self, r: Array) -> Array:
        """Angle from the optical axis (radians) of a point ``r`` pixels from the center (before the affine)."""
        xp = xp_of(r)
        return xp.arctan2(r, -polyval(self.pol, r))

    @cached_property
    def max_radius(self) -> float:
        """Radius (pixels, sensor plane) of the FoV's rim; also where the angle stops increasing with r."""
        corners = np.array([[-self.xc, -self.yc], [-self.xc, self.width - self.yc],
                            [self.height - self.xc, -self.yc], [self.height - self.xc, self.width - self.yc]])
        far = float(np.hypot(corners[:, 0], corners[:, 1]).max()) * 1.5 + 1
        r = np.linspace(0.0, far, 8193)
        ang = np.arctan2(r, -np.polynomial.polynomial.polyval(r, self.pol))
        stop = np.nonzero(np.diff(ang) <= 0)[0]
        last = int(stop[0]) if stop.size else r.size - 1
        if self.fov_deg > 0:
            beyond = np.nonzero(ang[: last + 1] > math.radians(self.fov_deg) / 2)[0]
            if beyond.size:
                last = int(beyond[0]) - 1
                # interpolate the rim between the two samples around it
                a0, a1 = ang[last], ang[last + 1]
                frac = (math.radians(self.fov_deg) / 2 - a0) / (a1 - a0)
                return float(r[last] + frac * (r[1] - r[0]))
            return float(r[last])
        inscribed = min(self.xc + 0.5, self.height - 0.5 - self.xc, self.yc + 0.5, self.width - 0.5 - self.yc)
        return float(min(r[last], max(inscribed, 1.0)))

    @property
    def max_angle(self) -> float:
        """Half the effective FoV (radians)."""
        return float(self.angle_of_radius(np.float64(self.max_radius)))

    def pixel_to_ray(self, u: Array, v: Array) -> tuple[Array, Array]:
        xp = xp_of(u, v)
        u, v = to_float(u), to_float(v)
        dr, dc = v - self.xc, u - self.yc
        inv_det = 1.0 / (self.c - self.d * self.e)
        xo = inv_det * (dr - self.d * dc)
        yo = inv_det * (-self.e * dr + self.c * dc)
        r = xp.sqrt(xo * xo + yo * yo)
        zo = polyval(self.pol, r)
        n = xp.sqrt(r * r + zo * zo)
        rays = stack(xp, [yo / n, xo / n, -zo / n])
        return rays, (r <= self.max_radius) & inside(xp, u, v, self.height, self.width, None)

    def _radius_of_elevation(self, t: Array) -> Array:
        """Sensor radius (pixels) of OCamCalib's elevation ``t = atan(z_o / norm)``: invpol, then Newton on pol."""
        xp = xp_of(t)
        rho = polyval(self.invpol, t)
        if self.refine_steps:
            dpol = _polyder(self.pol)
            st, ct = xp.sin(t), xp.cos(t)
            for _ in range(self.refine_steps):
                # (rho, pol(rho)) must be parallel to (cos t, sin t)
                f = rho * st - polyval(self.pol, rho) * ct
                df = st - polyval(dpol, rho) * ct
                rho = rho - f / xp.where(xp.abs(df) > 1e-12, df, xp.ones_like(df))
        return rho

    def ray_to_pixel(self, rays: Array) -> tuple[Array, Array, Array]:
        xp = xp_of(rays)
        xo, yo, zo = rays[..., 1], rays[..., 0], -rays[..., 2]
        norm = xp.sqrt(xo * xo + yo * yo)
        angle = xp.arctan2(norm, -zo)
        # clamp so rays outside the FoV still give finite (if meaningless) pixels
        t = xp.clip(xp.arctan2(zo, norm), -math.pi / 2, self.max_angle - math.pi / 2)
        rho = self._radius_of_elevation(t)
        safe = xp.where(norm > 1e-15, norm, xp.ones_like(norm))
        a, b = xo * rho / safe, yo * rho / safe
        row = self.c * a + self.d * b + self.xc
        col = self.e * a + b + self.yc
        n2 = norm * norm + zo * zo
        ok = (n2 > 0) & xp.isfinite(n2) & (angle <= self.max_angle) & xp.isfinite(row) & xp.isfinite(col)
        return col, row, ok & inside(xp, col, row, self.height, self.width, None)

    def scaled(self, height: int, width: int) -> "OCam":
        """The same lens for the image resized to ``height`` x ``width`` (pixel centers map as OpenCV's resize).

        The sensor radius scales with the column factor; a different row factor goes into ``c`` and ``d``.
        """
        sx, sy = width / self.width, height / self.height
        return OCam(height=height, width=width,
                    pol=tuple(a * sx ** (1 - i) for i, a in enumerate(self.pol)),
                    invpol=tuple(a * sx for a in self.invpol),
                    xc=(self.xc + 0.5) * sy - 0.5, yc=(self.yc + 0.5) * sx - 0.5,
                    c=self.c * sy / sx, d=self.d * sy / sx, e=self.e,
                    fov_deg=self.fov_deg, refine_steps=self.refine_steps)
