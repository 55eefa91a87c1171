"""Matches beyond a pair's resolvable range: evidence that a pixel sees nothing near (the sky, a far horizon).

A pair's disparity below its resolvable threshold ``d_min``
(:func:`~mcpdepth.matching.base.min_resolvable_disparity`) is no range, but a confident one is still a
measurement: the point lies farther than ``R B / d_min`` from the baseline. The completion would otherwise
fill such pixels from the nearest surfaces (a sky "filled" at the skyline's range is a shell of points over
the scene). A point that far looks nearly the same from every camera, so the evidence is moved into the
reference grid by direction alone, and a fill nearer than the bound it gives is dropped.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..geometry.base import Projection
from ..rig import Camera, StereoPair
from .planes import segment_interior
from .splat import pair_to_grid_transform, pixel_rays

__all__ = ["splat_directions", "far_segments"]


def splat_directions(mask: np.ndarray, pair: StereoPair, projection: Projection, reference: Camera,
                     grid: Projection) -> np.ndarray:
    """``(Hg, Wg)`` bool: the ``grid`` pixels (reference camera's frame) that ``mask``'s pair pixels look at.

    ``mask`` ``(H, W)`` bool on the pair image ``projection``. Each pixel's ray is turned into the reference
    frame (the cameras' offsets are ignored: right for points at infinity, within ``B / r`` radians at range
    ``r``) and marks the grid pixel it falls on, and its 8 neighbours (the pair images are finer than the grid
    at the pipeline's sizes, but not everywhere).
    """
    mask = np.asarray(mask, bool)
    if mask.shape != projection.shape:
        raise ValueError(f"mask is {mask.shape} but the pair image is {projection.shape}")
    out = np.zeros(grid.shape, bool)
    if not mask.any():
        return out
    rot, _ = pair_to_grid_transform(pair, reference)
    rays = pixel_rays(projection, torch.zeros(1, dtype=torch.float64)).numpy()[mask]
    rays = rays[np.isfinite(rays).all(-1)] @ rot.T
    u, v, ok = grid.ray_to_pixel(rays)
    h, w = grid.shape
    ui = np.mod(np.rint(u[ok]).astype(np.int64), w) if grid.periodic_axis == "u" else np.rint(u[ok]).astype(np.int64)
    vi = np.rint(v[ok]).astype(np.int64)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    out[vi[inside], ui[inside]] = True
    pad = 1 if grid.periodic_axis == "u" else 0
    wide = np.concatenate([out[:, -pad:], out, out[:, :pad]], axis=1) if pad else out
    wide = cv2.dilate(wide.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return wide[:, pad:pad + w] if pad else wide


def far_segments(bound: np.ndarray, measured: np.ndarray, labels: np.ndarray, min_share: float = 0.002,
                 min_pixels: int = 20, margin: int = 4, ratio: float = 1.0) -> np.ndarray:
    """``(H, W)`` float32: over the colour segments that see far, not a surface, their far bound (m; 0 elsewhere).

    ``bound`` ``(H, W)`` is the far evidence: at each pixel some pairs matched beyond their range, so its
    point lies at least that far (m); 0 = no evidence. A segment is far when its far pixels (not
    ``measured``) are at least ``min_pixels`` and ``min_share`` of it, and outnumber ``ratio`` times its
    measured pixels ``margin`` px or more inside it: a plain sky matches nowhere but at its clouds, and the
    "measurements" along its rim are the skyline's (a window matcher spreads the near surface's disparity
    past its edge). Its bound is the mean of its far pixels' bounds.
    """
    bound, measured, labels = np.asarray(bound, np.float64), np.asarray(measured, bool), np.asarray(labels)
    if not (bound.shape == measured.shape == labels.shape):
        raise ValueError(f"bound {bound.shape}, measured {measured.shape} and labels {labels.shape} must agree")
    n = int(labels.max()) + 1 if labels.size else 0
    flat = labels.ravel()
    far = (bound > 0) & ~measured
    size = np.bincount(flat, minlength=n)
    n_far = np.bincount(flat, weights=far.ravel(), minlength=n)
    sum_bound = np.bincount(flat, weights=np.where(far, bound, 0.0).ravel(), minlength=n)
    inner = measured & segment_interior(labels, margin)
    n_meas = np.bincount(flat, weights=inner.ravel(), minlength=n)
    is_far = (n_far >= min_pixels) & (n_far >= min_share * size) & (n_far > ratio * n_meas)
    seg_bound = np.where(is_far, sum_bound / np.maximum(n_far, 1), 0.0)
    return seg_bound[labels].astype(np.float32)
