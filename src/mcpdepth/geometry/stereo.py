"""Pair geometry: cylindrical and Cassini disparity <-> range, range <-> z-depth, cylinder -> Cassini.

All maps are in the pair frame of :mod:`.cassini` (x on the baseline, from L toward R), for the left
camera L. Disparity is positive; a point seen at column u in L is seen at u - d in R.
Range means the Euclidean distance from L's center (``shared/spec/conventions.md``).
Invalid inputs (d <= 0, non-finite) give range 0; functions accept numpy or torch, shape ``(..., H, W)``.
"""

from __future__ import annotations

import math

import numpy as np

from .backend import Array, xp_of, to_float, as_like
from .cassini import Cassini
from .cylindrical import Cylindrical


def _columns(like: Array, width: int) -> Array:
    xp = xp_of(like)
    u = np.arange(width, dtype=np.float64)
    return as_like(u, like) if xp is not np else u


def _safe_positive(xp, d: Array) -> tuple[Array, Array]:
    ok = xp.isfinite(d) & (d > 0)
    return xp.where(ok, d, xp.ones_like(d)), ok


def cylindrical_disparity_to_range(disp: Array, cyl: Cylindrical, baseline: float) -> Array:
    """Range from L (m) of a cylindrical disparity map ``(..., H, W)`` in pixels: ``r = (R B / d) / cos(phi_L)``."""
    xp = xp_of(disp)
    disp = to_float(disp)
    d, ok = _safe_positive(xp, disp)
    tan_l = cyl.column_to_tan_phi(_columns(disp, disp.shape[-1]))
    r = (cyl.radius * baseline / d) * xp.sqrt(1.0 + tan_l * tan_l)
    return xp.where(ok, r, xp.zeros_like(r))


def range_to_cylindrical_disparity(rng: Array, cyl: Cylindrical, baseline: float) -> Array:
    """Inverse of :func:`cylindrical_disparity_to_range`: ``d = R B / rho`` with ``rho = r cos(phi_L)``."""
    xp = xp_of(rng)
    rng = to_float(rng)
    r, ok = _safe_positive(xp, rng)
    tan_l = cyl.column_to_tan_phi(_columns(rng, rng.shape[-1]))
    d = cyl.radius * baseline * xp.sqrt(1.0 + tan_l * tan_l) / r
    return xp.where(ok, d, xp.zeros_like(d))


def cassini_disparity_to_range(disp: Array, cas: Cassini, baseline: float) -> Array:
    """Range from L of an angular Cassini disparity map: ``r = B cos(phi_R) / sin(phi_L - phi_R)``."""
    xp = xp_of(disp)
    disp = to_float(disp)
    d, ok = _safe_positive(xp, disp)
    phi_l = cas.column_to_phi(_columns(disp, disp.shape[-1]))
    delta = d * (math.pi / cas.width)
    phi_r = phi_l - delta
    r = baseline * xp.cos(phi_r) / xp.sin(delta)
    ok = ok & (delta < math.pi) & (r > 0)
    return xp.where(ok, r, xp.zeros_like(r))


def range_to_cassini_disparity(rng: Array, cas: Cassini, baseline: float) -> Array:
    """Inverse of :func:`cassini_disparity_to_range` (pixels, ``(phi_L - phi_R) W / π``)."""
    xp = xp_of(rng)
    rng = to_float(rng)
    r, ok = _safe_positive(xp, rng)
    phi_l = cas.column_to_phi(_columns(rng, rng.shape[-1]))
    along, perp = r * xp.sin(phi_l), r * xp.cos(phi_l)
    phi_r = xp.arctan2(along - baseline, perp)
    d = (phi_l - phi_r) * (cas.width / math.pi)
    return xp.where(ok, d, xp.zeros_like(d))


def range_to_zdepth(rng: Array, rays: Array) -> Array:
    """z-depth (along the camera's +z) of range ``(...)`` along unit ``rays`` ``(..., 3)``."""
    return rng * rays[..., 2]


def zdepth_to_range(z: Array, rays: Array) -> Array:
    """Range of z-depth ``(...)`` along unit ``rays``; 0 where the ray does not point forward."""
    xp = xp_of(z, rays)
    rz = rays[..., 2]
    ok = rz > 1e-9
    return xp.where(ok, z / xp.where(ok, rz, xp.ones_like(rz)), xp.zeros_like(z))


