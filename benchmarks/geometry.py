"""Projection geometry speed on 1024 x 512 pair images (Deep360 size): applying cached maps, building them,
and a per-pixel Python loop as the reference. Prints figures, then one JSON line.

    .venv/bin/python benchmarks/geometry.py [--repeat 20]

Targets: <= 5 ms to apply a cached map, <= 100 ms to build one. Times are the best of ``--repeat`` runs
(the CPU is shared, so the best run is the least disturbed one).
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from mcpdepth.geometry import ERP, Cassini, Cylindrical, build_map, remap
from mcpdepth.geometry.base import cached_rays
from mcpdepth.geometry.remap import clear_cache, map_coordinates
from mcpdepth.geometry.stereo import cassini_to_cylindrical_disparity
from mcpdepth.pairs import rectification_map, rectify_pair
from mcpdepth.rig import make_rig


def best_ms(fn, repeat: int) -> float:
    fn()  # warm-up (caches, allocations)
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best * 1e3


def rotated_pair():
    """Two cameras with different orientations and a baseline off every camera axis."""
    c, s = math.cos(0.3), math.sin(0.3)
    return make_rig({"L": (0, 0, 0), "R": (0.6, 0.1, 0.3)},
                    rotations={"R": [[c, 0, s], [0, 1, 0], [-s, 0, c]]}).pairs()[0]


def python_loop_cassini_to_cylinder(img: np.ndarray, cas: Cassini, cyl: Cylindrical, rows: int) -> np.ndarray:
    """Per-pixel reference: ray of each cylinder pixel -> Cassini coordinates -> bilinear sample (wrapping rows)."""
    out = np.zeros((rows, cyl.width, img.shape[2]), np.float64)
    for i in range(rows):
        theta = (i + 0.5) * 2 * math.pi / cyl.height - math.pi
        for j in range(cyl.width):
            t = (j + 0.5 - cyl.width / 2) / cyl.radius
            n = math.sqrt(1 + t * t)
            x, y, z = t / n, math.sin(theta) / n, math.cos(theta) / n
            phi = math.atan2(x, math.sqrt(y * y + z * z))
            u = (phi + math.pi / 2) * cas.width / math.pi - 0.5
            v = (math.atan2(y, z) + math.pi) * cas.height / (2 * math.pi) - 0.5
            u = min(max(u, 0.0), cas.width - 1.0)
            j0, i0 = min(int(math.floor(u)), cas.width - 2), int(math.floor(v))
            fu, fv = u - j0, v - i0
            i0, i1 = i0 % cas.height, (i0 + 1) % cas.height
            for k in range(img.shape[2]):
                top = img[i0, j0, k] * (1 - fu) + img[i0, j0 + 1, k] * fu
                bot = img[i1, j0, k] * (1 - fu) + img[i1, j0 + 1, k] * fu
                out[i, j, k] = top * (1 - fv) + bot * fv
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--loop-rows", type=int, default=4, help="rows the Python-loop reference converts")
    args = parser.parse_args()
    gen = np.random.default_rng(0)
    h = 1024
    cas, cyl = Cassini(h, h // 2), Cylindrical.for_pair(h)
    erp = ERP(h // 2, h)
    rgb = gen.integers(0, 256, size=(h, h // 2, 3), dtype=np.uint8)
    disp = gen.uniform(0, 192, size=(h, h // 2)).astype(np.float32)
    erp_l = gen.integers(0, 256, size=(h // 2, h, 3), dtype=np.uint8)
    erp_r = gen.integers(0, 256, size=(h // 2, h, 3), dtype=np.uint8)
    pair = rotated_pair()

    smap = build_map(cas, cyl)
    rgb_ms = best_ms(lambda: remap(rgb, smap), args.repeat)
    disp_ms = best_ms(lambda: cassini_to_cylindrical_disparity(disp, cas, cyl), args.repeat)
    disp_remap_ms = best_ms(lambda: remap(disp, smap, "nearest"), args.repeat)
    rectification_map(pair.left, erp.shape, pair, cyl)
    rectification_map(pair.right, erp.shape, pair, cyl)
    pair_ms = best_ms(lambda: rectify_pair(erp_l, erp_r, pair, cyl), args.repeat)

    rot = pair.camera_to_pair(pair.left).T

    def build():
        clear_cache()
        build_map(erp, cyl, rot)

    build_ms = best_ms(build, max(args.repeat // 4, 3))  # the destination's rays stay cached, as for a rig's pairs

    def build_cold():
        clear_cache()
        cached_rays.cache_clear()
        build_map(erp, cyl, rot)

    build_cold_ms = best_ms(build_cold, max(args.repeat // 4, 3))
    build_cas_ms = best_ms(lambda: (clear_cache(), build_map(cas, cyl)), max(args.repeat // 4, 3))

    def build64():
        map_coordinates(erp, cyl, rot, np.float64)

    build64_ms = best_ms(build64, 3)
    u32, v32, ok32 = map_coordinates(erp, cyl, rot, np.float32)
    u64, v64, ok64 = map_coordinates(erp, cyl, rot, np.float64)
    both = ok32 & ok64
    du = np.abs(u32 - u64)[both]
    du = np.minimum(du, erp.width - du)
    dv = np.abs(v32 - v64)[both]
    err = np.maximum(du, dv)
    map_err_max, map_err_p99 = float(err.max()), float(np.quantile(err, 0.99))

    t = time.perf_counter()
    ref = python_loop_cassini_to_cylinder(rgb.astype(np.float64), cas, cyl, args.loop_rows)
    loop_ms = (time.perf_counter() - t) * 1e3 * (cyl.height / args.loop_rows)
    # the reference agrees with the library (up to OpenCV's 1/32-pixel bilinear weights and uint8 rounding)
    loop_diff = float(np.abs(ref - remap(rgb, smap)[:args.loop_rows].astype(np.float64)).max())
    speedup_apply = loop_ms / rgb_ms
    speedup_build = loop_ms / (rgb_ms + build_cas_ms)

    print(f"image size                        : {h} x {h // 2} pair images, {h // 2} x {h} ERP")
    print(f"cassini -> cylindrical RGB (map)  : {rgb_ms:8.2f} ms")
    print(f"cassini -> cylindrical disparity  : {disp_ms:8.2f} ms  (values converted; nearest remap alone "
          f"{disp_remap_ms:.2f} ms)")
    print(f"ERP -> cylindrical, rotated pair  : {pair_ms:8.2f} ms  (both images)")
    print(f"map build ERP -> cylinder rotated : {build_ms:8.2f} ms  (the cylinder's rays cached; computed too: "
          f"{build_cold_ms:.1f} ms; float64 coordinates: {build64_ms:.1f} ms)")
    print(f"map build Cassini -> cylinder     : {build_cas_ms:8.2f} ms")
    print(f"float32 map error vs float64      : max {map_err_max:.2e} px, 99% {map_err_p99:.2e} px")
    print(f"python loop (extrapolated)        : {loop_ms:8.0f} ms  from {args.loop_rows} rows; max diff "
          f"{loop_diff:.2f} (uint8 levels)")
    print(f"speedup vs loop                   : {speedup_apply:8.0f}x cached map, {speedup_build:.0f}x build + apply")
    print(json.dumps({
        "cassini_to_cylindrical_rgb_ms": round(rgb_ms, 3),
        "cassini_to_cylindrical_disp_ms": round(disp_ms, 3),
        "cassini_to_cylindrical_disp_remap_ms": round(disp_remap_ms, 3),
        "erp_to_cylindrical_pair_ms": round(pair_ms, 3),
        "map_build_ms": round(build_ms, 3),
        "map_build_cold_ms": round(build_cold_ms, 3),
        "map_build_cassini_ms": round(build_cas_ms, 3),
        "map_build_float64_ms": round(build64_ms, 3),
        "map_float32_err_max_px": map_err_max,
        "map_float32_err_p99_px": map_err_p99,
        "python_loop_extrapolated_ms": round(loop_ms, 1),
        "speedup_vs_loop_cached": round(speedup_apply, 1),
        "speedup_vs_loop_build_and_apply": round(speedup_build, 1),
        "targets_met": bool(rgb_ms <= 5 and pair_ms / 2 <= 5 and build_ms <= 100),
    }))


if __name__ == "__main__":
    main()
