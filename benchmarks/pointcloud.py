"""Point cloud writers on a 512 x 1024 output: the project's PLY writer against plyfile, and the GLB.

Builds the cloud ``predict`` writes for a 1024 x 512 ERP range map (every pixel known: 524,288 points, float32
xyz and uint8 RGB; seeded ranges of 0.5-20 m), then, best of ``--repeat`` runs each:

- ``mcpdepth.io.ply.write_ply`` (since the switch: plyfile behind the atomic write and the dropping of
  non-finite points; before it, the project's own numpy writer) and plyfile's bare ``PlyData.write`` of the
  same vertices (binary little-endian, same properties): time and file size;
- whether plyfile reads the project's file back exactly (every coordinate and colour) and the project's
  reader reads plyfile's file back exactly;
- ``mcpdepth.io.glb.write_glb`` (the project's GLB writer) and trimesh's GLB exporter of the same points:
  time, size, and trimesh reading the project's file back exactly.

Ends with one JSON line.

    .venv/bin/python benchmarks/pointcloud.py
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import tempfile
import time
from pathlib import Path


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    import numpy as np
    import plyfile
    import trimesh

    from mcpdepth.geometry.erp import ERP
    from mcpdepth.io.glb import GLTF_FROM_CAMERA, write_glb
    from mcpdepth.io.ply import read_ply, write_ply
    from mcpdepth.pipeline import range_to_points

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    grid = ERP(args.height, 2 * args.height)
    depth = rng.uniform(0.5, 20.0, (args.height, 2 * args.height)).astype(np.float32)
    image = rng.integers(0, 256, (args.height, 2 * args.height, 3), dtype=np.uint8)
    pts, cols = range_to_points(depth, grid, image)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ours, theirs, glb, tri = tmp / "ours.ply", tmp / "plyfile.ply", tmp / "points.glb", tmp / "trimesh.glb"

        def with_plyfile():
            vertex = np.empty(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                               ("red", "u1"), ("green", "u1"), ("blue", "u1")])
            for i, a in enumerate("xyz"):
                vertex[a] = pts[:, i]
            for i, c in enumerate(("red", "green", "blue")):
                vertex[c] = cols[:, i]
            plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")], byte_order="<").write(str(theirs))

        t_ours = _best(lambda: write_ply(ours, pts, cols), args.repeat)
        t_theirs = _best(with_plyfile, args.repeat)
        t_glb = _best(lambda: write_glb(glb, pts, cols), args.repeat)
        t_tri = _best(lambda: trimesh.PointCloud(pts @ GLTF_FROM_CAMERA.T, colors=cols).export(str(tri), file_type="glb"),
                      args.repeat)
        v = plyfile.PlyData.read(str(ours))["vertex"].data
        plyfile_reads_ours = bool(np.array_equal(np.stack([v[a] for a in "xyz"], 1), pts)
                                  and np.array_equal(np.stack([v[c] for c in ("red", "green", "blue")], 1), cols))
        p2, c2 = read_ply(theirs)
        ours_reads_plyfile = bool(np.array_equal(p2, pts) and np.array_equal(c2, cols))
        cloud = trimesh.load(str(glb), force="scene")
        g = next(iter(cloud.geometry.values()))
        glb_exact = bool(np.array_equal(np.asarray(g.vertices, np.float32), pts @ GLTF_FROM_CAMERA.T)
                         and np.array_equal(np.asarray(g.colors)[:, :3], cols))
        result = {"benchmark": "pointcloud", "points": int(len(pts)),
                  "ply_ours_s": t_ours, "ply_plyfile_s": t_theirs, "glb_ours_s": t_glb, "glb_trimesh_s": t_tri,
                  "ply_ours_bytes": ours.stat().st_size, "ply_plyfile_bytes": theirs.stat().st_size,
                  "glb_ours_bytes": glb.stat().st_size, "glb_trimesh_bytes": tri.stat().st_size,
                  "plyfile_reads_ours_exactly": plyfile_reads_ours,
                  "ours_reads_plyfile_exactly": ours_reads_plyfile, "glb_reads_back_exactly": glb_exact,
                  "plyfile_version": importlib.metadata.version("plyfile"),
                  "trimesh_version": trimesh.__version__}
    print(f"{len(pts):,} points: PLY ours {t_ours * 1000:.0f} ms {result['ply_ours_bytes']:,} B, plyfile "
          f"{t_theirs * 1000:.0f} ms {result['ply_plyfile_bytes']:,} B; plyfile reads ours exactly: {plyfile_reads_ours}, "
          f"ours reads plyfile's: {ours_reads_plyfile}; GLB ours {t_glb * 1000:.0f} ms {result['glb_ours_bytes']:,} B "
          f"(trimesh reads it back exactly: {glb_exact}), trimesh's exporter {t_tri * 1000:.0f} ms "
          f"{result['glb_trimesh_bytes']:,} B")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
