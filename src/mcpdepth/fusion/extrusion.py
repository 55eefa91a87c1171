"""Vertical extrusions: a plain segment's range read column by column from its own matches, about the scene's up.

Walls, facades, pillars and the sides of furniture are vertical extrusions: along any vertical half-plane
through the camera (one azimuth about the scene's up) such a surface lies at one horizontal distance, whatever
the elevation. A plain segment whose matches lie only along its rim (a facade's roof line, a wall's corners)
fits no one plane when it holds two faces or a bend, and the local fits extrapolate its rim inward by up to 2x;
its matches still give the horizontal distance in every azimuth they reach, and the extrusion carries it down the
column (docs/results.md section ag). Between the azimuths with matches the surface is taken as the vertical plane
through the two nearest ones: exact on a box's face, a chord on a curved one.

A level surface (a ceiling, a floor) lies on one side of the horizon only, so a segment must reach well above and
below it to be taken as an extrusion, and its matches in a column must agree on one horizontal distance where
they span a range of elevations.
"""

from __future__ import annotations

import numpy as np

from ..geometry.erp import ERP
from .planes import _check_shapes, _flat_rays, _perpendicular_basis, _plane_data, _segment_pixels
from .upright import _unit

__all__ = ["vertical_extrusions"]


def vertical_extrusions(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, where: np.ndarray,
                        plain: np.ndarray, up: np.ndarray, bin_deg: float = 1.0, max_gap_deg: float = 10.0,
                        min_bin_data: int = 3, horizon_deg: float = 3.0, min_span_share: float = 0.3,
                        spread_deg: float = 5.0, tolerance: float = 0.1, min_agreement: float = 0.6,
                        min_data: int = 30, margin: int = 3, lateral_rim_deg: float = 0.0) -> np.ndarray:
    """``(H, W)`` float32 range (m) at the ``where`` pixels of plain segments taken as vertical extrusions; 0 elsewhere.

    Args:
        depth: ``(H, W)`` range (m, 0 = unknown); measured: ``(H, W)`` bool, the pixels whose range is data.
        labels: ``(H, W)`` int segment labels ``0..n-1``; grid: their ERP grid.
        where: ``(H, W)`` bool, the pixels to fill (those no plane took); a segment's data count all the same.
        plain: ``(H, W)`` bool, the plain segments' pixels (only they are extruded).
        up: ``(3,)`` the scene's up direction in ``grid``'s camera frame (any length, any sign).
        bin_deg: the azimuth bins (degrees about ``up``) that hold one horizontal distance each: the median of
            their data, where they have ``min_bin_data`` data pixels or more.
        max_gap_deg: a pixel between two bins with data at most this far apart takes the vertical plane through
            their points; a pixel farther from data, or beyond the outermost bins with data, gets nothing.
        horizon_deg, min_span_share: the segment must have pixels more than ``horizon_deg`` above and below the
            horizon in at least ``min_span_share`` of the bins it occupies (a level surface has them on one side).
        spread_deg, tolerance, min_agreement: in the bins whose data span ``spread_deg`` of elevation or more, at
            least ``min_agreement`` of the data must lie within ``tolerance`` (log) of their bin's distance.
        min_data, margin: a segment needs this many data pixels, ``margin`` px or more inside it.
        lateral_rim_deg: matches with another segment within this angle to either side, horizontally about
            ``up``, are not used: beside a side edge a window matcher takes the neighbour's range, while along a
            top or bottom edge (a roof line against the sky) the matches are the surface's own (0 = all used).

    Returns:
        ``(H, W)`` float32 range (m), 0 where nothing was extruded.
    """
    depth = np.asarray(depth, np.float32)
    measured = np.asarray(measured, bool)
    labels = np.asarray(labels)
    _check_shapes(depth, measured, labels, grid)
    if not (bin_deg > 0 and bin_deg <= max_gap_deg < 180 and min_bin_data >= 1):
        # two azimuths 180 degrees apart or more fix no vertical plane between them
        raise ValueError(f"need bin_deg > 0, bin_deg <= max_gap_deg < 180 and min_bin_data >= 1, got {bin_deg}, "
                         f"{max_gap_deg}, {min_bin_data}")
    if np.shape(where) != grid.shape or np.shape(plain) != grid.shape:
        raise ValueError(f"where and plain must be the grid's {grid.shape}, got {np.shape(where)} and "
                         f"{np.shape(plain)}")
    up = _unit(up, "up")
    rays = _flat_rays(grid)
    across = _perpendicular_basis(up)
    out = np.zeros(labels.size)
    data, inv = _plane_data(depth, measured, labels, margin)
    if lateral_rim_deg > 0:  # beside a segment's side edge a window matcher takes the neighbour's range
        di = np.flatnonzero(data)
        data[di[_beside_side_edge(labels, grid, rays[di], di, up, lateral_rim_deg)]] = False
    plain, where = np.asarray(plain, bool).ravel(), np.asarray(where, bool).ravel()
    bins = int(round(360.0 / bin_deg))
    width = 2 * np.pi / bins
    horizon = np.sin(np.radians(horizon_deg))
    for idx in _segment_pixels(labels):
        if len(idx) == 0 or not plain[idx[0]] or not where[idx].any():
            continue
        di = idx[data[idx]]
        if len(di) < min_data:
            continue
        s = rays[idx] @ up  # sine of the elevation
        phi = _azimuth(rays[idx], across)
        b = _bin(phi, width, bins)
        above = np.bincount(b[s > horizon], minlength=bins) > 0
        below = np.bincount(b[s < -horizon], minlength=bins) > 0
        occupied = np.bincount(b, minlength=bins) > 0
        if (above & below).sum() < min_span_share * occupied.sum():
            continue
        x = rays[di]
        xs = x @ up
        rho = np.log(np.sqrt(np.maximum(1.0 - xs ** 2, 1e-12)) / inv[di])  # log horizontal distance
        db = _bin(_azimuth(x, across), width, bins)
        known, median = _bin_medians(db, rho, bins, min_bin_data)
        if not known.any():
            continue
        # where a bin's data span a range of elevations, they must agree on one distance (a level surface's do not)
        lo = np.full(bins, np.inf)
        hi = np.full(bins, -np.inf)
        np.minimum.at(lo, db, xs)
        np.maximum.at(hi, db, xs)
        spread = known & (np.arcsin(np.clip(hi, -1, 1)) - np.arcsin(np.clip(lo, -1, 1)) >= np.radians(spread_deg))
        tested = spread[db]
        if tested.sum() >= min_data and (np.abs(rho - median[db])[tested] < tolerance).mean() < min_agreement:
            continue
        out[idx] = _extrude(phi, s, known, np.exp(median), width, int(round(max_gap_deg / bin_deg)))
    return np.where(where, out, 0.0).reshape(grid.shape).astype(np.float32)


