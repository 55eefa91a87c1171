"""Plane fills the measurements around them contradict.

A textured segment's plane is fitted through the measured pixels that agree on one (RANSAC with a rival test,
:func:`~mcpdepth.fusion.planes.segment_planes`); its other measured pixels lie elsewhere, and where they cluster
they are another surface the colour segmentation merged with the plane's: a textured dome on a textured floor of
like colours, a box standing on it. The plane fill is wrong among them, and the local fit from those very
measurements is closer (docs/results.md section am).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["contradicted_plane_fills"]


def contradicted_plane_fills(depth: np.ndarray, measured: np.ndarray, plane: np.ndarray, where: np.ndarray,
                             radius: int, tolerance: float = 0.1, min_count: int = 5,
                             nearer_only: bool = False) -> np.ndarray:
    """``(H, W)`` bool: the ``where`` pixels around which the measured pixels mostly lie off their planes.

    Args:
        depth, measured: ``(H, W)`` range (m, 0 = none) and its measured pixels.
        plane: ``(H, W)`` each pixel's segment plane range (m, 0 = no plane).
        where: ``(H, W)`` bool, the pixels to judge (a textured segment's inferred pixels that take its plane).
        radius: half the side of the square window (px); its columns wrap around the 360° seam, its rows are
            mirrored at the poles.
        tolerance: a measured pixel within this of its plane (``|log|`` of the range ratio) agrees with it.
        min_count: at least this many disagreeing measured pixels in the window, and more than agree.
        nearer_only: only measured pixels more than ``tolerance`` nearer than their plane disagree: where a
            plain surface's wrong matches run far (behind it), a nearer surface is still what the plane hides.

    Each measured pixel with a plane is compared with its own segment's plane, so along a segment's edge the
    neighbour's agreeing pixels count for the plane too (the check errs toward keeping it).
    """
    depth, plane = np.asarray(depth, np.float32), np.asarray(plane, np.float32)
    measured, where = np.asarray(measured, bool), np.asarray(where, bool)
    if not (depth.shape == measured.shape == plane.shape == where.shape and depth.ndim == 2):
        raise ValueError(f"depth, measured, plane and where must be one (H, W) shape, got {depth.shape}, "
                         f"{measured.shape}, {plane.shape} and {where.shape}")
    if radius < 1 or tolerance <= 0 or min_count < 1:
        raise ValueError(f"need radius >= 1, tolerance > 0 and min_count >= 1, got {radius}, {tolerance}, {min_count}")
    if not where.any():
        return np.zeros(where.shape, bool)
    judged = measured & (plane > 0) & (depth > 0)
    log_ratio = np.log(np.maximum(depth, 1e-9) / np.maximum(plane, 1e-9))
    off = -log_ratio >= tolerance if nearer_only else np.abs(log_ratio) >= tolerance
    agree, disagree = (_window_count(judged & m, radius) for m in (~off, off))
    return where & (disagree > agree) & (disagree >= min_count)


def _window_count(mask: np.ndarray, radius: int) -> np.ndarray:
    """Per pixel, the ``mask`` pixels in its ``(2 radius + 1)``-square window, the columns wrapping around."""
    padded = np.pad(mask, ((0, 0), (radius, radius)), mode="wrap").astype(np.float32)
    total = cv2.boxFilter(padded, -1, (2 * radius + 1, 2 * radius + 1), normalize=False,
                          borderType=cv2.BORDER_REFLECT)
    return total[:, radius:radius + mask.shape[1]]
