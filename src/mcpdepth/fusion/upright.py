"""Upright planes: a plain segment's plane held level or vertical, about the scene's up direction.

Built surfaces stand on gravity: floors, ceilings and table tops are level, walls and facades vertical. A
plain segment with few, scattered matches does not pick one of the planes with three degrees of freedom
(:func:`~mcpdepth.fusion.planes.segment_planes` refuses it, or accepts a tilted one), but among level planes
(one degree of freedom) or vertical ones (two) its data often pick one clearly (docs/results.md section aa).
The up direction is read from the planes the scene's measurements did fix (:func:`scene_up`); a rig may be
mounted at any angle, but where the planes leave a choice, a prior direction (the pipeline's: the reference
camera's image up, as 360° cameras are mostly held upright) decides. A scene whose planes share no such
direction gets no upright planes.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..geometry.erp import ERP
from .contradicted import contradicted_plane_fills
from .planes import (_best_plane, _check_shapes, _crease_contradicts, _crease_data, _edge_rays, _edge_share,
                     _flat_rays, _log_ratio, _open_plain_segments, _perpendicular_basis, _plane_coefficients,
                     _plane_data, _plane_fill, _probe_rays, _scoring_pixels, _segment_pixels, _segment_rng,
                     _segment_share)

__all__ = ["scene_up", "upright_planes", "unmeasured_upright_planes", "plane_band", "level_plane_reach",
           "vertical_plane_reach"]


def _solid_angle(labels: np.ndarray) -> np.ndarray:
    """Each segment's solid angle (sr) in the ERP grid of ``labels`` ``(H, W)``: ERP pixels crowd at the poles."""
    h, w = labels.shape
    lat = (0.5 - (np.arange(h) + 0.5) / h) * np.pi
    pixel = np.cos(lat) * (np.pi / h) * (2 * np.pi / w)
    return np.bincount(labels.ravel(), weights=np.repeat(pixel, w), minlength=int(labels.max()) + 1)


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    """``v`` ``(3,)`` as a float64 unit vector; a ValueError naming ``name`` if it is not a finite non-zero 3-vector."""
    v = np.asarray(v, np.float64)
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) < 1e-9:
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {v!r}")
    return v / np.linalg.norm(v)


