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


def erp_angular_distance(mask, cell_rows: int = 128):
    """Angle (degrees, on the sphere) from every ERP pixel of ``mask`` ``(H, W)`` to the nearest True pixel.

    A pixel distance in the ERP overstates angles toward the poles (a row there is a small circle), so a
    pixel near the zenith may look 90° from a measurement a few degrees away across the pole. This works
    on the sphere: the mask is pooled (any True) to about ``cell_rows`` rows, and for each pair of cell
    rows the nearest True column (columns wrap) gives the great-circle angle exactly. The result is the
    cells' angle, repeated over their pixels: within one cell's diagonal of the pixels' own (1.4° x 1.4°
    cells for 128 rows). ``inf`` everywhere when nothing is True. Returns float32 ``(H, W)`` numpy.
    """
    import numpy as np

    mask = np.asarray(mask, bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got {mask.shape}")
    h, w = mask.shape
    if not mask.any():
        return np.full((h, w), np.inf, np.float32)
    f = max(1, h // max(1, int(cell_rows)))
    hc, wc = -(-h // f), -(-w // f)
    padded = np.zeros((hc * f, wc * f), bool)
    padded[:h, :w] = mask
    cells = padded.reshape(hc, f, wc, f).any(axis=(1, 3))
    # per cell row: circular column distance to its nearest True cell (wc where the row has none)
    cols = np.arange(3 * wc)
    tiled = np.concatenate([cells] * 3, axis=1)
    last = np.maximum.accumulate(np.where(tiled, cols, -3 * wc), axis=1)[:, wc:2 * wc]
    nxt = np.minimum.accumulate(np.where(tiled, cols, 6 * wc)[:, ::-1], axis=1)[:, ::-1][:, wc:2 * wc]
    here = np.arange(wc, 2 * wc)
    gap_cols = np.minimum(np.minimum(here - last, nxt - here), wc // 2 + 1)
    dlon = np.minimum(gap_cols * (f * 2 * np.pi / w), np.pi)
    lat = np.pi / 2 - (np.arange(hc) * f + f / 2.0) * (np.pi / h)
    lat = np.clip(lat, -np.pi / 2, np.pi / 2)
    s, c = np.sin(lat).astype(np.float32), np.cos(lat).astype(np.float32)
    # cos(angle) from target row i to the nearest True cell of source row j, in column k: (hc_i, hc_j, wc);
    # source rows without a True cell take no part (-2 is below any cosine)
    cc = c[:, None] * np.cos(dlon).astype(np.float32)
    cos_d = s[:, None, None] * s[None, :, None] + c[:, None, None] * cc[None]
    cos_d = np.where(cells.any(axis=1)[None, :, None], cos_d, np.float32(-2))
    angle = np.degrees(np.arccos(np.clip(cos_d.max(axis=1), -1.0, 1.0))).astype(np.float32)
    angle[cells] = 0.0  # exactly (float32 arccos near 1 is coarse)
    return np.repeat(np.repeat(angle, f, axis=0), f, axis=1)[:h, :w]
