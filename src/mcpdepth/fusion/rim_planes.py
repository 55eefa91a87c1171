"""Rim planes: a plain segment's plane from the matches along its edges, where its interior's matches scatter.

A window matcher finds no texture on a painted wall, and one pair's matches there are noise; but where the wall
meets the ceiling, the floor or another wall, the crease is an intensity edge with texture for the window, and
the range is continuous across it: those matches lie on the wall. A plane through the rim's matches all around
a segment is interpolated between its creases, not extrapolated (docs/results.md section ab). At an occluding
edge the rim's matches are the occluder's; they fit no plane with the rest of the rim, and the rival test
refuses a rim that does not pick one.

Where the rim runs along one side only (a fisheye's ceiling, cut off by its lens's field of view) no plane
with three degrees of freedom is fixed by it; but a ceiling is level, and among level planes about the
scene's up (one degree of freedom) its creases pick one (:func:`level_rim_planes`, docs/results.md
section an). A wall seen by a tilted camera, its creases along two sides, is vertical, and among vertical planes
(two degrees of freedom) they pick one as well (:func:`vertical_rim_planes`, section as).
"""

from __future__ import annotations

import numpy as np

from ..geometry.erp import ERP
from .planes import (_best_plane, _check_shapes, _edge_rays, _edge_share, _flat_rays, _log_ratio,
                     _open_plain_segments, _perpendicular_basis, _plane_fill, _probe_rays, _rim_matches,
                     _scoring_pixels, _segment_ransac, _segment_rng, _within_hull)
from .upright import _is_level, _refit_upright, _seen_around_foot, _unit, _upright_candidates

__all__ = ["level_rim_planes", "rim_planes", "vertical_rim_planes"]


def _rim_data(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, plane: np.ndarray,
              accepted: np.ndarray, plain: np.ndarray, rim: int):
    """The rim passes' flat inputs, checked: ``(plain, rays, plane out, accepted out, rim data, interior data,
    inverse range, edge rays)``; the data are measured pixels within ``rim`` px of their segment's edge, or
    farther inside, and a rim pixel's ray is its nearest edge pixel's (the matcher took the edge's disparity)."""
    depth = np.asarray(depth, np.float32)
    measured = np.asarray(measured, bool)
    _check_shapes(depth, measured, labels, grid)
    if rim < 1:
        raise ValueError(f"rim must be at least 1 px, got {rim}")
    rays = _flat_rays(grid)
    out, acc = np.asarray(plane, np.float32).ravel().copy(), np.asarray(accepted, bool).ravel().copy()
    on_rim, inside, inv = _rim_matches(depth, measured, labels, rim)
    return np.asarray(plain, bool).ravel(), rays, out, acc, on_rim, inside, inv, _edge_rays(labels, rays, rim)


def _open_rim_segments(labels: np.ndarray, acc: np.ndarray, plain: np.ndarray, data: np.ndarray, min_inliers: int,
                       seed: int, sky: np.ndarray | None, max_sky_edge: float):
    """The level and vertical rim passes' segments: :func:`~mcpdepth.fusion.planes._open_plain_segments`' ``(its
    pixels, its rim data)``, but those with more than ``max_sky_edge`` of their edge against ``sky`` (when given),
    each with its RANSAC generator (:func:`~mcpdepth.fusion.planes._segment_rng`)."""
    against_sky = None if sky is None else _edge_share(labels, sky, "sky") > max_sky_edge
    for idx, di in _open_plain_segments(labels, acc, plain, data, min_inliers):
        if against_sky is None or not against_sky[labels.ravel()[idx[0]]]:
            yield idx, di, _segment_rng(seed, labels, idx)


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
    labels = np.asarray(labels)
    plain, rays, out, acc, data, inside, inv, edge_rays = _rim_data(depth, measured, labels, grid, plane, accepted,
                                                                    plain, rim)
    for idx, di in _open_plain_segments(labels, acc, plain, data, min_inliers):
        rng = _segment_rng(seed, labels, idx)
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