def scene_up(plane: np.ndarray, accepted: np.ndarray, labels: np.ndarray, grid: ERP, angle_deg: float = 5.0,
             min_share: float = 0.5, candidates: int = 16, prior: np.ndarray | None = None,
             prior_deg: float = 10.0, prior_share: float = 0.4) -> np.ndarray | None:
    """The scene's up direction ``(3,)`` (unit, in ``grid``'s camera frame; its sign is arbitrary) from the
    segments' accepted planes, or None when they do not share one.

    Args:
        plane, accepted: :func:`~mcpdepth.fusion.planes.segment_planes`' (or a later pass's) ``(H, W)`` plane
            range (m) and accepted segments.
        labels: ``(H, W)`` segment labels; grid: their ERP grid.
        angle_deg: a plane is level when its normal lies within this of up, vertical when within this of
            perpendicular to it.
        min_share: at least this share of the planes' solid angle must be level or vertical.
        candidates: the largest this many planes propose directions: their normals and the cross products of
            pairs of them (the line two walls share).
        prior, prior_deg, prior_share: with ``prior`` ``(3,)`` (any length, any sign), a proposal within
            ``prior_deg`` of it wins when its planes have at least ``prior_share`` of the best one's level solid
            angle: a room with a plain, planeless ceiling and two large walls facing each other has more level
            area about the walls' axis than about its floor's (docs/results.md section ae).

    The direction chosen is the one with the most solid angle of level planes, refined on all the level and
    vertical ones (least squares). Floors, ground and ceilings fill most of a panorama's sphere, so among a
    room's three box axes the vertical one wins; counting ERP pixels instead would let the poles decide. It
    needs at least one level plane.
    """
    plane, accepted, labels = np.asarray(plane, np.float32), np.asarray(accepted, bool), np.asarray(labels)
    _check_shapes(plane, accepted, labels, grid)
    coefficients = _plane_coefficients(plane, accepted, labels, _flat_rays(grid))
    if not coefficients:
        return None
    segments = np.array(sorted(coefficients))
    normals = np.stack([coefficients[s] / np.linalg.norm(coefficients[s]) for s in segments])
    weight = _solid_angle(labels)[segments]
    big = normals[np.argsort(-weight)[:candidates]]
    cross = np.cross(big[:, None], big[None]).reshape(-1, 3)
    length = np.linalg.norm(cross, axis=1)
    apart = length > np.sin(np.radians(20.0))  # two walls at least 20 degrees apart fix the line they share
    proposals = np.concatenate([big, cross[apart] / length[apart, None]])
    sin_t, cos_t = np.sin(np.radians(angle_deg)), np.cos(np.radians(angle_deg))
    cosine = np.abs(proposals @ normals.T)
    level_area = (cosine > cos_t) @ weight
    if level_area.max() <= 0:
        return None
    best = int(level_area.argmax())
    if prior is not None:
        prior = _unit(prior, "prior")
        near = np.abs(proposals @ prior) > np.cos(np.radians(prior_deg))
        near &= level_area >= prior_share * level_area[best]
        if near.any():
            best = int(np.flatnonzero(near)[level_area[near].argmax()])
    up = proposals[best]
    for _ in range(3):  # least squares on the planes level or vertical about the current estimate
        c = np.abs(normals @ up)
        level, vertical = c > cos_t, c < sin_t
        m = np.einsum("i,ij,ik->jk", weight * vertical, normals, normals)
        m += np.einsum("i,jk->jk", weight * level, np.eye(3)) - np.einsum("i,ij,ik->jk", weight * level, normals,
                                                                             normals)
        up = np.linalg.eigh(m)[1][:, 0]
    c = np.abs(normals @ up)
    if not (c > cos_t).any() or weight[(c > cos_t) | (c < sin_t)].sum() < min_share * weight.sum():
        return None
    return up


def _seen_around_foot(rays: np.ndarray, foot: np.ndarray, foot_deg: float, above: np.ndarray | None,
                      above_deg: float) -> bool:
    """Whether a segment (its unit ``rays`` ``(m, 3)``) reaches within ``foot_deg`` of its level plane's foot
    (``foot``, the unit direction of the camera's perpendicular on it) and, with ``above`` (a unit vector), that
    foot lies within ``above_deg`` of it: a ceiling seen around its zenith, where no vertical face can stand."""
    if (rays @ foot).max() < np.cos(np.radians(foot_deg)):
        return False
    return above is None or foot @ above >= np.cos(np.radians(above_deg))


def _upright_candidates(x: np.ndarray, y: np.ndarray, up: np.ndarray, across: np.ndarray, rng: np.random.Generator,
                        hypotheses: int) -> np.ndarray:
    """``(k, 3)`` plane candidates ``a`` (inverse range ``a . ray``) through data rays ``x`` ``(n, 3)`` with inverse
    ranges ``y`` ``(n,)``: up to ``hypotheses`` level ones (``a`` along ``up``, from one pixel each) and up to
    ``hypotheses`` vertical ones (``a`` in the plane of ``across`` ``(3, 2)``, from two pixels each)."""
    one = rng.integers(0, len(x), hypotheses)
    one = one[np.abs(x[one] @ up) > 1e-6]  # a ray along the horizon meets no level plane
    level = (y[one] / (x[one] @ up))[:, None] * up[None]
    two = rng.integers(0, len(x), (hypotheses, 2))
    m = x[two] @ across  # (k, 2, 2)
    ok = np.abs(np.linalg.det(m)) > 1e-4  # two rays far enough apart in azimuth to fix a vertical plane
    vertical = np.linalg.solve(m[ok], y[two][ok][..., None])[..., 0] @ across.T
    return np.concatenate([level, vertical])


