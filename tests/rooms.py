"""Analytic rooms for the plane tests: the range of planes ``n . X = d`` seen from a camera at the origin.

Shared by ``tests/test_fusion_planes.py``, ``tests/test_fusion_upright.py`` and ``tests/test_fusion_rim_planes.py``.
"""

from __future__ import annotations

import numpy as np

from mcpdepth.geometry.erp import ERP

#: a box room around the camera (room frame, y down): ceiling 1.2 m up, floor 1.5 m down, walls at x = -2 / +2.5
#: and z = -3 / +2 (labels 0 ceiling, 1 floor, 2-5 walls)
BOX_ROOM = [([0, -1, 0], 1.2), ([0, 1, 0], 1.5), ([-1, 0, 0], 2.0), ([1, 0, 0], 2.5), ([0, 0, -1], 3.0),
            ([0, 0, 1], 2.0)]


def plane_range(grid: ERP, normal, distance: float, rotation: np.ndarray | None = None) -> np.ndarray:
    """``(H, W)`` float32 range (m) of the plane ``n . X = distance`` (room frame, y down) seen by a camera with
    camera-to-room ``rotation`` (identity when None), 0 where the plane is behind it."""
    n = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    if rotation is not None:
        n = np.asarray(rotation, np.float64).T @ n
    cos = grid.rays()[0] @ n
    return np.where(cos > 1e-3, distance / np.where(cos > 1e-3, cos, 1.0), 0.0).astype(np.float32)


def room(grid: ERP, planes, rotation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The nearest of ``planes`` (``[(normal, distance), ...]``) on every ray: ``(range, label)``, the label
    being the plane's index."""
    ranges = np.stack([plane_range(grid, n, d, rotation) for n, d in planes])
    ranges = np.where(ranges > 0, ranges, np.inf)
    return ranges.min(0).astype(np.float32), ranges.argmin(0).astype(np.int32)
