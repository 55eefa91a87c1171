"""Segment planes: one robust plane per colour segment of the reference image, from its measured pixels.

A plain wall is one colour segment (its shading varies slowly), and it is a plane. Where the matcher
measured only its rim (corners, the ceiling line), :func:`~mcpdepth.fusion.completion.complete_range`'s
local fits reach the interior from one side and tilt; one plane fitted to the whole segment's rim is
what the wall is. A plane ``n . X = d`` seen along the unit ray ``r`` has inverse range ``a . r`` with
``a = n / d`` (linear in the ray), so each segment's plane is a RANSAC fit of ``a`` to its measured
pixels' inverse ranges, accepted only when most of them agree with it (curved objects, segments that
straddle two surfaces, and segments with a few biased matches are left to the local fits).

Segments are Felzenszwalb and Huttenlocher's graph segmentation (opencv-contrib's ``ximgproc``). The ERP
seam cuts a wall into two segments, each fitted alone.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..geometry.erp import ERP

__all__ = ["segment_image", "segment_interior", "segment_planes"]


def segment_image(image: np.ndarray, sigma: float = 0.8, k: float = 300.0, min_size: int = 200) -> np.ndarray:
    """``(H, W)`` int32 segment labels ``0..n-1`` of an RGB uint8 image ``(H, W, 3)``.

    ``sigma`` is the pre-smoothing (px; it absorbs sensor noise and JPEG), ``k`` the merge threshold
    (larger: larger segments), ``min_size`` the smallest segment (px) at 512 rows, scaled with the area.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"segment_image needs an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    size = max(1, int(round(min_size * (image.shape[0] / 512.0) ** 2)))
    seg = cv2.ximgproc.segmentation.createGraphSegmentation(float(sigma), float(k), size)
    return seg.processImage(np.ascontiguousarray(image[..., ::-1])).astype(np.int32)


def segment_interior(labels: np.ndarray, margin: int) -> np.ndarray:
    """Pixels at least ``margin`` px from another segment (columns wrap): a rim pixel's range may be its neighbour's."""
    edge = np.zeros(labels.shape, bool)
    dx = labels != np.roll(labels, 1, axis=1)
    edge |= dx | np.roll(dx, -1, axis=1)
    dy = labels[1:] != labels[:-1]
    edge[1:] |= dy
    edge[:-1] |= dy
    if margin > 1:
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((2 * margin - 1,) * 2, np.uint8)).astype(bool)
    return ~edge


def segment_planes(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, tolerance: float = 0.05,
                   min_inliers: int = 200, min_inlier_fraction: float = 0.6, min_data_fraction: float = 0.02,
                   margin: int = 3, hypotheses: int = 200,
                   max_samples: int = 4000, seed: int = 0, extent: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Each segment's plane range at its pixels, where the segment's measured pixels fit one plane.

    Args:
        depth: ``(H, W)`` range (m, 0 = unknown) in ``grid``.
        measured: ``(H, W)`` bool, the pixels whose range is a measurement (the data).
        labels: ``(H, W)`` int segment labels (:func:`segment_image`).
        grid: the ERP grid of all three (its rays define the plane model).
        tolerance: a measured pixel is an inlier when its log range is within this of the plane's.
        min_inliers, min_inlier_fraction: a plane is accepted with at least this many inliers and this
            fraction of the segment's data (its measured pixels ``margin`` px or more inside it).
        min_data_fraction: a segment whose data cover less of it than this is left alone: its plane would
            be extrapolated from a corner (a segment that merged several surfaces, measured on one).
        margin: data pixels keep this distance (px) from other segments.
        hypotheses: RANSAC samples of 3 pixels per segment (seeded: the result is deterministic).
        max_samples: at most this many data pixels score the hypotheses (the inliers' refit uses all).

    Returns:
        ``(plane_range, accepted)``: ``(H, W)`` float32 range of the accepted planes (0 elsewhere, and where
        a plane is behind the camera), ``(H, W)`` bool the pixels of accepted segments.
    """
    depth = np.asarray(depth, np.float32)
    measured = np.asarray(measured, bool)
    labels = np.asarray(labels)
    if not (depth.shape == measured.shape == labels.shape == grid.shape):
        raise ValueError(f"depth {depth.shape}, measured {measured.shape} and labels {labels.shape} must all be "
                         f"the grid's {grid.shape}")
    rays = grid.rays(np.float32)[0].reshape(-1, 3).astype(np.float64)
    flat = labels.ravel()
    data = (measured & (depth > 0) & np.isfinite(depth) & segment_interior(labels, margin)).ravel()
    inv = np.where(data, 1.0 / np.where(data, depth.ravel(), 1.0), 0.0)
    out = np.zeros(flat.size, np.float32)
    accepted = np.zeros(flat.size, bool)
    rng = np.random.default_rng(seed)
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(int(flat.max()) + 2))
    for s in range(int(flat.max()) + 1):
        idx = order[starts[s]:starts[s + 1]]
        di = idx[data[idx]]
        if len(di) < max(min_inliers, min_data_fraction * len(idx)):
            continue
        x, y = rays[di], inv[di]
        score = rng.choice(len(di), max_samples, replace=False) if len(di) > max_samples else np.arange(len(di))
        pick = rng.integers(0, len(di), (hypotheses, 3))
        a_mat, b = x[pick], y[pick]
        ok = np.abs(np.linalg.det(a_mat)) > 1e-6  # three rays far enough apart to fix a plane
        if not ok.any():
            continue
        a = np.linalg.solve(a_mat[ok], b[ok][..., None])[..., 0]  # (n, 3)
        pred = x[score] @ a.T
        inl = (pred > 0) & (np.abs(np.log(np.maximum(pred, 1e-12)) - np.log(y[score])[:, None]) < tolerance)
        best = a[int(inl.sum(0).argmax())]
        pred = x @ best
        inliers = (pred > 0) & (np.abs(np.log(np.maximum(pred, 1e-12)) - np.log(y)) < tolerance)
        if inliers.sum() < min_inliers or inliers.mean() < min_inlier_fraction:
            continue
        best, *_ = np.linalg.lstsq(x[inliers], y[inliers], rcond=None)  # refit on all the inliers
        p = rays[idx] @ best
        front = p > 0
        if extent > 0:  # trusted only over the ranges its inliers span: past them it may be another surface
            r_in = 1.0 / y[inliers]
            front &= (p * r_in.max() * extent > 1.0) & (p * r_in.min() / extent < 1.0)
        out[idx[front]] = 1.0 / p[front]
        accepted[idx] = True
    return out.reshape(grid.shape), accepted.reshape(grid.shape)
