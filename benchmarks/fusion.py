"""Benchmark of stage 2 on CPU (or any device): splat six 1024x512 cylindrical pairs of the 4-camera
square into the reference camera's 512x1024 ERP grid, then fuse them without training.

Ground truth comes from an analytic scene (a box room with two spheres), so the figures also report
accuracy (median / 95th percentile relative range error) and coverage per footprint setting. Coverage is
given per pixel and per solid angle ("sphere"). Prints figures, then ONE JSON line.

    .venv/bin/python benchmarks/fusion.py [--height 512] [--repeat 3] [--threads N] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch

from mcpdepth.fusion import fuse_classical, splat_pair
from mcpdepth.geometry import ERP
from mcpdepth.geometry.stereo import range_to_cylindrical_disparity
from mcpdepth.pairs import pair_projection
from mcpdepth.rig import make_rig

SQUARE = {"cam0": (0.0, 0.0, 0.0), "cam1": (1.0, 0.0, 0.0), "cam2": (0.0, 0.0, -1.0), "cam3": (1.0, 0.0, -1.0)}
LO, HI = np.array([-3.0, -1.5, -4.0]), np.array([4.0, 1.2, 3.0])
SPHERES = (((0.5, 0.3, 1.5), 0.4), ((1.2, -0.2, -0.4), 0.15))


def scene_range(origin: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Range along unit rays from origin to the box room's walls or a sphere (closed form)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays > 0, (HI - origin) / rays, np.where(rays < 0, (LO - origin) / rays, np.inf)).min(-1)
    for c, rad in SPHERES:
        oc = np.asarray(c) - origin
        b = rays @ oc
        disc = b * b - (oc @ oc - rad * rad)
        root = np.sqrt(np.clip(disc, 0, None))
        hit = np.where(b - root > 1e-9, b - root, np.where(b + root > 1e-9, b + root, np.inf))
        t = np.minimum(t, np.where(disc > 0, hit, np.inf))
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=512, help="ERP rows of the reference grid (pairs: 2H x H)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave as is)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--footprints", type=int, nargs="+", default=[1, 2, 8], help="max_footprint settings to run")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    rig = make_rig(SQUARE)
    ref, pairs = rig.reference_camera, rig.pairs()
    grid = ERP(args.height, 2 * args.height)
    rays, _ = grid.rays()
    gt = scene_range(ref.position, rays)
    solid = np.cos(np.pi / 2 - (np.arange(grid.height) + 0.5) * np.pi / grid.height)[:, None].repeat(grid.width, 1)
    proj = pair_projection(2 * args.height, "cylindrical")
    prays, _ = proj.rays()
    disps = []
    for p in pairs:
        rng = scene_range(p.left.position, prays @ p.rotation.T)
        disps.append(torch.as_tensor(range_to_cylindrical_disparity(rng, proj, p.baseline), dtype=torch.float32,
                                     device=dev)[None])
    confs = [torch.ones_like(d) for d in disps]
    print(f"device {dev}, threads {torch.get_num_threads()}, {len(pairs)} pairs of {proj.height}x{proj.width} -> "
          f"ERP {grid.height}x{grid.width}")

    def stage(footprint: int):
        out = [splat_pair(d, c, p, proj, ref, grid, max_footprint=footprint) for d, c, p in zip(disps, confs, pairs)]
        r = torch.stack([o[0] for o in out], 1)
        c = torch.stack([o[1] for o in out], 1)
        return r, c

    result = {"threads": torch.get_num_threads(), "loadavg_1min": round(os.getloadavg()[0], 2), "pairs": len(pairs), "pair_shape": [proj.height, proj.width], "grid_shape": list(grid.shape)}
    for footprint in args.footprints:
        stage(footprint)  # warm the ray caches
        times, cpu = [], []
        for _ in range(args.repeat):
            if dev.type == "cuda":
                torch.cuda.synchronize()
            t0, c0 = time.perf_counter(), time.process_time()
            r, c = stage(footprint)
            if dev.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        fused, fconf = fuse_classical(r, c)
        t_fuse, c_fuse = time.perf_counter() - t0, time.process_time() - c0
        rn, fn = r.cpu().numpy()[0], fused.cpu().numpy()[0]
        cov_pair = float(np.mean([(x > 0).mean() for x in rn]))
        m = fn > 0
        rel = np.abs(fn[m] - gt[m]) / gt[m]
        key = f"fp{footprint}"
        result[f"{key}_splat6_s"] = round(statistics.median(times), 4)
        result[f"{key}_splat6_cpu_s"] = round(min(cpu), 4)
        result[f"{key}_fuse_s"] = round(t_fuse, 4)
        result[f"{key}_fuse_cpu_s"] = round(c_fuse, 4)
        result[f"{key}_pair_coverage"] = round(cov_pair, 4)
        result[f"{key}_fused_coverage_px"] = round(float(m.mean()), 5)
        result[f"{key}_fused_coverage_sphere"] = round(float((solid * m).sum() / solid.sum()), 5)
        result[f"{key}_median_relerr"] = float(f"{np.median(rel):.3g}")
        result[f"{key}_p95_relerr"] = float(f"{np.percentile(rel, 95):.3g}")
        print(f"max_footprint={footprint}: splat of {len(pairs)} pairs {statistics.median(times):.3f} s wall "
              f"(min {min(times):.3f}; {min(cpu):.3f} CPU-s), classical fusion {t_fuse:.3f} s ({c_fuse:.3f} CPU-s); "
              f"mean pair coverage {cov_pair:.3f}; "
              f"fused coverage {m.mean():.5f} of pixels, {(solid * m).sum() / solid.sum():.5f} of the sphere; "
              f"relative error median {np.median(rel):.2e}, p95 {np.percentile(rel, 95):.2e}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
