"""Skyline extrusions: a plain facade under the sky, read from its roof line.

Against the sky a building is the nearer surface, so a window matcher's matches along its roof line are its
own; inside a plain facade they are not: the matcher's path costs carry in the ranges of whatever stands
beside and in front of it (occluders are nearer), and the facade's plane or local fit comes out too near by
up to 2x (docs/results.md section ai). A facade is vertical, so its roof line's horizontal distance in each
azimuth (about the scene's up) fixes every pixel below it: the range there is that distance over the cosine
of the pixel's elevation.

The roof line is found in an *upright* resampling of the panorama, whose rows run level about the scene's up
(a tilted or upside-down rig included): a plain segment's pixel is on its roof line when the pixel above it
belongs to another segment, and the sky lies at most ``reach`` rows above through thin segments only (the
blend of roof and sky that JPEG and antialiasing leave). Its range is the median of the fused ranges from
``above`` rows above it (the matcher spreads the roof's range into the sky) to ``below`` rows under it.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..geometry.erp import ERP
from .extrusion import _azimuth, _bin, _bin_medians, _extrude
from .planes import _check_shapes, _flat_rays, _perpendicular_basis, _segment_pixels
from .upright import _unit

__all__ = ["skyline_extrusions", "upright_resampling"]


def upright_resampling(grid: ERP, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(forward, backward)`` flat pixel indices between ``grid`` and its upright twin (nearest neighbour).

    The upright twin is the same ERP grid turned so that ``up`` ``(3,)`` (unit, in ``grid``'s camera frame) is its
    image up (-y): ``x.ravel()[forward]`` is ``x`` ``(H, W)`` resampled upright, and ``u.ravel()[backward]`` an
    upright ``u`` resampled back. Both are identities when ``up`` is within 0.5 degrees of the image's up (a
    row or so at the working sizes, where resampling would shift more than it corrects).
    """
    h, w = grid.shape
    if np.dot(up, [0.0, -1.0, 0.0]) > np.cos(np.radians(0.5)):
        same = np.arange(h * w)
        return same, same
    down = -np.asarray(up, np.float64)
    right = np.cross(down, [0.0, 0.0, 1.0] if abs(down[2]) < 0.9 else [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    basis = np.stack([right, down, np.cross(right, down)], axis=1)  # upright frame -> camera frame, right-handed
    rays = _flat_rays(grid)

    def nearest(r: np.ndarray) -> np.ndarray:
        u, v, _ = grid.ray_to_pixel(r)
        return np.clip(np.rint(v).astype(np.int64), 0, h - 1) * w + np.mod(np.rint(u).astype(np.int64), w)

    return nearest(rays @ basis.T), nearest(rays @ basis)


def skyline_extrusions(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP,
                       plain: np.ndarray, sky: np.ndarray, up: np.ndarray, reach: int = 12, thin: float = 8.0,
                       above: int = 3, below: int = 1, level: float = 0.15, level_share: float = 0.6,
                       min_roof: int = 10, bin_deg: float = 1.0, max_gap_deg: float = 10.0, min_bin_data: int = 2,
                       stop: float = 1.15, max_range: float = 0.0) -> np.ndarray:
    """``(H, W)`` float32 range (m) of the plain segments' pixels below a roof line against the sky; 0 elsewhere.

    Args:
        depth: ``(H, W)`` fused range (m, 0 = unknown); measured: ``(H, W)`` bool, its cross-checked pixels.
        labels: ``(H, W)`` int segment labels ``0..n-1``; grid: their ERP grid.
        plain: ``(H, W)`` bool, the plain segments' pixels (only they are extruded).
        sky: ``(H, W)`` bool, the pixels that see the sky (:func:`~mcpdepth.fusion.far.far_segments`).
        up: ``(3,)`` the scene's up (any length, any sign: the side the sky is on is taken).
        reach, thin: the sky must lie at most ``reach`` rows above a roof pixel, through segments at most ``thin``
            px thick on average (pixels over the columns they span).
        above, below: the roof range is the median of the known ranges from ``above`` rows above the roof pixel
            to ``below`` rows under it.
        level, level_share: a roof line is level: at least ``level_share`` of a segment's roof pixels must lie
            within ``level`` (relative) of their median height, and only those are used (a sphere's top, a
            pillar's cap and stray pixels are not a facade's roof).
        min_roof: a segment needs this many of them.
        bin_deg, max_gap_deg, min_bin_data: azimuth bins of one horizontal distance each (the median of at least
            ``min_bin_data`` roof pixels); between bins with data at most ``max_gap_deg`` apart the facade is the
            vertical plane through both (:func:`~mcpdepth.fusion.extrusion.vertical_extrusions`' rule).
        stop: down each column a measured pixel more than this factor nearer than the extrusion ends it there:
            another surface in front (0 = no stop).
        max_range: a segment whose roof pixels lie farther than this (m), in the median, is not extruded: there
            the pairs' disparity is a pixel or two, and the roof of a tall building near the camera, high above
            it, gives its distance poorly (0 = no limit).

    Returns:
        ``(H, W)`` float32 range (m), 0 where no roof line reaches.
    """
    depth = np.asarray(depth, np.float32)
    measured, labels = np.asarray(measured, bool), np.asarray(labels)
    _check_shapes(depth, measured, labels, grid)
    plain, sky = np.asarray(plain, bool), np.asarray(sky, bool)
    if plain.shape != grid.shape or sky.shape != grid.shape:
        raise ValueError(f"plain and sky must be the grid's {grid.shape}, got {plain.shape} and {sky.shape}")
    if not (reach >= 1 and above >= 0 and below >= 0 and 0 < level and 0 < level_share <= 1 and stop >= 0):
        raise ValueError(f"need reach >= 1, above, below >= 0, level > 0, 0 < level_share <= 1 and stop >= 0, got "
                         f"{reach}, {above}, {below}, {level}, {level_share}, {stop}")
    h, w = grid.shape
    out = np.zeros(labels.size)
    if not sky.any() or not plain.any():
        return out.reshape(h, w).astype(np.float32)
    up = _unit(up, "up")
    rays = _flat_rays(grid)
    if (rays[sky.ravel()] @ up).mean() < 0:  # the sky is up
        up = -up
    forward, backward = upright_resampling(grid, up)

    def upright(x: np.ndarray) -> np.ndarray:
        return np.asarray(x).ravel()[forward].reshape(h, w)

    lab, rng, sk = upright(labels), upright(depth), upright(sky)
    roof, roof_range = _roof_line(lab, rng, sk, upright(plain), reach, thin, above, below)
    roof_pixels = forward[roof.ravel()]  # the camera pixels they were read from
    roof_range = roof_range[roof]
    roof_labels = labels.ravel()[roof_pixels]
    across = _perpendicular_basis(up)
    bins = int(round(360.0 / bin_deg))
    width = 2 * np.pi / bins
    n = int(labels.max()) + 1
    order = np.argsort(roof_labels, kind="stable")
    starts = np.searchsorted(roof_labels[order], np.arange(n + 1))
    flat_plain = plain.ravel()
    for s, idx in enumerate(_segment_pixels(labels)):
        mine = order[starts[s]:starts[s + 1]]
        if len(idx) == 0 or not flat_plain[idx[0]] or len(mine) < min_roof:
            continue
        if max_range > 0 and np.median(roof_range[mine]) > max_range:
            continue
        x = rays[roof_pixels[mine]]
        sine = x @ up
        height = sine * roof_range[mine]
        median = np.median(height)
        if median <= 0:  # a roof line below the camera: a kerb, a step, not a facade's top
            continue
        on_level = np.abs(height / median - 1) < level
        if on_level.mean() < level_share or on_level.sum() < min_roof:
            continue
        horizontal = np.sqrt(np.maximum(1.0 - sine[on_level] ** 2, 1e-12)) * roof_range[mine][on_level]
        known, log_distance = _bin_medians(_bin(_azimuth(x[on_level], across), width, bins), np.log(horizontal),
                                           bins, min_bin_data)
        if not known.any():
            continue
        s_el = rays[idx] @ up
        e = _extrude(_azimuth(rays[idx], across), s_el, known, np.exp(log_distance), width,
                     int(round(max_gap_deg / bin_deg)))
        out[idx] = np.where(s_el * e <= 1.02 * height[on_level].max(), e, 0.0)  # the roof line and below
    out = out.reshape(h, w)
    if stop > 0:  # down from the roof: the first measured pixel well in front of the facade ends the column
        ext = upright(out)
        front = upright(measured) & (rng > 0) & (rng * stop < ext)
        blocked = np.zeros((h, w), bool)
        for y in range(1, h):
            blocked[y] = (lab[y] == lab[y - 1]) & (blocked[y - 1] | front[y - 1])
        out = np.where(blocked.ravel()[backward].reshape(h, w), 0.0, out)
    return out.astype(np.float32)


def _roof_line(labels: np.ndarray, depth: np.ndarray, sky: np.ndarray, plain: np.ndarray, reach: int, thin: float,
               above: int, below: int) -> tuple[np.ndarray, np.ndarray]:
    """On upright ``(H, W)`` arrays: the plain segments' roof pixels (bool) and their ranges (m, 0 elsewhere)."""
    h, w = labels.shape
    n = int(labels.max()) + 1
    size = np.bincount(labels.ravel(), minlength=n)
    columns = np.bincount(np.unique(labels * w + np.arange(w)) // w, minlength=n)  # the columns each spans
    passable = (size / np.maximum(columns, 1) <= thin)[labels] & ~sky  # the blend between a roof and the sky
    far = np.iinfo(np.int64).max // 2
    rows = np.full((h, w), far, np.int64)  # rows of passable pixels between each pixel and the sky above it
    for y in range(1, h):
        rows[y] = np.where(sky[y - 1], 0, np.where(passable[y - 1], rows[y - 1] + 1, far))
    top = np.zeros((h, w), bool)
    top[1:] = labels[1:] != labels[:-1]
    roof = plain & top & ~sky & (rows <= reach)
    ys, xs = np.nonzero(roof)
    window = ys[:, None] + np.arange(-above, below + 1)[None, :]  # rows y - above .. y + below
    inside = (window >= 0) & (window < h)
    values = np.where(inside, depth[np.clip(window, 0, h - 1), xs[:, None]], 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows: no range
        values = np.nanmedian(np.where(values > 0, values, np.nan), axis=1)
    ranges = np.zeros((h, w))
    ranges[ys, xs] = np.where(np.isfinite(values), values, 0.0)
    roof &= ranges > 0
    return roof, ranges
