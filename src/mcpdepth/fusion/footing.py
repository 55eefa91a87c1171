"""Footing bounds: nothing stands beyond the floor it stands on.

A surface whose lower edge borders the floor (or the ground; the ceiling likewise for its upper edge) is on the
camera's side of that floor: the ray just past the edge meets the floor behind the surface's edge, or at it where
the surface stands there. So the floor's horizontal distance along that edge bounds the surface's, and for an
upright surface (a wall, a facade, a pillar) every pixel above the edge in the same azimuth about the scene's up.
The floor is textured and measured where a plain wall is not, and a plain wall's or facade's matches come out far
where its own texture gives the matcher nothing (docs/results.md section ak): this bound holds them.

Only the farthest level planes count as the floor (and as the ceiling): a table top in front of a wall hides the
wall's foot, and its edge is nearer than the wall. Two surfaces in one segment, a tall building seen above a low one
in front of it, break the bound's premise; up each column a measured pixel well beyond the bound ends it.
"""

from __future__ import annotations

import numpy as np

from ..geometry.erp import ERP
from .planes import _check_shapes, _flat_rays, _plane_coefficients, _segment_share
from .skyline import upright_resampling
from .upright import _solid_angle, _unit

__all__ = ["footing_bounds"]


def footing_bounds(depth: np.ndarray, measured: np.ndarray, plane: np.ndarray, accepted: np.ndarray,
                   labels: np.ndarray, grid: ERP, where: np.ndarray, up: np.ndarray, level_deg: float = 5.0,
                   floor_share: float = 0.1, min_floor_sr: float = 0.05, floor_tolerance: float = 0.05,
                   reach: int = 4, thin: float = 8.0, bin_deg: float = 1.0, spread_bins: int = 1,
                   violation: float = 1.25, fill: np.ndarray | None = None, fill_floor_tolerance: float = 0.15
                   ) -> np.ndarray:
    """``(H, W)`` float32 range bound (m) at the ``where`` pixels of segments that border the floor or the ceiling.

    Args:
        depth, measured: ``(H, W)`` fused range (m, 0 = unknown) and its measured pixels: measured points at the
            floor's height are floor pixels (a floor split into segments without a plane), and a measured pixel
            beyond the bound ends it up its column.
        plane, accepted: the plane passes' ``(H, W)`` plane range (m, 0 = none) and accepted segments; the floor is
            read from them.
        labels: ``(H, W)`` int segment labels ``0..n-1``; grid: their ERP grid.
        where: ``(H, W)`` bool, the pixels to bound; their segments' edges are searched.
        up: ``(3,)`` the scene's up (any length, any sign).
        level_deg: a plane whose normal lies within this of ``up`` is level.
        floor_share, min_floor_sr: on each side of the camera, the farthest level plane of at least
            ``min_floor_sr`` steradians gives the floor's (or the ceiling's) height; level planes within
            ``floor_share`` of that height are the floor too.
        floor_tolerance: a measured point within this (relative) of the floor's height is a floor pixel.
        reach, thin: the floor must lie at most ``reach`` rows past the segment's edge, through segments at most
            ``thin`` px thick on average (the blend that JPEG and antialiasing leave along the edge); the foot is
            taken midway between the edge pixel and the first floor pixel.
        bin_deg, spread_bins: the floor's horizontal distance along the edge is kept per azimuth bin (the farthest
            of the bin's edge pixels) and bounds the segment in that bin and ``spread_bins`` to either side (the
            farthest of them: an inside corner between two bins is not cut).
        violation: up each column from the edge, a measured pixel more than this factor beyond the bound ends the
            bound there and above it, within the segment.
        fill, fill_floor_tolerance: ``(H, W)`` range (m) the bound is for, or None: a segment of which half the
            ``where`` pixels are filled at the floor's (or the ceiling's) height, within ``fill_floor_tolerance``, is
            taken for floor and not bounded (a plain patch of floor beyond its edge with the textured floor is not
            upright; a too far wall's fills cross the floor's height in one band only).

    Returns:
        ``(H, W)`` float32 range (m): the farthest the pixel's surface can be if it is upright (up to the foot's
        half-row uncertainty); 0 where no floor edge bounds it.
    """
    plane, accepted, labels = np.asarray(plane, np.float32), np.asarray(accepted, bool), np.asarray(labels)
    _check_shapes(plane, accepted, labels, grid)
    where = np.asarray(where, bool)
    if where.shape != grid.shape:
        raise ValueError(f"where must be the grid's {grid.shape}, got {where.shape}")
    if not (0 < level_deg < 90 and 0 <= floor_share < 1 and reach >= 1 and thin > 0 and bin_deg > 0
            and spread_bins >= 0 and violation >= 1 and min_floor_sr >= 0 and fill_floor_tolerance >= 0):
        raise ValueError(f"need 0 < level_deg < 90, 0 <= floor_share < 1, reach >= 1, thin > 0, bin_deg > 0, "
                         f"spread_bins >= 0, violation >= 1, min_floor_sr >= 0 and fill_floor_tolerance >= 0, got "
                         f"{level_deg}, {floor_share}, {reach}, {thin}, {bin_deg}, {spread_bins}, {violation}, "
                         f"{min_floor_sr}, {fill_floor_tolerance}")
    h, w = grid.shape
    out = np.zeros((h, w), np.float32)
    up = _unit(up, "up")
    floor_label, heights = _floor_segments(plane, accepted, labels, grid, up, level_deg, floor_share, min_floor_sr)
    if not floor_label.any() or not where.any():
        return out
    forward, backward = upright_resampling(grid, up)

    def upright(x: np.ndarray) -> np.ndarray:
        return np.asarray(x).ravel()[forward].reshape(h, w)

    lab, pl, udepth, umeasured = upright(labels), upright(plane), upright(depth), upright(measured)
    lat = (0.5 - (np.arange(h) + 0.5) / h) * np.pi  # the upright twin's rows are elevations about up
    # the floor's (or ceiling's) height on each side: its pixels are those segments' and the measured points there
    level = np.where(lat > 0, heights[0], heights[1])[:, None]  # (H, 1), 0 where that side has none
    height = udepth * np.abs(np.sin(lat))[:, None]
    floor = (floor_label[lab] & (pl > 0)) | (umeasured & (np.abs(height / np.maximum(level, 1e-9) - 1)
                                                          < floor_tolerance))
    floor &= level > 0
    abs_lat = np.abs(lat)
    n = int(labels.max()) + 1
    size = np.bincount(labels.ravel(), minlength=n)
    columns = np.bincount(np.unique(lab * w + np.arange(w)) // w, minlength=n)
    passable = (size / np.maximum(columns, 1) <= thin)[lab] & ~floor
    bounded = np.zeros(n, bool)
    bounded[labels.ravel()[np.flatnonzero(where.ravel())]] = True
    bins = int(round(360.0 / bin_deg))
    col_bin = (np.arange(w) * bins) // w
    bound = np.zeros((h, w))
    for rows in (np.arange(h // 2, h), np.arange(h // 2 - 1, -1, -1)):  # down to the floor, up to the ceiling
        best = np.zeros(n * bins)
        # the edge pixels: the next row outward belongs to another segment, the floor within reach past it
        for i, y in enumerate(rows[:-1]):
            first = _floor_within(floor, passable, rows[i + 1:i + 1 + reach])
            edge = (lab[y] != lab[rows[i + 1]]) & bounded[lab[y]] & ~floor[y] & (first >= 0) & (level[y, 0] > 0)
            if edge.any():
                # the foot: midway between the edge pixel and the first floor pixel, across the blend that the
                # optics and the segmentation leave between them (an edge right above the floor: half a row)
                foot = 0.5 * (abs_lat[y] + abs_lat[rows[i + 1 + first[edge]]])
                distance = level[y, 0] / np.maximum(np.tan(foot), 1e-9)
                np.maximum.at(best, lab[y][edge] * bins + col_bin[edge], distance)
        best = best.reshape(n, bins)
        if spread_bins:
            best = np.max([np.roll(best, k, axis=1) for k in range(-spread_bins, spread_bins + 1)], axis=0)
        limit = best[lab, col_bin[None, :]] / np.cos(lat)[:, None]
        # up the column from the edge, a measured pixel beyond the bound ends it: a farther surface above a nearer
        # one in the same segment (a tall building behind a low one), or one that is not upright
        beyond = umeasured & (limit > 0) & (udepth > violation * limit)
        blocked = beyond.copy()
        inward = np.arange(h - 2, -1, -1) if rows[0] < rows[-1] else np.arange(1, h)
        step = 1 if rows[0] < rows[-1] else -1
        for y in inward:
            prev = y + step
            blocked[y] |= (lab[y] == lab[prev]) & blocked[prev]
        bound = np.maximum(bound, np.where(blocked, 0.0, limit))
    bound = np.where(bounded[lab], bound, 0.0)
    if fill is not None:  # a segment filled mostly at the floor's height is floor: not upright, not bounded
        on_floor = (level > 0) & (np.abs(upright(fill) * np.abs(np.sin(lat))[:, None] / np.maximum(level, 1e-9) - 1)
                                  < fill_floor_tolerance)
        mine = upright(where)
        floor_like = _segment_share(lab[mine], on_floor[mine], n) >= 0.5
        bound = np.where(floor_like[lab], 0.0, bound)
    return np.where(where, bound.ravel()[backward].reshape(h, w), 0.0).astype(np.float32)


def _floor_within(floor: np.ndarray, passable: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Per column: the index into ``rows`` of the first floor pixel reached through passable pixels (-1: none)."""
    out = np.full(floor.shape[1], -1)
    open_ = np.ones(floor.shape[1], bool)
    for k, y in enumerate(rows):
        out[open_ & floor[y]] = k
        open_ &= ~floor[y] & passable[y]
        if not open_.any():
            break
    return out


def _floor_segments(plane: np.ndarray, accepted: np.ndarray, labels: np.ndarray, grid: ERP, up: np.ndarray,
                    level_deg: float, floor_share: float, min_solid_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` bool: the segments whose accepted plane is level and at the floor's (or the ceiling's) height; and
    ``(2,)`` those heights (m) above and below the camera along ``up`` (0 = none)."""
    n = int(labels.max()) + 1
    out = np.zeros(n, bool)
    heights = np.zeros(2)
    coefficients = _plane_coefficients(plane, accepted, labels, _flat_rays(grid))
    if not coefficients:
        return out, heights
    segments = np.array(sorted(coefficients))
    a = np.stack([coefficients[s] for s in segments])
    norm = np.linalg.norm(a, axis=1)
    cosine = (a @ up) / np.maximum(norm, 1e-12)
    level = np.abs(cosine) > np.cos(np.radians(level_deg))
    height = 1.0 / np.maximum(norm, 1e-12)  # the plane a.X = 1 lies 1 / |a| from the camera
    weight = _solid_angle(labels)[segments]
    for i, side in enumerate((1.0, -1.0)):
        mine = level & (np.sign(cosine) == side)
        if not mine.any():
            continue
        # the farthest well-supported level plane: a box top near the camera may span more of the view
        supported = mine & (weight >= min_solid_angle)
        if not supported.any():
            continue
        ref = height[supported].max()
        out[segments[mine & (np.abs(height / ref - 1) <= floor_share)]] = True
        heights[i] = ref
    return out, heights