def _beside_side_edge(labels: np.ndarray, grid: ERP, rays: np.ndarray, idx: np.ndarray, up: np.ndarray,
                      rim_deg: float, samples: int = 6) -> np.ndarray:
    """Which of the pixels ``idx`` (flat; their ``rays`` ``(n, 3)``) have another segment within ``rim_deg``
    to either side horizontally (about ``up``, at their own elevation): beside a side edge, not a top or a
    bottom one (a roof line's matches are the facade's own)."""
    side = np.cross(up, rays)
    side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
    own = labels.ravel()[idx]
    out = np.zeros(len(idx), bool)
    for angle in np.radians(rim_deg) * np.arange(1, samples + 1) / samples:
        for sign in (1.0, -1.0):
            q = np.cos(angle) * rays + sign * np.sin(angle) * side
            u, v, _ = grid.ray_to_pixel(q)
            col = np.round(u).astype(np.int64) % grid.width
            row = np.clip(np.round(v).astype(np.int64), 0, grid.height - 1)
            out |= labels[row, col] != own
    return out


def _azimuth(rays: np.ndarray, across: np.ndarray) -> np.ndarray:
    """Each ray's azimuth about up, in [-pi, pi] (``across`` ``(3, 2)``: the horizontal basis)."""
    h = rays @ across
    return np.arctan2(h[:, 1], h[:, 0])


def _bin(phi: np.ndarray, width: float, bins: int) -> np.ndarray:
    """The azimuth bin (``width`` radians, ``bins`` of them) of each azimuth ``phi``."""
    return (np.floor((phi + np.pi) / width).astype(np.int64)) % bins


def _bin_medians(b: np.ndarray, v: np.ndarray, bins: int, min_count: int) -> tuple[np.ndarray, np.ndarray]:
    """``(known, median)`` ``(bins,)``: the bins with ``min_count`` values or more and the (upper) median of each."""
    order = np.lexsort((v, b))
    count = np.bincount(b, minlength=bins)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    known = count >= min_count
    median = np.zeros(bins)
    median[known] = v[order][start[known] + count[known] // 2]
    return known, median


def _extrude(phi: np.ndarray, s: np.ndarray, known: np.ndarray, rho: np.ndarray, width: float,
             max_gap: int) -> np.ndarray:
    """The range on the rays at azimuths ``phi`` ``(n,)`` and elevation sines ``s`` of the vertical surface through
    the known bins' centres at horizontal distances ``rho`` (bins,): the vertical plane through the two known
    centres on either side, where they are at most ``max_gap`` bins apart (less than 180 degrees); 0 elsewhere."""
    k = np.flatnonzero(known)
    centre = (k + 0.5) * width - np.pi
    # known centres around the circle once more on either side, so that every azimuth has a left and a right one
    c = np.concatenate([centre - 2 * np.pi, centre, centre + 2 * np.pi])
    r = np.concatenate([rho[k]] * 3)
    right = np.clip(np.searchsorted(c, phi), 1, len(c) - 1)
    left = right - 1
    gap = c[right] - c[left]
    ok = gap <= max_gap * width + 1e-9
    # within half a bin of a known centre whose other side is open: that bin's distance
    alone = ~ok & (np.minimum(phi - c[left], c[right] - phi) <= 0.5 * width)
    near = np.where(phi - c[left] <= c[right] - phi, left, right)
    # the vertical plane through both points: 1 / rho(phi) = a . (cos phi, sin phi), two equations in a
    ul = np.stack([np.cos(c[left]), np.sin(c[left])], -1)
    ur = np.stack([np.cos(c[right]), np.sin(c[right])], -1)
    det = np.where(ok, ul[:, 0] * ur[:, 1] - ul[:, 1] * ur[:, 0], 1.0)  # sin(gap): > 0 where the gap is used
    il, ir = 1.0 / r[left], 1.0 / r[right]
    a0 = (il * ur[:, 1] - ir * ul[:, 1]) / det
    a1 = (ir * ul[:, 0] - il * ur[:, 0]) / det
    inv_rho = a0 * np.cos(phi) + a1 * np.sin(phi)
    inv_rho = np.where(alone, 1.0 / r[near], inv_rho)
    ok |= alone
    cos_el = np.sqrt(np.maximum(1.0 - s ** 2, 1e-12))
    ok &= inv_rho > 0
    return np.where(ok, 1.0 / (cos_el * np.where(ok, inv_rho, 1.0)), 0.0)  # range = distance / cos(elevation)
