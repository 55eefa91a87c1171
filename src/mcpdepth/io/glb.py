"""Coloured point clouds as binary glTF 2.0 (``.glb``), written atomically by a small writer of our own.

A GLB opens in web viewers, Blender and most 3D tools without a plug-in (a PLY does not everywhere). glTF is
y up, looking down -z; the project's camera frame is y down, z forward (``shared/spec/conventions.md``), so
a point ``(x, y, z)`` of the reference camera's frame is stored as ``(x, -y, -z)``: a half turn about x, no
mirror, and the scene is the right way up in a glTF viewer.

The file is one node, one mesh, one ``POINTS`` primitive: ``POSITION`` (float32 VEC3, with the min and max
the format requires) and ``COLOR_0`` (normalized uint8 VEC4, alpha 255: glTF aligns every vertex attribute
to 4 bytes, so RGB would take as much room). No points: a scene with no mesh (glTF forbids empty accessors).

Our own writer rather than trimesh's exporter: trimesh goes through Python lists and took 0.6-0.9 s for a
512 x 1024 cloud against tens of ms here, per frame of a sequence (``benchmarks/pointcloud.py``, docs/results.md
section k); trimesh and the tests read the files back exactly.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .points import finite_points

__all__ = ["write_glb", "GLTF_FROM_CAMERA"]

#: camera frame (x right, y down, z forward) -> glTF (x right, y up, z backward)
GLTF_FROM_CAMERA = np.diag([1.0, -1.0, -1.0]).astype(np.float32)

_FLOAT, _UNSIGNED_BYTE, _ARRAY_BUFFER, _POINTS = 5126, 5121, 34962, 0


def glb_parts(points: np.ndarray, colors: np.ndarray | None = None) -> list:
    """The GLB file of ``points`` ``(N, 3)`` float32 (already in glTF's axes, all finite) and ``colors``
    ``(N, 3)`` uint8 RGB or None, as buffers to write one after the other (no copy of the arrays)."""
    n = len(points)
    gltf: dict = {"asset": {"version": "2.0", "generator": "mcpdepth"}, "scene": 0}
    blobs: list[np.ndarray] = []
    if n == 0:
        gltf.update(scenes=[{"nodes": []}])
    else:
        pos = np.ascontiguousarray(points, dtype="<f4")
        blobs.append(pos)
        attributes = {"POSITION": 0}
        accessors = [{"bufferView": 0, "componentType": _FLOAT, "count": n, "type": "VEC3",
                      # per column: numpy's reduction over axis 0 of (N, 3) is ~20x slower
                      "min": [float(pos[:, i].min()) for i in range(3)],
                      "max": [float(pos[:, i].max()) for i in range(3)]}]
        if colors is not None:
            rgba = np.full((n, 4), 255, np.uint8)
            rgba[:, :3] = colors
            blobs.append(rgba)
            attributes["COLOR_0"] = 1
            accessors.append({"bufferView": 1, "componentType": _UNSIGNED_BYTE, "normalized": True, "count": n,
                              "type": "VEC4"})
        views, offset = [], 0
        for blob in blobs:  # each a multiple of 4 bytes long: no padding between them
            views.append({"buffer": 0, "byteOffset": offset, "byteLength": blob.nbytes, "target": _ARRAY_BUFFER})
            offset += blob.nbytes
        gltf.update(scenes=[{"nodes": [0]}], nodes=[{"mesh": 0, "name": "points"}],
                    meshes=[{"primitives": [{"attributes": attributes, "mode": _POINTS}]}],
                    buffers=[{"byteLength": offset}], bufferViews=views, accessors=accessors)
    text = json.dumps(gltf, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)  # chunks are 4-byte aligned; JSON pads with spaces
    parts = [struct.pack("<I", len(text)) + b"JSON" + text]
    body = sum(b.nbytes for b in blobs)
    if body:
        parts += [struct.pack("<I", body) + b"BIN\x00", *blobs]
    total = 12 + sum(p.nbytes if isinstance(p, np.ndarray) else len(p) for p in parts)
    return [struct.pack("<4sII", b"glTF", 2, total), *parts]


def glb_bytes(points: np.ndarray, colors: np.ndarray | None = None) -> bytes:
    """:func:`glb_parts` as one ``bytes``."""
    return b"".join(p.tobytes() if isinstance(p, np.ndarray) else p for p in glb_parts(points, colors))


def write_glb(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write ``points`` ``(N, 3)`` (metres, the reference camera's frame) with optional ``colors`` ``(N, 3)``
    uint8 RGB as a GLB point cloud in glTF's axes (see the module). Non-finite points are dropped (with their
    colours). The file appears only when complete."""
    pts, cols = finite_points(points, colors)
    parts = glb_parts(pts * np.diag(GLTF_FROM_CAMERA), cols)
    path = Path(path)
    with atomic_path(path, suffix=".glb") as tmp:
        with open(tmp, "wb") as f:
            for part in parts:
                f.write(part)
    return path
