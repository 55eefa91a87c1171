"""Dense range from the measured pixels: edge-aware, plane-exact completion in the reference ERP grid.

Plain walls and ceilings give a matcher nothing to match; real captures leave them as holes or as lone,
wrong matches. :func:`complete_range` fills them from the measured pixels around them:

- **Planes are exact.** A plane ``n . X = d`` seen along the unit ray ``r`` is at range ``d / (n . r)``, so
  its inverse range is *linear in the ray*: ``1 / range = a . r`` with ``a = n / d``. Every output pixel
  fits ``a`` by weighted least squares to the measured pixels around it (3 unknowns, a small ridge toward
  the isotropic solution where the rays around a pixel are nearly parallel), and evaluates it on its own
  ray. A hole in a wall, a ceiling seen up to its pole, a floor to the horizon are thus filled as the
  planes they are, where a smoother of range or of inverse range would sag.
- **Edges stop it.** "Around" is the fast global smoother (Min et al. 2014, opencv-contrib's
  ``ximgproc``) guided by the reference image: weights fall across colour edges, so a wall is filled from
  the wall and not from the object in front of it. The columns wrap (the 360° axis) by padding.
- **Robust.** Measured pixels that disagree with the fit by more than ``outlier_log`` (in log range) are
  dropped from the data and the fit is made again (``iterations``).

It returns the fit at every pixel; the pipeline keeps its measured pixels as they are and takes the fit
elsewhere. Its ``support`` output, the smoothed weight, says how much measured evidence reached a pixel.
"""

from __future__ import annotations

from typing import Callable, Sequence

import cv2
import numpy as np

from ..geometry.erp import ERP

__all__ = ["complete_range", "complete_within_segments", "cross_checked", "pairs_covering", "seen_by_another_camera"]

#: the normal equations' 6 distinct entries (i <= j) of the symmetric 3x3 ray outer product
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def cross_checked(ranges: np.ndarray, fused: np.ndarray, rel_tolerance: float = 0.1) -> np.ndarray:
    """How many pairs agree with the fused range: ``(H, W)`` int counts from ``ranges`` ``(N, H, W)`` (0 = none).

    A pair agrees where its candidate is within ``rel_tolerance`` of ``fused`` (relative to ``fused``).
    A pixel two independent pairs agree on is a measurement; one only a single pair saw is a guess on a
    plain surface as often as not (docs/results.md section j).
    """
    ranges, fused = np.asarray(ranges), np.asarray(fused)
    if ranges.ndim != 3 or ranges.shape[1:] != fused.shape:
        raise ValueError(f"ranges must be (N, H, W) over fused (H, W), got {ranges.shape} and {fused.shape}")
    ok = (ranges > 0) & (fused > 0)[None] & (np.abs(ranges - fused[None]) <= rel_tolerance * fused[None])
    return ok.sum(0)


def _pair_resolves(points: np.ndarray, pair, radius: float, min_disparity: float) -> np.ndarray:
    """``(...)`` bool: world ``points`` ``(..., 3)`` the cylinder pair ``pair`` (radius ``radius``) resolves.

    A pair of baseline ``B`` measures a point at distance ``rho`` from its baseline line with disparity
    ``R B / rho``, inside its pair image (``|tan|`` of the angle off the plane normal to the baseline at most
    ``pi / 2``, the cylinder's half width over its radius); it resolves the point when that disparity is at
    least ``min_disparity``. Along a 2-camera rig's baseline no pair resolves anything.
    """
    left, right = (np.asarray(c.position, np.float64) for c in (pair.left, pair.right))
    axis = (right - left) / np.linalg.norm(right - left)
    v = points - left
    along = v @ axis
    rho = np.linalg.norm(v - along[..., None] * axis, axis=-1)
    return (np.abs(along) <= (np.pi / 2) * rho) & (radius * pair.baseline >= min_disparity * rho) & (rho > 0)


