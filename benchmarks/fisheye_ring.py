"""A SweepNet-like ring of four 220° fisheyes on held-out synthetic scenes, with ground truth.

``../shared/realdata``'s 4-fisheye capture has no ground truth; this renders the same kind of rig (four equidistant
220° fisheyes 0.2 m from the centre, 90° apart, looking outward; ``--size`` px square images) in the project's
scenes, clean or in capture mode (:mod:`mcpdepth.synth.capture`: the rig file gets the calibration error and is
self-calibrated from the images first with ``--refine``), runs the default ``predict`` at ``--height`` and
evaluates the range in the reference fisheye's ERP grid as ``benchmarks/pipeline.py`` does (coverage of the
observable pixels). The reference fisheye's own image covers about three quarters of the sphere; behind it (its
*blank surround*, :meth:`mcpdepth.pipeline.RigGeometry.reference_sees`) only the other cameras' pairs see, and
the errors and coverage there are reported apart, and so are the near field (closer than the rig's longest
baseline, 0.4 m) and the rest.

    .venv/bin/python benchmarks/fisheye_ring.py --scenes 3 --capture all --refine       # about 2 minutes
    .venv/bin/python benchmarks/fisheye_ring.py --scenes 3 --set fill_blind_surround=true

Prints one row per scene and the means per kind, then ONE JSON line with everything.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pipeline import config_overrides, observability  # noqa: E402


def fisheye_ring(size: int, radius: float = 0.2, fov_deg: float = 220.0):
    """Four equidistant fisheyes of ``size`` x ``size`` px, ``radius`` m from the centre, looking outward."""
    from mcpdepth.rig import rig_from_json

    f = (size / 2) / math.radians(fov_deg / 2)
    cameras = []
    for i, deg in enumerate((0, 90, 180, 270)):
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        cameras.append({"name": f"cam{i + 1}", "position": [radius * s, 0.0, radius * c],
                        "rotation": [[c, 0, s], [0, 1, 0], [-s, 0, c]], "model": "equidistant", "fx": f, "fy": f,
                        "cx": size / 2 - 0.5, "cy": size / 2 - 0.5, "fov_deg": fov_deg, "image_size": [size, size]})
    return rig_from_json({"reference": "cam1", "cameras": cameras})


def _mean(values) -> float:
    """The mean of the finite ``values`` (NaN: a part no scene has, e.g. no near field)."""
    finite = [float(v) for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _json_safe(x):
    """NaN -> None, recursively: the JSON line stays strict JSON."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_safe(v) for v in x]
    return None if isinstance(x, float) and not np.isfinite(x) else x