def _is_level(a: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Whether planes ``a`` (``(3,)`` or ``(k, 3)``, inverse range ``a . ray``) are level rather than vertical about
    the unit ``up``: their normals lie within 60 degrees of it (upright candidates are one or the other)."""
    return np.abs(a @ up) > 0.5 * np.linalg.norm(a, axis=-1)


def _refit_upright(x: np.ndarray, y: np.ndarray, inliers: np.ndarray, level: bool, up: np.ndarray,
                   across: np.ndarray) -> np.ndarray:
    """The level (one parameter along ``up``) or vertical (two, in the plane of ``across`` ``(3, 2)``) plane ``a``
    ``(3,)`` fitting the ``inliers`` (bool) of data rays ``x`` ``(n, 3)`` with inverse ranges ``y`` ``(n,)``, by
    least squares."""
    if level:
        return np.linalg.lstsq((x[inliers] @ up)[:, None], y[inliers], rcond=None)[0][0] * up
    return across @ np.linalg.lstsq(x[inliers] @ across, y[inliers], rcond=None)[0]


def _other_upright_plane(x: np.ndarray, y: np.ndarray, own: np.ndarray, level: bool, up: np.ndarray,
                         across: np.ndarray, rng: np.random.Generator, hypotheses: int, max_samples: int,
                         tolerance: float, own_tolerance: float, min_inliers: int, min_share: float):
    """A second surface in a segment's data: the best upright plane through the data its plane leaves (``~own``,
    bool over rays ``x`` ``(n, 3)`` with inverse ranges ``y``) is of the other kind (vertical for a ``level``
    plane, level for a vertical one) and has ``min_inliers`` within ``tolerance`` and at least ``min_share`` times
    as many data within ``own_tolerance`` as ``own`` counts. ``(plane (3,), its inliers within tolerance, within
    own_tolerance)`` (bool over the data), else None."""
    rest = ~own
    if rest.sum() < min_inliers:
        return None
    candidates = _upright_candidates(x[rest], y[rest], up, across, rng, hypotheses)
    if not len(candidates):
        return None
    second = _best_plane(x[rest], y[rest], candidates, _scoring_pixels(int(rest.sum()), max_samples, rng), tolerance)
    if _is_level(second, up) == level:  # two walls: a corner, or a chord's echo
        return None
    q = x @ second
    inliers = rest & (q > 0) & (np.abs(_log_ratio(q, y)) < tolerance)
    if inliers.sum() < min_inliers:
        return None
    second = _refit_upright(x, y, inliers, not level, up, across)
    q = x @ second
    off = np.abs(_log_ratio(q, y))
    inliers, near = rest & (q > 0) & (off < tolerance), rest & (q > 0) & (off < own_tolerance)
    if inliers.sum() < min_inliers or near.sum() < min_share * own.sum():
        return None
    return second, inliers, near


def _nearer_first(shape: tuple[int, int], idx: np.ndarray, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """``(m,)`` bool: which of the pixels ``idx`` (flat indices into an ERP grid of ``shape``) lie nearer (in
    pixels, columns wrapping at the seam) to one of the ``first`` pixels than to any of the ``second``."""
    h, w = shape
    pad = w // 4

    def distance(pixels: np.ndarray) -> np.ndarray:
        free = np.ones(h * w, np.uint8)
        free[pixels] = 0
        free = free.reshape(h, w)
        wrapped = np.concatenate([free[:, w - pad:], free, free[:, :pad]], axis=1)
        return cv2.distanceTransform(wrapped, cv2.DIST_L2, 3)[:, pad:pad + w].ravel()[idx]

    return distance(first) <= distance(second)


def _write_band(band: np.ndarray, idx: np.ndarray, rays: np.ndarray, x: np.ndarray, y: np.ndarray,
                rivals: np.ndarray, tolerance: float, min_fit: float) -> None:
    """Write into ``band`` ``(2, H, W)`` the nearest and farthest range of the planes ``rivals`` ``(k, 3)`` at the
    segment's pixels ``idx`` (flat; their ``rays``), where one of them fits ``min_fit`` of the data (rays ``x``,
    inverse ranges ``y``) within ``tolerance`` (log range), and only where all of them are in front."""
    q = x @ rivals.T
    fit = ((q > 0) & (np.abs(_log_ratio(q, y[:, None])) < tolerance)).mean(0)
    if fit.max() < min_fit:
        return
    on = rays @ rivals.T
    front = (on > 0).all(1)
    flat = band.reshape(2, -1)
    flat[0, idx[front]] = 1.0 / on[front].max(1)
    flat[1, idx[front]] = 1.0 / on[front].min(1)


def plane_band(fit: np.ndarray, band: np.ndarray) -> np.ndarray:
    """``fit`` ``(H, W)`` range (m, 0 = none) held inside ``band`` ``(2, H, W)`` (nearest, farthest; 0 = no band).

    A plain segment's local fit extrapolates its rim's matches inward, and far from them it drifts off every plane
    the data allow (docs/results.md section ad); clamped to their envelope it stays on the family its data pick.
    """
    fit, band = np.asarray(fit, np.float32), np.asarray(band, np.float32)
    if band.shape != (2,) + fit.shape:
        raise ValueError(f"band must be (2, H, W) over fit {fit.shape}, got {band.shape}")
    inside = (fit > 0) & (band[0] > 0)
    return np.where(inside, np.clip(fit, band[0], band[1]), fit).astype(np.float32)


def upright_planes(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, plane: np.ndarray,
                   accepted: np.ndarray, plain: np.ndarray, up: np.ndarray, tolerance: float = 0.05,
                   own_tolerance: float = 0.1, min_inliers: int = 100,
                   min_inlier_fraction: float = 0.6, margin: int = 3, hypotheses: int = 400, max_samples: int = 4000,
                   seed: int = 2, extent: float = 0.0, edge_rim: int = 0, max_rival: float = 0.9, probes: int = 256,
                   hull_margin: float | None = 0.1, band: np.ndarray | None = None, band_fit: float = 0.8,
                   level_whole: bool = True, min_rim_fit: float = 0.5, min_rim_data: int = 50,
                   split_share: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A last plane pass over the plain segments the others left without one: a level or vertical plane
    about ``up``, from the segment's own data.

    Args:
        depth, measured, labels, grid, margin, extent, edge_rim, plain: as for
            :func:`~mcpdepth.fusion.planes.neighbour_planes`.
        plane, accepted: the earlier passes' output (returned with the new planes added).
        up: ``(3,)`` the scene's up direction in ``grid``'s camera frame (:func:`scene_up`; any length, any sign).
        tolerance, min_inliers: RANSAC's inlier tolerance (log range) and the inliers a plane needs (a segment
            with fewer data pixels is left alone).
        own_tolerance, min_inlier_fraction: this share of the segment's data must lie within ``own_tolerance``
            of the plane (a plain surface's matches scatter more widely than ``tolerance``).
        hypotheses, max_samples, seed: level and vertical candidates (each), scoring pixels, RANSAC seed.
        max_rival, probes: as for :func:`~mcpdepth.fusion.planes.segment_planes` (a rival plane that scores this
            well: no plane).
        hull_margin: a plane fills only the segment's pixels within its inliers' convex hull on the sphere,
            grown by this share of its size, and within about 78 degrees of the segment's mean ray (the
            gnomonic view of ``_within_hull``), or nearer than all its inliers within ``extent``
            (:func:`~mcpdepth.fusion.planes._plane_fill`; None: the whole segment). A segment that joins two
            faces of a building fits one face, and the plane must not reach across the corner onto the other.
        band, band_fit: with ``band``, a ``(2, H, W)`` float32 array (0 = no band), a segment whose data pick no
            one plane (the rival test refuses it), while one of its rivals has ``band_fit`` of the data within
            ``own_tolerance``, writes there, at its pixels in front of every rival, the nearest and the farthest of
            their ranges (m): the surface lies in that family of planes, though which one is open
            (:func:`plane_band`). Its pixels get no plane.
        level_whole: a level plane (a ceiling, a floor) also fills its segment's pixels nearer than all its
            inliers, in front of the camera, beyond ``extent`` too: they lie toward the foot of the camera's
            perpendicular on it, where no other face of the surface can hide, and a plain ceiling's matches lie
            along its creases, far from its pole (docs/results.md section ae). False: as a vertical plane.
        min_rim_fit, min_rim_data: where the segment has at least ``min_rim_data`` measured pixels within
            ``margin`` px of its edge (on their edge's rays), this share of them must lie within ``own_tolerance``
            of the plane, as for :func:`~mcpdepth.fusion.planes.neighbour_planes`: a plain ceiling's creases are
            matched right where its interior's matches run far, and a plane through those is not its own
            (docs/results.md section ar). 0 = no check.
        split_share: where the data the plane leaves hold a plane of the other kind (level for a vertical one,
            vertical for a level one) with at least this share as many data within ``own_tolerance``, the segment
            is two surfaces its colour merged (a plain table top before a plain wall of the same grey): each of
            its pixels takes the plane of the nearer of the two planes' data (docs/results.md section as). 0 = off.

    Returns:
        ``(plane_range, accepted)`` as :func:`~mcpdepth.fusion.planes.segment_planes`.
    """
    if split_share < 0:
        raise ValueError(f"split_share must be >= 0, got {split_share}")
    depth = np.asarray(depth, np.float32)
    measured = np.asarray(measured, bool)
    labels = np.asarray(labels)
    _check_shapes(depth, measured, labels, grid)
    up = _unit(up, "up")
    across = _perpendicular_basis(up)  # (3, 2): the normals of vertical planes
    plain = np.asarray(plain, bool).ravel()
    rays = _flat_rays(grid)
    out, acc = np.asarray(plane, np.float32).ravel().copy(), np.asarray(accepted, bool).ravel().copy()
    data, inv = _plane_data(depth, measured, labels, margin)
    own_rays = _edge_rays(labels, rays, edge_rim) if edge_rim > 0 else rays  # as in segment_planes
    creases = _crease_data(depth, measured, labels, rays, margin) if min_rim_fit > 0 and margin >= 1 else None
    for idx, di in _open_plain_segments(labels, acc, plain, data, min_inliers):
        rng = _segment_rng(seed, labels, idx)
        x, y = own_rays[di], inv[di]
        candidates = _upright_candidates(x, y, up, across, rng, hypotheses)
        if not len(candidates):
            continue
        best, rivals = _best_plane(x, y, candidates, _scoring_pixels(len(x), max_samples, rng), tolerance,
                                   probe=_probe_rays(rays, idx, probes), max_rival=max_rival, rivals=True)
        if best is None:
            if band is not None and rivals is not None:
                _write_band(band, idx, rays[idx], x, y, rivals, own_tolerance, band_fit)
            continue
        p = x @ best
        off = np.abs(_log_ratio(p, y))
        inliers = (p > 0) & (off < tolerance)
        if inliers.sum() < min_inliers or ((p > 0) & (off < own_tolerance)).mean() < min_inlier_fraction:
            continue
        level = bool(_is_level(best, up))
        best = _refit_upright(x, y, inliers, level, up, across)
        if creases is not None and _crease_contradicts(best, idx, creases, min_rim_data, own_tolerance, min_rim_fit):
            continue
        parts = [(idx, best, inliers, level)]
        if split_share > 0:
            p = x @ best
            own = (p > 0) & (np.abs(_log_ratio(p, y)) < own_tolerance)
            second = _other_upright_plane(x, y, own, level, up, across, rng, hypotheses, max_samples, tolerance,
                                          own_tolerance, min_inliers, split_share)
            if second is not None:
                first = _nearer_first(grid.shape, idx, di[own], di[second[2]])
                parts = [(idx[first], best, inliers, level), (idx[~first], second[0], second[1], not level)]
        for pixels, a, on, is_level in parts:
            p = rays[pixels] @ a
            fill = _plane_fill(p, y[on], x[on], rays[pixels], extent, hull_margin)
            if is_level and level_whole:  # nearer than all its inliers is nearer its foot: no other face there
                fill |= p >= y[on].max()
            out[pixels[fill]] = 1.0 / p[fill]
        acc[idx] = True
    return out.reshape(grid.shape), acc.reshape(grid.shape)