def _points(depth: np.ndarray, grid: ERP, reference, where: np.ndarray | None = None) -> np.ndarray:
    """World points ``(H, W, 3)`` of a range map along the reference camera's rays (``(N, 3)`` at the pixels
    of the mask ``where`` only, when given)."""
    rays = grid.rays()[0]
    depth = np.asarray(depth, np.float64)
    if where is not None:
        rays, depth = rays[where], depth[where]
    rot = np.asarray(reference.rotation, np.float64)
    return (rays @ rot.T) * depth[..., None] + np.asarray(reference.position, np.float64)


def pairs_covering(depth: np.ndarray, grid: ERP, reference, pairs, image_shapes, pair_height: int,
                   min_disparity: float, query: np.ndarray | None = None) -> np.ndarray:
    """``(H, W)`` int: how many pairs could have measured each pixel's point (``depth`` along the reference rays).

    A pair covers a point that both its cameras' images contain (``image_shapes``: camera name -> ``(H, W)``)
    and that it resolves (disparity at least ``min_disparity`` inside its pair image). Where one pair covers a pixel, its match is all
    the rig can give there (a fisheye rig's pairs overlap little): cross-checking asks for no second pair.
    ``query`` (bool ``(H, W)``): count only there (0 elsewhere), for callers that need a few pixels.
    """
    from ..cameras import camera_projection

    where = np.asarray(depth) > 0
    if query is not None:
        where &= np.asarray(query, bool)
    points = _points(depth, grid, reference, where)
    radius = pair_height / (2 * np.pi)
    count = np.zeros(len(points), np.int64)
    seen = {}
    for pair in pairs:
        inside = _pair_resolves(points, pair, radius, min_disparity)
        for cam in (pair.left, pair.right):
            if cam.name not in seen:
                local = (points - np.asarray(cam.position, np.float64)) @ np.asarray(cam.rotation, np.float64)
                _, _, valid = camera_projection(cam, *image_shapes[cam.name]).ray_to_pixel(local)
                seen[cam.name] = np.asarray(valid, bool)
            inside &= seen[cam.name]
        count += inside
    out = np.zeros(grid.shape, np.int64)
    out[where] = count
    return out


def seen_by_another_camera(depth: np.ndarray, grid: ERP, reference, centers, query: np.ndarray | None = None,
                           samples: int = 8, tolerance: float = 0.03, chunk: int = 65536,
                           blockers: Sequence[Callable[[np.ndarray], np.ndarray]] | None = None) -> np.ndarray:
    """``(H, W)`` bool: pixels whose point some camera at ``centers`` (world, m) sees, by the range map itself.

    The range map ``depth`` (the reference camera's view of the scene, 0 = unknown) is the only surface at
    hand: the segment from a pixel's point to a camera center is sampled at ``samples`` points, and the
    camera is blocked when a sample lies more than ``tolerance`` (relative) behind the map's range at the
    reference pixel it projects to (inside what the reference sees as solid). A hole behind a near object
    (only the reference sees there) is thus told from a hole in a wall the others see. Only ``query`` pixels
    (default: all known ones) are tested; the rest are False.

    ``blockers`` (one per center, optional) adds what each camera's own matches say: a function of world
    points ``(n, 3)`` returning ``(n,)`` bool, True where that camera sees a nearer surface in their
    direction (:meth:`~mcpdepth.fusion.visibility.PairView.blocks`). A camera sees a point when neither
    the range map nor its blocker says otherwise.
    """
    depth = np.asarray(depth, np.float32)
    query = (depth > 0) if query is None else (np.asarray(query, bool) & (depth > 0))
    rows, cols = np.nonzero(query)
    out = np.zeros(grid.shape, bool)
    if len(rows) == 0:
        return out
    rot = np.asarray(reference.rotation, np.float64)
    origin = np.asarray(reference.position, np.float64)
    rays = grid.rays(np.float32)[0]
    # along the segment, away from both ends: the point's own pixel, and the camera's body
    t = np.linspace(0.05, 0.95, samples)[None, :, None]
    h, w = grid.shape
    for s in range(0, len(rows), chunk):
        r, c = rows[s:s + chunk], cols[s:s + chunk]
        p_ref = rays[r, c].astype(np.float64) * depth[r, c, None].astype(np.float64)  # reference frame
        seen = np.zeros(len(r), bool)
        world = p_ref @ rot.T + origin if blockers is not None else None
        for k, center in enumerate(centers):
            todo = np.flatnonzero(~seen)  # a point one camera sees needs no other
            if len(todo) == 0:
                break
            p = p_ref[todo]
            c_ref = (np.asarray(center, np.float64) - origin) @ rot  # the camera center in the reference frame
            q = p[:, None] + t * (c_ref - p)[:, None]  # (n, samples, 3)
            u, v, _ = grid.ray_to_pixel(q)
            ui = np.mod(np.rint(u).astype(np.int64), w)
            vi = np.clip(np.rint(v).astype(np.int64), 0, h - 1)
            surface = depth[vi, ui]
            behind = (surface > 0) & (np.linalg.norm(q, axis=-1) > surface * (1 + tolerance))
            sees = ~behind.any(axis=1)
            if blockers is not None and blockers[k] is not None:
                sees &= ~np.asarray(blockers[k](world[todo]), bool)
            seen[todo] = sees
        out[r, c] = seen
    return out


