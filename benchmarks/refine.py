"""Self-calibration alone: how much of a rig file's rotation error the images take out, and at what cost.

    python benchmarks/refine.py [--suite capture|clean|all] [--scenes 3] [--height 512] [--pair-height 512]
                                [--capture calibration] [--exact]

Renders the cases of ``benchmarks/pipeline.py`` (same seeds, same rigs) with capture mode's effects
(``--capture``, default the calibration error only), gives :func:`mcpdepth.calibration.refine.refine_rig` the
rig file with the error, and compares each non-reference camera's rotation after refinement with the exact
rig, relative to the reference camera (the gauge the refinement keeps). ``--exact`` gives it the exact rig
instead: the correction it then applies is noise it invented (it should be none).

No matching or fusion runs, so a whole suite takes a few minutes. Prints per case the worst and mean camera
rotation error before and after (degrees), matches and seconds, and ends with one JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np


def relative_errors(used, exact) -> list[float]:
    """Each non-reference camera's rotation error (deg) relative to the reference camera."""
    from mcpdepth.geometry.rotation import rotation_angle_deg

    ref_u, ref_e = used.reference_camera.rotation, exact.reference_camera.rotation
    out = []
    for c in exact.cameras:
        if c.name == exact.reference:
            continue
        # camera-to-reference rotations compared: R_ref^T R_cam
        a = np.asarray(ref_u).T @ np.asarray(used.camera(c.name).rotation)
        b = np.asarray(ref_e).T @ np.asarray(c.rotation)
        out.append(rotation_angle_deg(a @ b.T))
    return out


def _pipeline_cases():
    """``benchmarks/pipeline.py``'s cases and suites, loaded from its file (no change to ``sys.path``)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_benchmark_pipeline", Path(__file__).with_name("pipeline.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.CASES, module.SUITES


def main(argv=None) -> int:
    CASES, SUITES = _pipeline_cases()

    from mcpdepth.calibration.refine import refine_rig
    from mcpdepth.cli.demo import HELD_OUT_SEED
    from mcpdepth.synth import builtin_rig, make_scene, render_rig
    from mcpdepth.synth.capture import calibration_error, parse_effects, photometric, plain_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", choices=["capture", "clean", "all"], default="capture")
    ap.add_argument("--cases", nargs="*", help="cases of benchmarks/pipeline.py (default: the suite's)")
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--height", type=int, default=512, help="ERP rows of the cameras")
    ap.add_argument("--pair-height", type=int, default=512, help="rows of the pairs the features are matched on")
    ap.add_argument("--subpixel-height", type=int, default=None,
                    help="the matches' last Lucas-Kanade at this many rows (refine_rig's subpixel_height)")
    ap.add_argument("--capture", default="calibration", help="capture-mode effects (synth --capture)")
    ap.add_argument("--exact", action="store_true", help="give the refinement the exact rig")
    ap.add_argument("--rotation-only", action="store_true", help="the rig file's error in rotation only (centres exact)")
    ap.add_argument("--seed", type=int, default=HELD_OUT_SEED + 500, help="as benchmarks/pipeline.py's --seed")
    args = ap.parse_args(argv)
    capture = parse_effects(args.capture)
    if args.rotation_only and capture is not None:
        capture = dataclasses.replace(capture, position_mm=None)
    cases = list(SUITES["capture"]) + list(SUITES["clean"]) if args.suite == "all" else list(SUITES[args.suite])
    cases = args.cases or cases
    rows = []
    print(f"{'case':28s} {'before max/mean °':>18s} {'after max/mean °':>17s} {'matches':>8s} {'s':>5s}  applied")
    for name in dict.fromkeys(cases):
        kind, rig_name, baseline, rotate = CASES[name]
        before, after, seconds, matches, applied = [], [], [], [], 0
        for i in range(args.scenes):
            seed = args.seed + 37 * i + list(CASES).index(name)  # benchmarks/pipeline.py's scenes
            rig = builtin_rig(rig_name, baseline=baseline, rotate=rotate, seed=seed)
            scene = make_scene(seed, kind, rig)
            if capture is not None:
                scene = plain_scene(scene, seed, capture)
            rendered = render_rig(scene, rig, args.height)
            images = {c.name: rendered[c.name][0] for c in rig.cameras}
            given = rig
            if capture is not None:
                images = {c.name: photometric(images[c.name], seed, k, capture) for k, c in enumerate(rig.cameras)}
                given = rig if args.exact else calibration_error(rig, seed, capture)
            t = time.perf_counter()
            result = refine_rig(given, images, pair_height=args.pair_height, subpixel_height=args.subpixel_height)
            seconds.append(time.perf_counter() - t)
            before.append(relative_errors(given, rig))
            after.append(relative_errors(result.rig, rig))
            matches.append(sum(result.matches.values()))
            applied += int(result.applied)
        b, a = np.concatenate(before), np.concatenate(after)
        row = {"case": name, "before_max": float(b.max()), "before_mean": float(b.mean()), "after_max": float(a.max()),
               "after_mean": float(a.mean()), "matches": float(np.mean(matches)), "seconds": float(np.mean(seconds)),
               "applied": applied, "scenes": args.scenes}
        rows.append(row)
        print(f"{name:28s} {row['before_max']:8.3f} / {row['before_mean']:.3f}   {row['after_max']:7.3f} / "
              f"{row['after_mean']:.3f} {row['matches']:8.0f} {row['seconds']:5.2f}  {applied}/{args.scenes}",
              flush=True)
    worst = max(r["after_max"] for r in rows)
    within = sum(r["after_max"] <= 0.03 for r in rows)
    print(f"worst camera after refinement: {worst:.3f}°; cases with every camera within 0.03°: {within}/{len(rows)}")
    print(json.dumps({"suite": args.suite, "capture": args.capture, "exact": args.exact, "height": args.height,
                      "pair_height": args.pair_height, "subpixel_height": args.subpixel_height, "scenes": args.scenes, "worst_after_deg": worst,
                      "cases_within_0.03": within, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