def level_rim_planes(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, plane: np.ndarray,
                     accepted: np.ndarray, plain: np.ndarray, up: np.ndarray, rim: int = 3, tolerance: float = 0.05,
                     own_tolerance: float = 0.1, min_inliers: int = 50, min_inlier_fraction: float = 0.5,
                     hypotheses: int = 400, max_samples: int = 4000, seed: int = 4, max_rival: float = 0.9,
                     distinct: float = 0.1, min_front: float = 0.9, foot_deg: float = 10.0, hull_margin: float = 0.1,
                     check_interior: bool = True, max_through: float = 1.0, sky: np.ndarray | None = None,
                     max_sky_edge: float = 0.05, above: np.ndarray | None = None,
                     above_deg: float = 45.0) -> tuple[np.ndarray, np.ndarray]:
    """A plane pass over the plain segments the others left without one: a level plane about ``up`` through
    their rim's matches.

    Args:
        depth, measured, labels, grid, plane, accepted, plain, rim: as for :func:`rim_planes`.
        up: ``(3,)`` the scene's up direction in ``grid``'s camera frame
            (:func:`~mcpdepth.fusion.upright.scene_up`; any length, any sign).
        tolerance, min_inliers: RANSAC's inlier tolerance (log range) and the rim inliers the plane needs.
        own_tolerance, min_inlier_fraction: this share of the rim's matches must lie within ``own_tolerance``
            of the plane: the rim is the plane's crease where the matcher saw it; the rest are the edges of what
            stands in front of the ceiling.
        hypotheses, max_samples, seed: level candidates (one rim pixel each), scoring pixels, RANSAC's seed.
        max_rival, distinct: a level plane more than ``distinct`` (log range) from the best one that scores
            ``max_rival`` times as well: the rim does not pick one, no plane.
        min_front: at least this share of the segment's pixels must look toward the plane (above the camera's
            horizon for a ceiling, below for a floor): a wall measured only along its top crease is not the
            ceiling's plane.
        foot_deg: the segment must reach within this of the plane's foot (the camera's perpendicular on it: a
            ceiling's zenith, a floor's nadir): a level surface seen around it, where no vertical one can stand.
            A small plain object whose top edge happens to be level is left to the other rules.
        hull_margin: the plane fills the segment's pixels inside its inliers' convex hull grown by this share,
            and those nearer than all its inliers (toward the plane's foot, a ceiling's zenith).
        check_interior, max_through: with ``check_interior``, the segment's measured pixels farther inside
            than ``rim`` that lie more than ``own_tolerance`` behind the plane (seen through it) may number at
            most ``max_through`` times its rim inliers: the creases are the evidence for the plane, what is
            measured through it the evidence against (on a plain interior the pairs can agree on one wrong
            disparity). Pass False where the interior's matches are one pair's unchecked guesses.
        sky, max_sky_edge: with ``sky`` ``(H, W)`` bool (the pixels the pairs saw past their reach), a segment
            with more than ``max_sky_edge`` of its edge against it gets no plane: a ceiling meets no sky, but
            the strip of a far facade seen above a nearer roof does, and its rim carries the roof's range.
        above, above_deg: with ``above`` ``(3,)`` (the image's up; any length), only planes whose foot lies
            within ``above_deg`` of it: ceilings. A plain floor's rim runs along what stands on it.

    Returns:
        ``(plane_range, accepted)`` as :func:`~mcpdepth.fusion.planes.segment_planes`.
    """
    labels = np.asarray(labels)
    plain, rays, out, acc, data, inside, inv, edge_rays = _rim_data(depth, measured, labels, grid, plane, accepted,
                                                                    plain, rim)
    up = _unit(up, "up")
    above = None if above is None else _unit(above, "above")
    height = edge_rays @ up  # each rim pixel's ray on its edge, along up
    for idx, di, rng in _open_rim_segments(labels, acc, plain, data, min_inliers, seed, sky, max_sky_edge):
        di = di[np.abs(height[di]) > 1e-3]  # a ray along the horizon meets no level plane
        s, y = height[di], inv[di]
        if len(y) < min_inliers:
            continue
        coef = y / s  # the plane a . ray = 1 / range with a = coef * up through each rim pixel
        candidates = coef[rng.integers(0, len(coef), hypotheses)]
        score = _scoring_pixels(len(y), max_samples, rng)
        q = candidates[:, None] * s[score][None]  # (k, n) the candidates' inverse ranges on the scoring pixels
        votes = ((q > 0) & (np.abs(_log_ratio(q, y[score][None])) < tolerance)).sum(1)
        best = int(votes.argmax())
        apart = (np.sign(candidates) != np.sign(candidates[best])) | (
            np.abs(np.log(np.abs(candidates) / abs(candidates[best]))) > distinct)
        if (apart & (votes >= max_rival * votes[best])).any():
            continue
        q = candidates[best] * s
        off = np.where(q > 0, np.abs(_log_ratio(q, y)), np.inf)
        inliers = off < tolerance
        if inliers.sum() < min_inliers or (off < own_tolerance).mean() < min_inlier_fraction:
            continue
        c = float(np.linalg.lstsq(s[inliers, None], y[inliers], rcond=None)[0][0])  # refit its one parameter
        p = rays[idx] @ (c * up)
        if (p > 0).mean() < min_front or not _seen_around_foot(rays[idx], np.sign(c) * up, foot_deg, above,
                                                                above_deg):
            continue
        own = idx[inside[idx]]
        if check_interior and len(own):
            q_own = rays[own] @ (c * up)
            through = (q_own > 0) & (_log_ratio(q_own, inv[own]) > own_tolerance)
            if through.sum() > max_through * inliers.sum():
                continue
        edge = edge_rays[di[inliers]]
        hull = _within_hull(edge / np.linalg.norm(edge, axis=1, keepdims=True), rays[idx], hull_margin)
        fill = (p > 0) & (hull | (p >= (c * s[inliers]).max()))
        out[idx[fill]] = 1.0 / p[fill]
        acc[idx] = True
    return out.reshape(grid.shape), acc.reshape(grid.shape)