def main(argv=None) -> int:
    from mcpdepth.cameras import camera_projection
    from mcpdepth.cli.demo import HELD_OUT_SEED, max_depth_for
    from mcpdepth.matching import SGBMMatcher
    from mcpdepth.metrics import depth_metrics
    from mcpdepth.pipeline import PipelineConfig, predict, sees_in_grid
    from mcpdepth.synth import make_scene
    from mcpdepth.synth.capture import calibration_error, parse_effects, photometric, plain_scene
    from mcpdepth.synth.ground_truth import view_camera
    from mcpdepth.synth.render import render_camera, render_range
    from mcpdepth.synth.scene import OUTDOOR_MAX_RANGE_M

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--kinds", nargs="*", default=["indoor", "outdoor"], choices=["indoor", "outdoor"])
    ap.add_argument("--size", type=int, default=640, help="fisheye image side (px)")
    ap.add_argument("--height", type=int, default=512, help="output ERP height")
    ap.add_argument("--seed", type=int, default=HELD_OUT_SEED + 5000)  # 95000: the figures of docs/results.md al
    ap.add_argument("--capture", default="", help="capture-mode effects, as benchmarks/pipeline.py --capture")
    ap.add_argument("--refine", action="store_true", help="self-calibrate the rig from the images first")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="override PipelineConfig fields")
    args = ap.parse_args(argv)
    config = PipelineConfig(height=args.height)
    config = dataclasses.replace(config, **config_overrides(args.set, config))
    effects = parse_effects(args.capture)
    rig = fisheye_ring(args.size)
    ref = rig.reference_camera
    rows, summary = [], {}
    for kind in args.kinds:
        max_depth = max_depth_for(kind)
        for i in range(args.scenes):
            seed = args.seed + 37 * i + (kind == "outdoor")
            scene = make_scene(seed, kind, rig)
            if effects is not None:
                scene = plain_scene(scene, seed, effects)
            images = {}
            for k, cam in enumerate(rig.cameras):
                rgb, _ = render_camera(scene, cam, camera_projection(cam, args.size, args.size))
                images[cam.name] = photometric(rgb, seed, k, effects) if effects is not None else rgb
            given = calibration_error(rig, seed, effects) if effects is not None else rig
            t0 = time.perf_counter()
            if args.refine:
                from mcpdepth.calibration.refine import refine_rig

                given = refine_rig(given, images, pair_height=min(2 * args.height, 512),
                                   subpixel_height=2 * args.height).rig
            pred = predict(given, images, SGBMMatcher(), config)
            seconds = time.perf_counter() - t0
            gt = render_range(scene, view_camera("reference", ref.position, ref.rotation), pred.grid)
            evaluated, observable, near = observability(kind, rig, seed, gt, pred.grid, max_depth)
            sees = sees_in_grid(ref, (args.size, args.size), pred.grid)
            row = {"kind": kind, "seed": seed, "seconds": seconds}
            for part, mask in (("all", observable), ("front", observable & sees), ("behind", observable & ~sees),
                               ("near", observable & near), ("far", observable & ~near)):
                m = depth_metrics(pred.depth, gt, max_depth=max_depth, mask=mask)
                row[part] = {"absrel": m["absrel"], "delta1": m["delta1"], "coverage": m["coverage"],
                             "share": float(mask.sum() / max(evaluated.sum(), 1))}
            row["measured"] = float((pred.measured & evaluated).sum() / max(evaluated.sum(), 1))
            sky = gt >= np.float32(OUTDOOR_MAX_RANGE_M)  # the renderer's sky: no surface, any range is wrong
            row["sky_filled"] = float(((pred.depth > 0) & sky).sum() / sky.sum()) if sky.any() else None
            rows.append(row)
            parts = [f"AbsRel {row['all']['absrel']:.4f} δ1 {row['all']['delta1']:.1f} % coverage "
                     f"{100 * row['all']['coverage']:.1f} % of observable",
                     f"in front of the reference {row['front']['absrel']:.4f} / {100 * row['front']['coverage']:.1f} %",
                     f"behind it ({100 * row['behind']['share']:.0f} % of the view) {row['behind']['absrel']:.4f} / "
                     f"{100 * row['behind']['coverage']:.1f} %",
                     f"near field ({100 * row['near']['share']:.1f} %) {row['near']['absrel']:.4f}, far "
                     f"{row['far']['absrel']:.4f}", f"measured {100 * row['measured']:.1f} %"]
            if row["sky_filled"] is not None:
                parts.append(f"sky given a range {100 * row['sky_filled']:.1f} %")
            print(f"{kind:8s} seed {seed}: " + " | ".join(parts + [f"{seconds:.1f} s"]), flush=True)
        mine = [r for r in rows if r["kind"] == kind]
        summary[kind] = {part: {key: _mean([r[part][key] for r in mine])
                                for key in ("absrel", "delta1", "coverage", "share")}
                         for part in ("all", "front", "behind", "near", "far")}
        summary[kind]["seconds"] = float(np.mean([r["seconds"] for r in mine]))
        summary[kind]["sky_filled"] = _mean([r["sky_filled"] for r in mine])
        s = summary[kind]
        print(f"{kind:8s} mean: AbsRel {s['all']['absrel']:.4f} δ1 {s['all']['delta1']:.1f} % coverage "
              f"{100 * s['all']['coverage']:.1f} % | behind the reference {s['behind']['absrel']:.4f} / "
              f"{100 * s['behind']['coverage']:.1f} % | near field {s['near']['absrel']:.4f}, far field "
              f"{s['far']['absrel']:.4f} | " + (f"sky given a range {100 * s['sky_filled']:.1f} % | "
                                                 if np.isfinite(s["sky_filled"]) else "") + f"{s['seconds']:.1f} s",
              flush=True)
    print(json.dumps(_json_safe({"benchmark": "fisheye_ring", "capture": args.capture, "refine": args.refine,
                                 "size": args.size, "height": args.height, "set": args.set, "summary": summary,
                                 "scenes": rows})))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