def _smoother(guide: np.ndarray, smoothness: float, edge_sigma: float, pad: int):
    g = np.concatenate([guide[:, -pad:], guide, guide[:, :pad]], axis=1)
    f = cv2.ximgproc.createFastGlobalSmootherFilter(np.ascontiguousarray(g), float(smoothness), float(edge_sigma),
                                                    0.25, 3)

    def smooth(x: np.ndarray) -> np.ndarray:
        xx = np.concatenate([x[:, -pad:], x, x[:, :pad]], axis=1).astype(np.float32)
        return f.filter(np.ascontiguousarray(xx))[:, pad:-pad]
    return smooth


#: :func:`complete_range`'s fit settings, shared with :func:`complete_within_segments`
_EDGE_SIGMA, _RIDGE, _OUTLIER_LOG, _ITERATIONS, _MIN_SUPPORT, _MAX_EXTRAPOLATION = 2.0, 1e-3, 0.15, 1, 1e-4, 2.0


def complete_range(depth: np.ndarray, weight: np.ndarray, image: np.ndarray, grid: ERP, smoothness: float = 1000.0,
                   edge_sigma: float = _EDGE_SIGMA, ridge: float = _RIDGE, outlier_log: float = _OUTLIER_LOG,
                   iterations: int = _ITERATIONS, min_support: float = _MIN_SUPPORT,
                   max_extrapolation: float = _MAX_EXTRAPOLATION) -> tuple[np.ndarray, np.ndarray]:
    """Edge-aware local plane fits to a range map's known pixels, at every pixel (see the module docstring).

    Args:
        depth: ``(H, W)`` range (m, 0 = unknown) in ``grid``.
        weight: ``(H, W)`` data weight in [0, 1] of each known pixel (e.g. its confidence; 0 = not used).
        image: ``(H, W, 3)`` or ``(H, W)`` uint8 reference image in ``grid``, the guide.
        grid: the ERP grid of all three (its rays define the plane model).
        smoothness: the smoother's lambda at 512 rows, scaled with the square of the grid height (larger:
            a fill reaches farther, and a plane fit averages over more of the view).
        edge_sigma: the guide's colour difference (gray levels) at which its weights fall.
        ridge: regularization of each 3x3 fit, relative to its trace.
        outlier_log: known pixels whose log range differs from the fit by more than this leave the data.
        iterations: number of refits without those pixels.
        min_support: a pixel whose smoothed weight is below this stays unknown.
        max_extrapolation: the fitted inverse range is clipped to within this factor of the edge-aware local
            mean of the known inverse ranges.

    Returns:
        ``(fit, support)``: ``fit`` ``(H, W)`` float32, the fitted planes' range at every pixel (0 where no
        data reached), ``support`` ``(H, W)`` float32 in [0, 1], the smoothed weight.
    """
    depth = np.asarray(depth, np.float32)
    weight = np.asarray(weight, np.float32)
    if depth.shape != grid.shape or weight.shape != grid.shape or np.asarray(image).shape[:2] != grid.shape:
        raise ValueError(f"depth {depth.shape}, weight {weight.shape} and image {np.asarray(image).shape[:2]} must "
                         f"all be the grid's {grid.shape}")
    if np.asarray(image).dtype != np.uint8:
        raise TypeError(f"the guide image must be uint8, got {np.asarray(image).dtype}")
    if not (smoothness > 0 and edge_sigma > 0 and ridge > 0 and iterations >= 0):
        raise ValueError("smoothness, edge_sigma and ridge must be > 0 and iterations >= 0")
    a, mean, support = _local_planes(depth, weight, image, grid, smoothness, edge_sigma, ridge, outlier_log,
                                     iterations, max_extrapolation)
    return _evaluate(a, mean, support, grid.rays(np.float32)[0], max_extrapolation, min_support)


