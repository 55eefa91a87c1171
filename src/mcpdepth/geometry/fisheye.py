"""Fisheye projections: equidistant and OpenCV's fisheye model (Kannala–Brandt), camera frame x right, y down, z forward.

For a ray at angle ``theta`` from the optical axis (+z), the distorted angle is
``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`` (``k = 0``: equidistant,
``r = f theta``). With ``(a, b) = theta_d (x, y) / sqrt(x^2 + y^2)`` the pixel is, in index coordinates
(pixel centers at integers, as OpenCV's ``cv2.fisheye``): ``u = fx (a + alpha b) + cx``, ``v = fy b + cy``.

The lens' field of view ``fov_deg`` (full angle, may exceed 180°) bounds the valid rays; it is also cut
where ``theta_d`` stops increasing, since past that point the polynomial no longer maps rays one to one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .backend import Array, stack, to_float, xp_of
from .base import Projection, inside

#: Newton steps to invert theta_d(theta); the map is smooth and monotonic, so this converges to ~1e-12 rad
_NEWTON_STEPS = 8


@dataclass(frozen=True)
class KannalaBrandt(Projection):
    """OpenCV fisheye camera (``cv2.fisheye``): focal lengths ``fx, fy`` and center ``cx, cy`` in pixels,
    distortion ``k = (k1, k2, k3, k4)``, skew ``alpha`` (``K[0, 1] = fx * alpha``), full FoV ``fov_deg`` (degrees)."""

    fx: float = 1.0
    fy: float = 1.0
    cx: float = 0.0
    cy: float = 0.0
    k: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    alpha: float = 0.0
    fov_deg: float = 180.0

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "k", tuple(float(c) for c in self.k))
        if len(self.k) != 4:
            raise ValueError(f"{type(self).__name__}: k must hold 4 coefficients, got {len(self.k)}")
        if not (self.fx > 0 and self.fy > 0 and math.isfinite(self.fx) and math.isfinite(self.fy)):
            raise ValueError(f"{type(self).__name__}: focal lengths must be positive, got {self.fx}, {self.fy}")
        if not 0 < self.fov_deg <= 360:
            raise ValueError(f"{type(self).__name__}: fov_deg must be in (0, 360], got {self.fov_deg}")

    @property
    def _theta_d_coeffs(self) -> tuple[float, ...]:
        """theta_d as a polynomial in theta (ascending powers): theta + k1 theta^3 + ..."""
        k1, k2, k3, k4 = self.k
        return (0.0, 1.0, 0.0, k1, 0.0, k2, 0.0, k3, 0.0, k4)

    def theta_d(self, theta: Array) -> Array:
        """Distorted angle (radians) of angle ``theta`` from the optical axis (radians), same shape."""
        t2 = theta * theta
        k1, k2, k3, k4 = self.k
        return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    @cached_property
    def max_theta(self) -> float:
        """Largest valid angle from the axis (radians): half the FoV, or where theta_d stops increasing."""
        limit = min(math.radians(self.fov_deg) / 2, math.pi)
        t = np.linspace(0.0, limit, 4097)
        slope = np.polynomial.polynomial.polyval(t, np.polynomial.polynomial.polyder(self._theta_d_coeffs))
        bad = np.nonzero(slope <= 0)[0]
        return float(t[bad[0] - 1]) if bad.size else limit

    def _solve_theta(self, r_d: Array) -> Array:
        """Inverse of :meth:`theta_d` on ``[0, max_theta]`` (Newton, started at the equidistant guess)."""
        xp = xp_of(r_d)
        hi = self.max_theta
        theta = xp.clip(r_d, 0.0, hi)
        k1, k2, k3, k4 = self.k
        for _ in range(_NEWTON_STEPS):
            t2 = theta * theta
            f = self.theta_d(theta) - r_d
            df = 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            theta = xp.clip(theta - f / xp.where(df > 1e-9, df, xp.ones_like(df)), 0.0, hi)
        return theta

    def pixel_to_ray(self, u: Array, v: Array) -> tuple[Array, Array]:
        xp = xp_of(u, v)
        u, v = to_float(u), to_float(v)
        b = (v - self.cy) / self.fy
        a = (u - self.cx) / self.fx - self.alpha * b
        r_d = xp.sqrt(a * a + b * b)
        theta = self._solve_theta(r_d)
        safe = xp.where(r_d > 1e-15, r_d, xp.ones_like(r_d))
        s = xp.sin(theta) / safe
        rays = stack(xp, [a * s, b * s, xp.cos(theta)])
        in_fov = r_d <= self.theta_d(self.max_theta) * (1 + 1e-12)
        return rays, in_fov & inside(xp, u, v, self.height, self.width, None)

    def ray_to_pixel(self, rays: Array) -> tuple[Array, Array, Array]:
        xp = xp_of(rays)
        x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
        rho = xp.sqrt(x * x + y * y)
        theta = xp.arctan2(rho, z)
        safe = xp.where(rho > 1e-15, rho, xp.ones_like(rho))
        s = self.theta_d(xp.clip(theta, 0.0, self.max_theta)) / safe
        a, b = x * s, y * s
        u = self.fx * (a + self.alpha * b) + self.cx
        v = self.fy * b + self.cy
        n2 = rho * rho + z * z
        ok = (n2 > 0) & xp.isfinite(n2) & (theta <= self.max_theta)
        return u, v, ok & inside(xp, u, v, self.height, self.width, None)

    def scaled(self, height: int, width: int) -> "KannalaBrandt":
        """The same lens for the image resized to ``height`` x ``width`` (pixel centers map as OpenCV's resize)."""
        sx, sy = width / self.width, height / self.height
        return type(self)(height=height, width=width, fx=self.fx * sx, fy=self.fy * sy,
                          cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5,
                          k=self.k, alpha=self.alpha, fov_deg=self.fov_deg)


@dataclass(frozen=True)
class Equidistant(KannalaBrandt):
    """Equidistant fisheye ``r = f theta`` (``k = 0``); ``fx, fy, cx, cy`` in pixels, ``fov_deg`` full FoV."""

    def __post_init__(self):
        super().__post_init__()
        if any(self.k):
            raise ValueError("Equidistant: k must be zero (use KannalaBrandt for a distorted lens)")

    def _solve_theta(self, r_d: Array) -> Array:
        return xp_of(r_d).clip(r_d, 0.0, self.max_theta)