def _take_columns(disp: Array, idx: np.ndarray) -> Array:
    """``disp[..., idx]`` for numpy or torch (``np.take`` is ~10x faster than fancy indexing on the last axis)."""
    if isinstance(disp, np.ndarray):
        return np.take(disp, idx, axis=-1)
    import torch

    return disp.index_select(-1, torch.as_tensor(idx, device=disp.device))


def cylindrical_to_cassini_disparity(disp: Array, cyl: Cylindrical, cas: Cassini) -> Array:
    """Convert a cylindrical disparity map ``(..., H, W_cyl)`` into the Cassini domain ``(..., H, W_cas)``.

    Each Cassini pixel takes the disparity of the nearest cylindrical pixel on the same epipolar row
    (never blended across edges), then its angular disparity ``(phi_L - phi_R) W_cas / π`` with
    ``tan phi_R = tan phi_L - d / R``. Columns outside the cylinder's FoV and invalid disparities are 0.
    The two images must have the same number of rows.
    """
    if disp.shape[-2] != cyl.height or cas.height != cyl.height:
        raise ValueError(f"row counts differ: disparity {disp.shape[-2]}, cylinder {cyl.height}, Cassini {cas.height}")
    if disp.shape[-1] != cyl.width:
        raise ValueError(f"disparity has {disp.shape[-1]} columns but the cylinder {cyl.width}")
    xp = xp_of(disp)
    disp = to_float(disp)
    phi_l = cas.column_to_phi(np.arange(cas.width, dtype=np.float64))
    u_cyl = np.floor(cyl.tan_phi_to_column(np.tan(phi_l)) + 0.5)
    inside = (u_cyl >= 0) & (u_cyl <= cyl.width - 1)
    idx = np.clip(u_cyl, 0, cyl.width - 1).astype(np.int64)
    d = _take_columns(disp, idx)
    tan_l = np.tan(phi_l)
    tan_l, phi_l_a, inside_a = (as_like(a, d) for a in (tan_l, phi_l, inside.astype(np.float64)))
    phi_r = xp.arctan(tan_l - d / cyl.radius)
    out = (phi_l_a - phi_r) * (cas.width / math.pi)
    ok = (inside_a > 0) & xp.isfinite(d) & (d > 0)
    return xp.where(ok, out, xp.zeros_like(out))


def cassini_to_cylindrical_disparity(disp: Array, cas: Cassini, cyl: Cylindrical) -> Array:
    """Convert an angular Cassini disparity map ``(..., H, W_cas)`` into the cylinder's ``(..., H, W_cyl)``.

    The inverse of :func:`cylindrical_to_cassini_disparity`: each cylinder pixel takes the disparity of the
    nearest Cassini pixel on the same row (never blended), and the cylindrical disparity of that pixel's
    point, ``R (tan phi_L - tan phi_R)`` with ``phi_R = phi_L - d π / W_cas`` at the Cassini column's
    ``phi_L`` (this is ``R B / rho``, the same for every column that sees the point). Invalid disparities
    and points the right camera would see at ``phi_R <= -π/2`` are 0.
    """
    if disp.shape[-2] != cas.height or cas.height != cyl.height:
        raise ValueError(f"row counts differ: disparity {disp.shape[-2]}, Cassini {cas.height}, cylinder {cyl.height}")
    if disp.shape[-1] != cas.width:
        raise ValueError(f"disparity has {disp.shape[-1]} columns but the Cassini image {cas.width}")
    xp = xp_of(disp)
    disp = to_float(disp)
    tan_cyl = cyl.column_to_tan_phi(np.arange(cyl.width, dtype=np.float64))
    # every cylinder column lies inside the Cassini image (it spans phi in (-pi/2, pi/2))
    idx = np.clip(np.floor(cas.phi_to_column(np.arctan(tan_cyl)) + 0.5), 0, cas.width - 1).astype(np.int64)
    phi_l = cas.column_to_phi(idx.astype(np.float64))
    d = _take_columns(disp, idx)
    phi_l_a = as_like(phi_l, d)
    phi_r = phi_l_a - d * (math.pi / cas.width)
    ok = (d > 0) & (phi_r > -math.pi / 2)  # False for NaN; d = +inf gives phi_r = -inf
    safe = xp.where(ok, phi_r, xp.zeros_like(phi_r))
    out = cyl.radius * (xp.tan(phi_l_a) - xp.tan(safe))
    return xp.where(ok, out, xp.zeros_like(out))
