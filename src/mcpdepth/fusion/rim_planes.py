"""Rim planes: a plain segment's plane from the matches along its edges, where its interior's matches scatter.

A window matcher finds no texture on a painted wall, and one pair's matches there are noise; but where the wall
meets the ceiling, the floor or another wall, the crease is an intensity edge with texture for the window, and
the range is continuous across it: those matches lie on the wall. A plane through the rim's matches all around
a segment is interpolated between its creases, not extrapolated (docs/results.md section ab). At an occluding
edge the rim's matches are the occluder's; they fit no plane with the rest of the rim, and the rival test
refuses a rim that does not pick one.
"""

from __future__ import annotations

import numpy as np

from ..geometry.erp import ERP
from .planes import (_check_shapes, _edge_rays, _flat_rays, _log_ratio, _open_plain_segments, _segment_ransac,
                     _within_hull, segment_interior)

__all__ = ["rim_planes"]


def rim_planes(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, plane: np.ndarray,
               accepted: np.ndarray, plain: np.ndarray, rim: int = 3, tolerance: float = 0.05, min_inliers: int = 50,
               min_hull_share: float = 0.8, hull_margin: float = 0.1, hypotheses: int = 400, max_samples: int = 4000,
               seed: int = 3, max_rival: float = 0.9, probes: int = 256, check_interior: bool = True,
               own_tolerance: float = 0.1, max_behind: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """A plane pass over the plain segments the others left without one, from their rim's matches.

    Args:
        depth: ``(H, W)`` range (m, 0 = unknown) in ``grid``.
        measured: ``(H, W)`` bool, the pixels whose range is a measurement.
        labels: ``(H, W)`` int segment labels (:func:`~mcpdepth.fusion.planes.segment_image`).
        grid: the ERP grid of all of them.
        plane, accepted: the earlier passes' ``(H, W)`` plane range (m) and accepted segments (returned with the
            new planes added).
        plain: ``(H, W)`` bool, the segments this pass may give a plane
            (:func:`~mcpdepth.fusion.planes.plain_segments`).
        rim: the data are a segment's measured pixels within this many px of its edge, each on the ray of its
            nearest edge pixel (the window matcher took the edge's disparity).
        tolerance, min_inliers: RANSAC's inlier tolerance (log range) and the rim inliers a plane needs.
        min_hull_share, hull_margin: the inliers' convex hull on the sphere, grown by ``hull_margin`` of its
            size, must hold this share of the segment's pixels, and the plane fills only the pixels inside it:
            a plane through one edge is free to turn about it.
        hypotheses, max_samples, seed: RANSAC's 3-pixel samples, scoring pixels and seed (deterministic).
        max_rival, probes: as for :func:`~mcpdepth.fusion.planes.segment_planes` (a rival plane scoring this
            well: no plane).
        check_interior, own_tolerance, max_behind: with ``check_interior``, a segment with at least
            ``min_inliers`` measured pixels farther inside may have at most this share of them more than
            ``own_tolerance`` (log range) behind the plane: it would hide them. Cross-checked measurements seen
            through the rim's plane say it is another surface's (a segment that joins a building to the one
            behind it); on a plain surface they also scatter to both sides of the right plane, so only a
            majority on one side refuses it. Pass False where they are one pair's unchecked matches: on a
            plain interior those are noise.

    Returns:
        ``(plane_range, accepted)`` as :func:`~mcpdepth.fusion.planes.segment_planes`. Unlike the other passes
        the plane is not held to ``extent`` of its inliers' ranges: they surround it, and a ceiling's zenith
        lies nearer than any of its creases.
    """
    depth = np.asarray(depth, np.float32)
    measured = np.asarray(measured, bool)
    labels = np.asarray(labels)
    _check_shapes(depth, measured, labels, grid)
    if rim < 1:
        raise ValueError(f"rim must be at least 1 px, got {rim}")
    plain = np.asarray(plain, bool).ravel()
    rays = _flat_rays(grid)
    out, acc = np.asarray(plane, np.float32).ravel().copy(), np.asarray(accepted, bool).ravel().copy()
    flat_depth = depth.ravel()
    known = measured.ravel() & (flat_depth > 0) & np.isfinite(flat_depth)
    on_rim = (~segment_interior(labels, rim)).ravel()
    data, inside = known & on_rim, known & ~on_rim
    inv = np.where(known, 1.0 / np.where(known, flat_depth, 1.0), 0.0)
    edge_rays = _edge_rays(labels, rays, rim)
    rng = np.random.default_rng(seed)
    for idx, di in _open_plain_segments(labels, acc, plain, data, min_inliers):
        x, y = edge_rays[di], inv[di]
        fit = _segment_ransac(x, y, rng, rays, idx, hypotheses, max_samples, tolerance, probes, max_rival)
        if fit is None:
            continue
        best, inliers = fit
        if inliers.sum() < min_inliers:
            continue
        support = x[inliers] / np.linalg.norm(x[inliers], axis=1, keepdims=True)
        hull = _within_hull(support, rays[idx], hull_margin)
        if hull.mean() < min_hull_share:
            continue
        best, *_ = np.linalg.lstsq(x[inliers], y[inliers], rcond=None)  # refit on all the inliers
        own = idx[inside[idx]]
        if check_interior and len(own) >= min_inliers:
            q = rays[own] @ best  # inverse range: a measurement behind the plane has a smaller one
            if ((q > 0) & (_log_ratio(q, inv[own]) > own_tolerance)).mean() > max_behind:
                continue
        p = rays[idx] @ best
        fill = hull & (p > 0)
        out[idx[fill]] = 1.0 / p[fill]
        acc[idx] = True
    return out.reshape(grid.shape), acc.reshape(grid.shape)
