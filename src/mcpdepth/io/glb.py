"""Coloured point clouds as binary glTF (``.glb``), through trimesh, written atomically.

A GLB opens in web viewers, Blender and most 3D tools without a plug-in (a PLY does not everywhere). glTF is
y up, looking down -z; the project's camera frame is y down, z forward (``shared/spec/conventions.md``), so
a point ``(x, y, z)`` of the reference camera's frame is stored as ``(x, -y, -z)``: a half turn about x, no
mirror, and the scene is the right way up in a glTF viewer. Colours are ``COLOR_0``, normalized uint8 RGBA
(alpha 255); the points are one ``POINTS`` primitive.

trimesh rather than a small writer of our own: it is maintained, it is already installed (viser needs it),
and its 0.35 s for a 512 x 1024 cloud is 3 % of a frame's time (docs/results.md, section k).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_path

__all__ = ["write_glb", "GLTF_FROM_CAMERA"]

#: camera frame (x right, y down, z forward) -> glTF (x right, y up, z backward)
GLTF_FROM_CAMERA = np.diag([1.0, -1.0, -1.0]).astype(np.float32)


def write_glb(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write ``points`` ``(N, 3)`` (metres, the reference camera's frame) with optional ``colors`` ``(N, 3)``
    uint8 RGB as a GLB point cloud in glTF's axes (see the module). Non-finite points are dropped (with their
    colours). The file appears only when complete."""
    import trimesh

    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    keep = np.isfinite(pts).all(axis=1)
    cols = None
    if colors is not None:
        cols = np.asarray(colors).reshape(-1, 3)
        if cols.shape[0] != pts.shape[0]:
            raise ValueError(f"{pts.shape[0]} points but {cols.shape[0]} colors")
        if cols.dtype != np.uint8:
            cols = np.clip(np.rint(cols), 0, 255).astype(np.uint8)
        cols = cols[keep]
    cloud = trimesh.PointCloud(pts[keep] @ GLTF_FROM_CAMERA.T, colors=cols)
    path = Path(path)
    with atomic_path(path, suffix=".glb") as tmp:
        cloud.export(str(tmp), file_type="glb")
    return path