def _known_inverse(depth: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fits' data: the known pixels of ``depth`` (finite, > 0), their inverse range and their weight clipped
    to [0, 1] (float32, 0 elsewhere)."""
    known = np.isfinite(depth) & (depth > 0)
    inv = np.where(known, 1.0 / np.where(known, depth, 1.0), 0.0).astype(np.float32)
    w = np.where(known, np.clip(np.nan_to_num(weight), 0, 1), 0.0).astype(np.float32)
    return known, inv, w


def _local_planes(depth: np.ndarray, weight: np.ndarray, image: np.ndarray, grid: ERP, smoothness: float,
                  edge_sigma: float, ridge: float, outlier_log: float, iterations: int, max_extrapolation: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`complete_range`'s fits: each pixel's plane ``a`` ``(H, W, 3)`` (inverse range ``a . ray``), the local
    mean inverse range and the smoothed weight (support), both ``(H, W)``."""
    known, inv, w = _known_inverse(depth, weight)
    rays = grid.rays(np.float32)[0]
    # lambda acts on squared pixel distances: scaled so that a fill reaches as far in degrees at any size
    lam = smoothness * (grid.height / 512.0) ** 2
    smooth = _smoother(np.ascontiguousarray(image), lam, edge_sigma, pad=max(1, min(grid.width // 8, 128)))
    for it in range(iterations + 1):
        support = smooth(w)
        m = np.empty(grid.shape + (3, 3), np.float64)
        for i, j in _PAIRS:
            m[..., i, j] = m[..., j, i] = smooth(w * rays[..., i] * rays[..., j])
        b = np.stack([smooth(w * inv * rays[..., i]) for i in range(3)], axis=-1).astype(np.float64)
        trace = np.maximum(np.trace(m, axis1=-2, axis2=-1), 1e-12)
        m += (ridge * trace)[..., None, None] * np.eye(3)
        a = np.linalg.solve(m, b[..., None])[..., 0]
        mean = smooth(w * inv) / np.maximum(support, 1e-12)
        if it < iterations:
            fit = np.clip((a * rays).sum(-1), mean / max_extrapolation, mean * max_extrapolation)
            off = known & (np.abs(np.log(np.maximum(fit, 1e-9)) - np.log(np.maximum(inv, 1e-9))) > outlier_log)
            w = np.where(off, 0.0, w).astype(np.float32)
    return a, mean, support


def _evaluate(a: np.ndarray, mean: np.ndarray, support: np.ndarray, rays: np.ndarray, max_extrapolation: float,
              min_support: float) -> tuple[np.ndarray, np.ndarray]:
    """``(range, support)`` of the local planes ``a`` on ``rays`` ``(H, W, 3)``, as :func:`complete_range` returns."""
    fit = (a * rays).sum(-1)  # the local plane's inverse range on each pixel's ray
    # a plane seen nearly edge-on, or fitted to rays that barely differ, can extrapolate to any range: the
    # fit stays within a factor ``max_extrapolation`` of the local weighted mean of inverse range
    fit = np.clip(fit, mean / max_extrapolation, mean * max_extrapolation)
    reached = (support >= min_support) & (fit > 0) & np.isfinite(fit)
    out = np.where(reached, 1.0 / np.where(reached, fit, 1.0), 0.0)
    return out.astype(np.float32), np.clip(np.where(reached, support, 0.0), 0, 1).astype(np.float32)


def _segment_colours(labels: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8: a guide image in which every segment label has its own colour (a multiplicative
    hash of the label, so that neighbouring labels differ in every channel)."""
    code = (np.asarray(labels, np.int64) * 2654435761) % (1 << 24)
    return np.stack([(code >> shift) & 255 for shift in (16, 8, 0)], axis=-1).astype(np.uint8)


def complete_within_segments(depth: np.ndarray, weight: np.ndarray, labels: np.ndarray, grid: ERP,
                             smoothness: float = 1000.0, scale: int = 2) -> np.ndarray:
    """:func:`complete_range`'s local plane fits from each segment's own data only, at ``1 / scale`` size.

    The guide is the segment labels, not the image: no fit crosses a segment's edge, weak in the image or not,
    so a plain surface's fit cannot take the range of the object in front of it. The fit runs on ``scale`` x
    ``scale`` blocks (each block's data: the weighted mean inverse range of its pixels in the label of its top-left
    pixel), and each pixel takes its block's fit where it shares that label (0 elsewhere, and where no data
    reached).

    Args:
        depth, weight: ``(H, W)`` range (m, 0 = unknown) and data weights in [0, 1], as for :func:`complete_range`.
        labels: ``(H, W)`` int segment labels.
        grid: their ERP grid; its height must be a multiple of ``scale``.
        smoothness, scale: :func:`complete_range`'s reach (degrees stay the same at any size) and the block size.

    Returns:
        ``(H, W)`` float32 range (m), 0 where no data of the pixel's own segment reached.
    """
    depth, weight, labels = np.asarray(depth, np.float32), np.asarray(weight, np.float32), np.asarray(labels)
    if not (depth.shape == weight.shape == labels.shape == grid.shape):
        raise ValueError(f"depth {depth.shape}, weight {weight.shape} and labels {labels.shape} must all be the "
                         f"grid's {grid.shape}")
    if scale < 1 or grid.height % scale:
        raise ValueError(f"scale must be a positive divisor of the grid's height {grid.height}, got {scale}")
    block = labels[::scale, ::scale]
    known, inv, w = _known_inverse(depth, weight)
    num, den, count = (np.zeros(block.shape) for _ in range(3))
    for dy in range(scale):
        for dx in range(scale):
            own = known[dy::scale, dx::scale] & (labels[dy::scale, dx::scale] == block)
            wt = np.where(own, w[dy::scale, dx::scale], 0.0)
            num += wt * inv[dy::scale, dx::scale]
            den += wt
            count += own
    has = (den > 0) & (num > 0)
    coarse_depth = np.where(has, den / np.where(has, num, 1.0), 0.0).astype(np.float32)
    coarse_weight = np.where(has, den / np.maximum(count, 1), 0.0).astype(np.float32)
    coarse = ERP(grid.height // scale, grid.width // scale)
    a, mean, support = _local_planes(coarse_depth, coarse_weight, _segment_colours(block), coarse, smoothness,
                                     _EDGE_SIGMA, _RIDGE, _OUTLIER_LOG, _ITERATIONS, _MAX_EXTRAPOLATION)
    up = lambda x: np.repeat(np.repeat(x, scale, axis=0), scale, axis=1)  # noqa: E731
    # each block's plane read on each of its pixels' own rays: exact on a plane, at any block size
    fit, _ = _evaluate(up(a), up(mean), up(support), grid.rays(np.float32)[0], _MAX_EXTRAPOLATION, _MIN_SUPPORT)
    return np.where(labels == up(block), fit, 0.0).astype(np.float32)
