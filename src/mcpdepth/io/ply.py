"""Colored point clouds as PLY files (binary little-endian, float32 xyz + uint8 rgb), through plyfile, atomically.

plyfile (maintained, any PLY flavour) rather than the project's former writer: on a 512 x 1024 cloud it
wrote the same bytes but for the comment line in 29-33 ms against 63-109 ms, and each reads the other's file
back exactly (``benchmarks/pointcloud.py``, docs/results.md section k). The reader takes any PLY whose vertex
element has ``x``, ``y``, ``z`` (and ``red``, ``green``, ``blue``), binary or ASCII.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .atomic import atomic_path
from .points import finite_points

__all__ = ["write_ply", "read_ply"]

_RGB = ("red", "green", "blue")


def _vertex_dtype(colored: bool) -> np.dtype:
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colored:
        fields += [(c, "u1") for c in _RGB]
    return np.dtype(fields)


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write ``points`` ``(N, 3)`` (meters, any float) with optional ``colors`` ``(N, 3)`` uint8 RGB.

    Non-finite points are dropped (with their colors). The file appears only when complete.
    """
    from plyfile import PlyData, PlyElement

    pts, colors = finite_points(points, colors)
    vertex = np.empty(len(pts), dtype=_vertex_dtype(colors is not None))
    for i, axis in enumerate("xyz"):
        vertex[axis] = pts[:, i]
    if colors is not None:
        for i, channel in enumerate(_RGB):
            vertex[channel] = colors[:, i]
    data = PlyData([PlyElement.describe(vertex, "vertex")], byte_order="<",
                   comments=["mcpdepth point cloud, meters"])
    path = Path(path)
    with atomic_path(path) as tmp:
        data.write(str(tmp))
    return path


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a PLY's vertices: ``(points (N, 3) float32, colors (N, 3) uint8 or None)``."""
    from plyfile import PlyData, PlyParseError

    path = Path(path)
    if not path.is_file():
        raise InputError("point cloud not found", str(path))
    try:
        data = PlyData.read(str(path))
        vertex = data["vertex"].data
    except KeyError:
        raise InputError("no vertex element in the PLY file", str(path)) from None
    except (PlyParseError, ValueError, EOFError, OSError) as e:
        raise InputError(f"not a readable PLY file ({str(e).splitlines()[0] if str(e) else type(e).__name__})",
                         str(path)) from None
    names = set(vertex.dtype.names or ())
    if not {"x", "y", "z"} <= names:
        raise InputError("the PLY's vertices have no x, y, z", str(path))
    pts = np.stack([vertex[a] for a in "xyz"], axis=1).astype(np.float32)
    cols = np.stack([vertex[c] for c in _RGB], axis=1).astype(np.uint8) if set(_RGB) <= names else None
    return np.ascontiguousarray(pts), cols
