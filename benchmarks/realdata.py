"""The default ``predict`` on the real captures of ``../shared/realdata`` (no ground truth): coverage, time, pictures.

For each capture (360SD-Net's top-bottom ERP pairs hall, room, stairs; SweepNet's 4-fisheye rig, frame 00001
at 512 rows) it self-calibrates and predicts as ``mcpdepth predict`` does, and writes into ``--out``: the
colourized depth, the confidence, the measured mask and a view of the point cloud from above (a floor plan,
the ceiling left out), coloured by height (the captures' own pixels are not copied: their licences are the captures' own).
It prints per capture the coverage of the view, the measured part, the time, and, where pairs overlap
(the SweepNet rig), the median relative disagreement of the pairs' ranges at the pixels two pairs measured,
with this version's pair matching and without the tone mapping (``--before``, the previous default).
Ends with one JSON line.

    .venv/bin/python benchmarks/realdata.py --out /tmp/realdata [--before] [--only sweepnet]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def captures(root: Path):
    """``name -> (rig, images, output height or None)`` of every capture found under ``root``."""
    from mcpdepth.calibration import rig_from_ocamcalib
    from mcpdepth.cli.rig import DEFAULT_TOP_BOTTOM_BASELINE_M, top_bottom_rig
    from mcpdepth.io.images import read_image
    from mcpdepth.rig import rig_from_json

    out = {}
    sd = root / "360sd-realworld"
    for scene in ("hall", "room", "stairs"):
        if (sd / "image_up" / f"{scene}.png").is_file():
            rig = rig_from_json(top_bottom_rig(DEFAULT_TOP_BOTTOM_BASELINE_M))
            out[f"360sd-{scene}"] = (rig, {n: read_image(sd / f"image_{n}" / f"{scene}.png") for n in ("up", "down")},
                                     None)
    sweep = root / "sweepnet-real-indoor"
    if (sweep / "poses.txt").is_file():
        rig = rig_from_json(rig_from_ocamcalib(sweep, fov_deg=220))
        out["sweepnet-00001"] = (rig, {c.name: read_image(sweep / c.name / "00001.png") for c in rig.cameras}, 512)
    return out


def two_pairs(prediction) -> np.ndarray:
    """``(H, W)`` bool: pixels where two or more pairs gave a range."""
    return (np.stack([p.range for p in prediction.pairs]) > 0).sum(0) >= 2


def pair_disagreement(prediction, where: np.ndarray | None = None) -> tuple[float, int]:
    """Median relative range difference between pairs at the pixels two or more pairs measured (within
    ``where``), and their count."""
    r = np.stack([p.range for p in prediction.pairs])
    both = two_pairs(prediction) & (True if where is None else where)
    if not both.any():
        return float("nan"), 0
    vals = np.where(r > 0, r, np.nan)[:, both]
    lo, hi = np.nanmin(vals, 0), np.nanmax(vals, 0)
    return float(np.median((hi - lo) / lo)), int(both.sum())


def main(argv=None) -> int:
    from mcpdepth.calibration.refine import refine_rig
    from mcpdepth.io.images import write_image
    from mcpdepth.matching import SGBMMatcher
    from mcpdepth.pipeline import PipelineConfig, output_size, predict, range_to_points
    from mcpdepth.visualize import colorize, colorize_confidence, colorize_depth, render_points

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=REAL)
    ap.add_argument("--out", type=Path, required=True, help="folder for the pictures")
    ap.add_argument("--before", action="store_true", help="also run without the tone mapping and the completion")
    ap.add_argument("--only", default="", help="only the captures whose name contains this")
    args = ap.parse_args(argv)
    found = {k: v for k, v in captures(args.root).items() if args.only in k}
    if not found:
        print(f"no captures under {args.root}")
        print(json.dumps({"benchmark": "realdata", "captures": {}}))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    matcher = SGBMMatcher()
    results = {}
    for name, (rig, images, height) in found.items():
        runs = {"default": PipelineConfig(height=height)}
        if args.before:
            runs["before"] = PipelineConfig(height=height, match_tones=False, complete=False)
        results[name] = {}
        preds = {}
        for run, config in runs.items():
            t0 = time.perf_counter()
            _, pair_height = output_size(rig, images, config)
            refined = refine_rig(rig, images, pair_height=min(pair_height, 512), subpixel_height=pair_height).rig
            pred = predict(refined, images, matcher, config)
            seconds = time.perf_counter() - t0
            preds[run] = pred
            disagreement, n = pair_disagreement(pred)
            known = pred.depth > 0
            res = {"coverage": float(known.mean()), "seconds": seconds, "pair_disagreement": disagreement,
                   "pixels_two_pairs": n, "size": list(pred.grid.shape),
                   "measured": float(pred.measured.mean()) if pred.measured is not None else float(known.mean())}
            results[name][run] = res
            print(f"{name} ({run}): coverage {res['coverage']:.1%} (measured {res['measured']:.1%}), {seconds:.1f} s, "
                  f"{len(pred.pairs)} pairs" + (f", pairs disagree by {disagreement:.3f} (median, {n} px)" if n else ""),
                  flush=True)
            if run != "default":
                continue
            far = float(np.percentile(pred.depth[known], 98)) if known.any() else 10.0
            write_image(args.out / f"{name}_depth.png", colorize_depth(pred.depth, far))
            write_image(args.out / f"{name}_confidence.png", colorize_confidence(pred.confidence))
            mask = np.where(pred.measured if pred.measured is not None else known, 255, 0).astype(np.uint8)
            write_image(args.out / f"{name}_measured.png", mask)
            pts, _ = range_to_points(pred.depth, pred.grid, None, stride=2)
            # a floor plan: from above the reference camera (y is down in its frame), the ceiling left out,
            # coloured by height (blue floor to red at the camera's height)
            keep = (np.linalg.norm(pts, axis=1) < far) & (pts[:, 1] > 0.1)
            floor = float(np.percentile(pts[keep, 1], 95)) if keep.any() else 1.0
            cols = colorize(floor - pts[keep, 1][None], 0.0, floor)[0]
            view = render_points(pts[keep], cols, eye=(0.0, -far, 0.0), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0),
                                 fov_deg=90.0)
            write_image(args.out / f"{name}_points.png", view)
        if len(preds) == 2 and len(preds["default"].pairs) > 1:  # the same pixels in both runs
            common = two_pairs(preds["default"]) & two_pairs(preds["before"])
            for run, pred in preds.items():
                d, n = pair_disagreement(pred, common)
                results[name][run]["pair_disagreement_common"] = d
            print(f"    on the {n} pixels two pairs measured in both runs: pairs disagree by "
                  f"{results[name]['default']['pair_disagreement_common']:.3f} (default) vs "
                  f"{results[name]['before']['pair_disagreement_common']:.3f} (before)", flush=True)
    print(json.dumps({"benchmark": "realdata", "captures": _finite(results)}))
    return 0


def _finite(x):
    """NaN -> None, so that the JSON line is strict JSON."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    return None if isinstance(x, float) and x != x else x


if __name__ == "__main__":
    raise SystemExit(main())
