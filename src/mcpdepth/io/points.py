"""The point arrays every point-cloud writer takes: float32 ``(N, 3)`` points, uint8 colours, finite points only."""

from __future__ import annotations

import numpy as np

__all__ = ["finite_points"]


def finite_points(points: np.ndarray, colors: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(points (N, 3) float32, colors (N, 3) uint8 or None)`` with the non-finite points dropped.

    Colours of another dtype are rounded and clipped to 0..255; ValueError when the counts differ.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    cols = None
    if colors is not None:
        cols = np.asarray(colors).reshape(-1, 3)
        if cols.shape[0] != pts.shape[0]:
            raise ValueError(f"{pts.shape[0]} points but {cols.shape[0]} colors")
        if cols.dtype != np.uint8:
            cols = np.clip(np.rint(cols), 0, 255).astype(np.uint8)
    # per column: numpy's .all(axis=1) over 3 columns is ~10x slower on half a million points
    keep = np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1]) & np.isfinite(pts[:, 2])
    if not keep.all():
        pts, cols = pts[keep], (cols[keep] if cols is not None else None)
    return pts, cols
