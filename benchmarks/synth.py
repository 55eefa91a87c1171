"""Benchmark of the synthetic renderer: seconds per 512x1024 ERP camera (color + range), indoor and outdoor.

Reports wall-clock time and this process's CPU time (numpy runs on one core, so on a machine shared
with other jobs the CPU time is what an idle machine's wall clock would show). The target is <= 2 s
per camera. Also times the ground truth of one cylindrical pair (1024x512) and supersampling.
Prints figures, then ONE JSON line.

    .venv/bin/python benchmarks/synth.py [--height 512] [--scenes 2] [--supersample 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from mcpdepth.geometry import ERP
from mcpdepth.pairs import pair_projection
from mcpdepth.synth import builtin_rig, make_scene, pair_ground_truth, render_camera


def timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--height", type=int, default=512)
    ap.add_argument("--scenes", type=int, default=2, help="scenes per kind")
    ap.add_argument("--supersample", type=int, default=2)
    args = ap.parse_args()
    rig = builtin_rig("square")
    erp = ERP(args.height, 2 * args.height)
    result: dict = {"height": args.height, "width": 2 * args.height}
    for kind in ("indoor", "outdoor"):
        walls, cpus = [], []
        for seed in range(args.scenes):
            scene = make_scene(seed, kind, rig)
            _, wall, cpu = timed(lambda: render_camera(scene, rig.cameras[0], erp))
            walls.append(wall)
            cpus.append(cpu)
            print(f"{kind} seed {seed}: {len(scene.primitives)} primitives, {wall:.2f} s wall, {cpu:.2f} s CPU")
        result[f"{kind}_wall_s"] = round(statistics.median(walls), 3)
        result[f"{kind}_cpu_s"] = round(statistics.median(cpus), 3)
    scene = make_scene(0, "outdoor", rig)
    _, wall, cpu = timed(lambda: render_camera(scene, rig.cameras[0], erp, supersample=args.supersample))
    print(f"outdoor supersample {args.supersample}: {wall:.2f} s wall, {cpu:.2f} s CPU")
    result["outdoor_supersample"] = args.supersample
    result["outdoor_supersample_cpu_s"] = round(cpu, 3)
    cyl = pair_projection(2 * args.height, "cylindrical")
    _, wall, cpu = timed(lambda: pair_ground_truth(scene, rig.pairs()[0], cyl))
    print(f"pair ground truth {cyl.height}x{cyl.width} (cast from L + visibility from R): {wall:.2f} s wall, {cpu:.2f} s CPU")
    result["pair_gt_cpu_s"] = round(cpu, 3)
    result["target_s_per_camera"] = 2.0
    result["meets_target_cpu"] = max(result["indoor_cpu_s"], result["outdoor_cpu_s"]) <= 2.0
    print(json.dumps({"benchmark": "synth", **result}))


if __name__ == "__main__":
    main()
