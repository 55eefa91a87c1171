"""Colored point clouds as PLY files (binary little-endian, float32 xyz + uint8 rgb), written atomically.

The writer packs the vertices with a numpy structured array (no per-point loop); the reader handles the
files this module writes and ASCII PLY with the same vertex layout (enough for tests and round trips).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .atomic import atomic_path

__all__ = ["write_ply", "read_ply"]


def _vertex_dtype(colored: bool) -> np.dtype:
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colored:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    return np.dtype(fields)


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write ``points`` ``(N, 3)`` (meters, any float) with optional ``colors`` ``(N, 3)`` uint8 RGB.

    Non-finite points are dropped (with their colors). The file appears only when complete.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if colors is not None:
        colors = np.asarray(colors).reshape(-1, 3)
        if colors.shape[0] != pts.shape[0]:
            raise ValueError(f"{pts.shape[0]} points but {colors.shape[0]} colors")
        if colors.dtype != np.uint8:
            colors = np.clip(np.rint(colors), 0, 255).astype(np.uint8)
    keep = np.isfinite(pts).all(axis=1)
    vertex = np.empty(int(keep.sum()), dtype=_vertex_dtype(colors is not None))
    for i, axis in enumerate("xyz"):
        vertex[axis] = pts[keep, i]
    if colors is not None:
        for i, channel in enumerate(("red", "green", "blue")):
            vertex[channel] = colors[keep, i]
    props = "".join(f"property float {a}\n" for a in "xyz")
    if colors is not None:
        props += "".join(f"property uchar {c}\n" for c in ("red", "green", "blue"))
    header = (f"ply\nformat binary_little_endian 1.0\ncomment mcpdepth point cloud, meters\n"
              f"element vertex {vertex.shape[0]}\n{props}end_header\n").encode("ascii")
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            f.write(vertex.tobytes())
    return path


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a vertex-only PLY: ``(points (N, 3) float32, colors (N, 3) uint8 or None)``."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read point cloud ({e.strerror or e})", str(path)) from None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise InputError("not a PLY file", str(path))
    lines = data[:end].decode("ascii", "replace").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format ")), "")
    count = next((int(ln.split()[2]) for ln in lines if ln.startswith("element vertex")), 0)
    names = [ln.split()[-1] for ln in lines if ln.startswith("property ")]
    colored = {"red", "green", "blue"} <= set(names)
    body = data[end + len(b"end_header\n"):]
    if fmt == "binary_little_endian":
        vertex = np.frombuffer(body, dtype=_vertex_dtype(colored), count=count)
        pts = np.stack([vertex[a] for a in "xyz"], axis=1)
        cols = np.stack([vertex[c] for c in ("red", "green", "blue")], axis=1) if colored else None
    elif fmt == "ascii":
        table = np.loadtxt(body.decode("ascii").splitlines(), ndmin=2)[:count]
        idx = {n: i for i, n in enumerate(names)}
        pts = table[:, [idx[a] for a in "xyz"]].astype(np.float32)
        cols = table[:, [idx[c] for c in ("red", "green", "blue")]].astype(np.uint8) if colored else None
    else:
        raise InputError(f"unsupported PLY format {fmt!r}", str(path))
    return np.ascontiguousarray(pts), (np.ascontiguousarray(cols) if cols is not None else None)