def vertical_rim_planes(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, plane: np.ndarray,
                        accepted: np.ndarray, plain: np.ndarray, up: np.ndarray, rim: int = 3,
                        tolerance: float = 0.05, own_tolerance: float = 0.1, min_inliers: int = 50,
                        min_inlier_fraction: float = 0.7, hypotheses: int = 400, max_samples: int = 4000,
                        seed: int = 5, max_rival: float = 0.9, probes: int = 256, min_front: float = 0.9,
                        extent: float = 0.0, hull_margin: float = 0.1, check_interior: bool = True,
                        max_through: float = 1.0, sky: np.ndarray | None = None, max_sky_edge: float = 0.05
                        ) -> tuple[np.ndarray, np.ndarray]:
    """A plane pass over the plain segments the others left without one: a vertical plane about ``up`` through
    their rim's matches.

    Args:
        depth, measured, labels, grid, plane, accepted, plain, rim, up, tolerance, own_tolerance, min_inliers,
            min_inlier_fraction, hypotheses, max_samples, seed, min_front, check_interior, max_through, sky,
            max_sky_edge: as for :func:`level_rim_planes`, but for ``min_inlier_fraction`` (higher: a
            vertical plane is fixed by one level crease, and half the rim on one crease would fix it about any
            up), ``min_front`` (the share of the segment's pixels in front of the plane) and ``max_through``: the
            interior's measured pixels seen through the plane may number this many times its rim inliers and the
            interior's pixels on it together. A plain
            wall's interior matches run far as often as not (docs/results.md section ak), and a third of them
            behind the plane is no evidence of another surface; a majority is.
        max_rival, probes: as for :func:`~mcpdepth.fusion.planes.segment_planes`: a vertical plane that differs
            from the best over the segment and scores ``max_rival`` times as well, no plane (a rim along one
            straight crease fits every plane turned about it).
        extent, hull_margin: the plane fills as :func:`~mcpdepth.fusion.upright.upright_planes`' vertical ones
            (:func:`~mcpdepth.fusion.planes._plane_fill` over its inliers on their edge rays).

    Returns:
        ``(plane_range, accepted)`` as :func:`~mcpdepth.fusion.planes.segment_planes`.
    """
    labels = np.asarray(labels)
    plain, rays, out, acc, data, inside, inv, edge_rays = _rim_data(depth, measured, labels, grid, plane, accepted,
                                                                    plain, rim)
    up = _unit(up, "up")
    across = _perpendicular_basis(up)  # (3, 2): the normals of vertical planes
    for idx, di, rng in _open_rim_segments(labels, acc, plain, data, min_inliers, seed, sky, max_sky_edge):
        x, y = edge_rays[di], inv[di]
        candidates = _upright_candidates(x, y, up, across, rng, hypotheses)
        candidates = candidates[~_is_level(candidates, up)]
        if not len(candidates):
            continue
        best = _best_plane(x, y, candidates, _scoring_pixels(len(x), max_samples, rng), tolerance,
                           probe=_probe_rays(rays, idx, probes), max_rival=max_rival)
        if best is None:
            continue
        q = x @ best
        off = np.where(q > 0, np.abs(_log_ratio(q, y)), np.inf)
        inliers = off < tolerance
        if inliers.sum() < min_inliers or (off < own_tolerance).mean() < min_inlier_fraction:
            continue
        best = _refit_upright(x, y, inliers, False, up, across)
        p = rays[idx] @ best
        if (p > 0).mean() < min_front:
            continue
        own = idx[inside[idx]]
        if check_interior and len(own):  # measured through the plane more often than on it: another surface's
            q_own = rays[own] @ best
            off_own = np.where(q_own > 0, _log_ratio(q_own, inv[own]), np.inf)
            support = inliers.sum() + (np.abs(off_own) < own_tolerance).sum()
            if (off_own > own_tolerance).sum() > max_through * support:
                continue
        fill = _plane_fill(p, y[inliers], x[inliers], rays[idx], extent, hull_margin)  # in front of the camera too
        out[idx[fill]] = 1.0 / p[fill]
        acc[idx] = True
    return out.reshape(grid.shape), acc.reshape(grid.shape)