def unmeasured_upright_planes(depth: np.ndarray, labels: np.ndarray, grid: ERP, plane: np.ndarray,
                              accepted: np.ndarray, plain: np.ndarray, up: np.ndarray,
                              covered: np.ndarray | None = None, max_covered: float = 0.5,
                              min_inlier_fraction: float = 0.4, **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """:func:`upright_planes` over all of a plain segment's matches, measured or not.

    On a plain wall the pairs seldom agree, so few of its matches count as measured and the passes over measured
    data leave it without a plane; the bulk of its unmeasured matches still lies on it, and among level and
    vertical planes (one or two degrees of freedom) RANSAC finds it under their scatter (docs/results.md
    section aj). Only segments that the earlier passes left without a plane are considered, and not those of
    which more than ``max_covered`` is ``covered`` (``(H, W)`` bool, None = nothing): the pixels the vertical
    extrusion of the measured matches fills, which holds a segment of two faces or two buildings, where one
    plane through all its matches is a chord.

    Args:
        depth: ``(H, W)`` range (m, 0 = no match): every match is data.
        labels, grid, plane, accepted, plain, up: as for :func:`upright_planes`.
        covered, max_covered: see above; ``max_covered`` in [0, 1].
        min_inlier_fraction: the share of the segment's matches within ``own_tolerance`` of its plane (lower than
            for measured data: a plain surface's unmeasured matches hold more outliers).
        kwargs: the other keyword arguments of :func:`upright_planes`.

    Returns:
        ``(plane_range, accepted)`` as :func:`upright_planes`.
    """
    depth = np.asarray(depth, np.float32)
    labels = np.asarray(labels)
    matched = depth > 0
    _check_shapes(depth, matched, labels, grid)
    if not 0.0 <= max_covered <= 1.0:
        raise ValueError(f"max_covered must lie in [0, 1], got {max_covered}")
    plain = np.asarray(plain, bool)
    if covered is not None:
        if np.shape(covered) != grid.shape:
            raise ValueError(f"covered must be the grid's {grid.shape}, got {np.shape(covered)}")
        plain = plain & (_segment_share(labels, covered)[labels] <= max_covered)
    # no crease check: here every match is data, and a plain surface's unmeasured rim matches are no evidence
    # against a plane (with it, right facade planes were refused; docs/results.md section ar)
    kwargs.setdefault("min_rim_fit", 0.0)
    return upright_planes(depth, matched, labels, grid, plane, accepted, plain, up,
                          min_inlier_fraction=min_inlier_fraction, **kwargs)


def _plane_reach(plane: np.ndarray, accepted: np.ndarray, labels: np.ndarray, grid: ERP, rays: np.ndarray,
                 segments: np.ndarray, sky: np.ndarray | None, max_sky_edge: float, extends) -> tuple[np.ndarray,
                                                                                                  np.ndarray]:
    """For the reach passes: ``(candidate, reach)``, ``(H, W)`` float32 and bool. Each accepted plane of a
    ``segments`` segment (bool ``(H, W)``) not against ``sky`` (more than ``max_sky_edge`` of its edge, when given)
    for which ``extends(a, idx)`` (its coefficients ``(3,)``, its flat pixels) holds gives its range at all the
    segment's pixels in front of it (``candidate``) and marks those it does not fill yet, nearer than its farthest
    fill (``reach``)."""
    segments = np.asarray(segments, bool).ravel()
    against_sky = None if sky is None else _edge_share(labels, sky, "sky") > max_sky_edge
    flat = plane.ravel()
    candidate = np.zeros_like(flat)
    reach = np.zeros(flat.shape, bool)
    coefficients = _plane_coefficients(plane, accepted, labels, rays)
    for s, idx in enumerate(_segment_pixels(labels)):
        a = coefficients.get(s)
        if a is None or not segments[idx[0]] or (against_sky is not None and against_sky[s]) or not extends(a, idx):
            continue
        p = rays[idx] @ a
        filled = flat[idx] > 0
        if not filled.any():
            continue
        front = p > 0
        candidate[idx[front]] = 1.0 / p[front]
        reach[idx] = ~filled & front & (p >= p[filled].min())  # nearer than its farthest fill
    return candidate.reshape(grid.shape), reach.reshape(grid.shape)


def level_plane_reach(plane: np.ndarray, accepted: np.ndarray, labels: np.ndarray, grid: ERP, up: np.ndarray,
                      segments: np.ndarray, sky: np.ndarray | None = None, level_deg: float = 5.0,
                      foot_deg: float = 10.0, max_sky_edge: float = 0.05, above: np.ndarray | None = None,
                      above_deg: float = 45.0, data: np.ndarray | None = None, window_deg: float = 5.0,
                      tolerance: float = 0.1) -> np.ndarray:
    """``plane`` ``(H, W)`` (m, 0 = none) with each level plane seen around its foot carried over its whole
    segment, out to the farthest range it already fills.

    A plane pass fills its inliers' hull and the pixels nearer than all of them; a ceiling's creases matched on
    part of its rim only (a fisheye's view, a plain wall's crease) leave the rest of it, between the zenith and
    the creases, to the local fits, which carry the plain ceiling's wrong matches (docs/results.md section an).
    Between the foot and the plane's farthest fill no other face of a level surface can stand in a room; what a
    segment joins beyond that range (a box merged with the ceiling's colour, below it) is left alone.

    Args:
        plane, accepted: the plane passes' ``(H, W)`` plane range (m) and accepted segments.
        labels: ``(H, W)`` segment labels; grid: their ERP grid.
        up: ``(3,)`` the scene's up (:func:`scene_up`; any length, any sign).
        segments: ``(H, W)`` bool, the segments this may extend (the plain ones).
        sky, max_sky_edge: with ``sky`` ``(H, W)`` bool (the pixels the pairs saw past their reach), a segment
            with more than ``max_sky_edge`` of its edge against it is not extended: a facade's top reaching the
            zenith beside the camera is no ceiling.
        level_deg: a plane is level when its normal lies within this of ``up``.
        foot_deg: the segment must reach within this of the plane's foot (the zenith for a ceiling).
        above, above_deg: with ``above`` ``(3,)`` (the image's up; any length), only planes whose foot lies
            within ``above_deg`` of it: ceilings. A floor's or the ground's farthest fill runs out to the horizon,
            and what stands on it in its colour would be taken under its plane.
        data, window_deg, tolerance: with ``data`` ``(H, W)`` (the fused ranges, m, 0 = none), a new fill is
            dropped where, within ``window_deg`` of it, more of the segment's matches lie more than
            ``tolerance`` (log range) nearer than the plane than not
            (:func:`~mcpdepth.fusion.contradicted.contradicted_plane_fills`): a curved ceiling leaves its plane
            there, while a plain ceiling's wrong matches run far, behind it.

    Returns:
        float32 ``(H, W)``: ``plane`` with the new fills (accepted segments stay accepted).
    """
    plane, accepted, labels = np.asarray(plane, np.float32), np.asarray(accepted, bool), np.asarray(labels)
    _check_shapes(plane, accepted, labels, grid)
    up = _unit(up, "up")
    above = None if above is None else _unit(above, "above")
    rays = _flat_rays(grid)

    def seen_around_foot(a: np.ndarray, idx: np.ndarray) -> bool:  # level, its foot (along its normal) in view
        normal = a / np.linalg.norm(a)
        return abs(normal @ up) >= np.cos(np.radians(level_deg)) and _seen_around_foot(rays[idx], normal, foot_deg,
                                                                                        above, above_deg)

    candidate, reach = _plane_reach(plane, accepted, labels, grid, rays, segments, sky, max_sky_edge,
                                    seen_around_foot)
    if data is not None and reach.any():
        data = np.asarray(data, np.float32)
        radius = max(1, round(window_deg * grid.width / 360.0))
        reach &= ~contradicted_plane_fills(data, data > 0, candidate, reach, radius,
                                           tolerance=tolerance, nearer_only=True)
    return np.where(reach, candidate, plane).astype(np.float32)


def vertical_plane_reach(plane: np.ndarray, accepted: np.ndarray, labels: np.ndarray, grid: ERP, up: np.ndarray,
                         segments: np.ndarray, depth: np.ndarray, measured: np.ndarray,
                         sky: np.ndarray | None = None, vertical_deg: float = 5.0, max_sky_edge: float = 0.05,
                         window_deg: float = 5.0, tolerance: float = 0.1) -> np.ndarray:
    """``plane`` ``(H, W)`` (m, 0 = none) with each vertical plane carried over its whole segment, out to the
    farthest range it already fills, but where the segment's measured pixels nearby contradict it.

    A plane pass fills its inliers' hull (and what lies nearer than all of them), so that a segment joining two
    faces of a building does not take one face's plane across the corner (docs/results.md section af). A plain
    wall measured on part of it leaves the rest to the local fits, which carry its wrong matches (a near object's
    range smeared onto it, section as). Past the hull the plane is kept where no measured pixel says otherwise:
    the other face of a corner is measured somewhere near it, or stays with the local fits.

    Args:
        plane, accepted: the plane passes' ``(H, W)`` plane range (m) and accepted segments.
        labels: ``(H, W)`` segment labels; grid: their ERP grid.
        up: ``(3,)`` the scene's up (:func:`scene_up`; any length, any sign).
        segments: ``(H, W)`` bool, the segments this may extend (the plain ones).
        depth, measured: ``(H, W)`` the fused ranges (m, 0 = none) and the measured (cross-checked) pixels: a new
            fill is dropped where, within ``window_deg`` of it, more of the measured pixels lie more than
            ``tolerance`` (log range) off their planes than on them
            (:func:`~mcpdepth.fusion.contradicted.contradicted_plane_fills`). One pair's unchecked matches do
            not count: on a plain wall they are what the plane replaces.
        sky, max_sky_edge: with ``sky`` ``(H, W)`` bool (the pixels the pairs saw past their reach), a segment
            with more than ``max_sky_edge`` of its edge against it is not extended: a facade's strip seen above a
            roof may run on behind it.
        vertical_deg: a plane is vertical when its normal lies within this of perpendicular to ``up``.

    Returns:
        float32 ``(H, W)``: ``plane`` with the new fills (accepted segments stay accepted).
    """
    plane, accepted, labels = np.asarray(plane, np.float32), np.asarray(accepted, bool), np.asarray(labels)
    _check_shapes(plane, accepted, labels, grid)
    depth, measured = np.asarray(depth, np.float32), np.asarray(measured, bool)
    if depth.shape != grid.shape or measured.shape != grid.shape:
        raise ValueError(f"depth and measured must be the grid's {grid.shape}, got {depth.shape} and {measured.shape}")
    up = _unit(up, "up")
    candidate, reach = _plane_reach(plane, accepted, labels, grid, _flat_rays(grid), segments, sky, max_sky_edge,
                                    lambda a, idx: abs(a @ up) <= np.sin(np.radians(vertical_deg)) * np.linalg.norm(a))
    if reach.any():
        radius = max(1, round(window_deg * grid.width / 360.0))
        reach &= ~contradicted_plane_fills(depth, measured, candidate, reach, radius,
                                           tolerance=tolerance)
    return np.where(reach, candidate, plane).astype(np.float32)
