"""``mcpdepth demo``: render a built-in rig in a synthetic scene, predict, evaluate, and show it all.

With no arguments: the 4-camera square rig in an outdoor scene at 512x1024, the best backend available
(shipped network weights if present, else SGBM), the paper's depth metrics against the rendered ground
truth, disparity metrics per pair in the Cassini domain (the cylindrical disparity converted with
:func:`~mcpdepth.geometry.stereo.cylindrical_to_cassini_disparity`, compared on the central columns
that the cylinder sees), a summary figure and the prediction's files in ``./mcpdepth-demo``.
``--scenes N`` evaluates N held-out scenes instead and prints their table (no files but the summary JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from .predict import (add_backend_arguments, check_backend_arguments, check_device, check_precision, describe_matcher,
                      resolve_fusion)

if TYPE_CHECKING:
    from ..pipeline import Prediction

#: held-out scenes start here (training data generators use small seeds)
HELD_OUT_SEED = 90_000


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "demo", help="render a synthetic rig, predict its depth and evaluate it",
        description="Render a built-in camera rig in a procedural scene, run the full pipeline, print the paper's "
                    "metrics against the ground truth, and write a summary figure, the point cloud and the depth "
                    "maps into --out.")
    p.add_argument("--out", type=Path, default=Path("mcpdepth-demo"), help="output folder (default ./mcpdepth-demo)")
    p.add_argument("--rig", default="square", choices=["square", "triangle", "vertical"],
                   help="built-in rig: square (4 cameras, 1 m), triangle (3, 0.26 m), vertical (2, 0.2 m)")
    p.add_argument("--baseline", type=float, default=None, help="scale the rig so its first baseline is this (m)")
    p.add_argument("--kind", default="outdoor", choices=["indoor", "outdoor"], help="scene kind (default outdoor)")
    p.add_argument("--rotate", action="store_true", help="give every camera a random orientation")
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="scene seed")
    p.add_argument("--height", type=int, default=512, help="ERP rows of the rendered images (width 2x)")
    p.add_argument("--scenes", type=int, default=0, help="evaluate this many scenes (seed, seed+1, ...) and print a table")
    add_backend_arguments(p, matchers=("auto", "sgbm", "net", "onnx"), default_matcher="auto")
    p.set_defaults(func=run)
    return p


@dataclass
class SceneResult:
    """One evaluated scene: the prediction, the ground truth and the metric rows.

    ``seconds`` is the prediction's time, self-calibration included (``refine_seconds`` of it);
    ``refinement`` is the :class:`~mcpdepth.calibration.refine.Refinement` when one ran.
    """

    prediction: Prediction
    images: dict
    gt: np.ndarray
    depth: dict
    pairs: dict
    seconds: float
    refine_seconds: float = 0.0
    refinement: object = None


def max_depth_for(kind: str) -> float:
    """Evaluation range: indoor scenes end at 20 m; outdoors the sky (1000 m) is left out at 100 m."""
    return 20.0 if kind == "indoor" else 100.0


def pair_disparity_metrics(scene, pair_result) -> dict:
    """Disparity metrics of one pair in the Cassini domain, on the columns the cylinder covers."""
    from ..geometry.cassini import Cassini
    from ..geometry.stereo import cylindrical_to_cassini_disparity
    from ..metrics import disparity_metrics
    from ..synth import pair_ground_truth

    cyl = pair_result.projection
    cas = Cassini(height=cyl.height, width=cyl.height // 2)
    pred = cylindrical_to_cassini_disparity(pair_result.disparity.astype(np.float64), cyl, cas)
    gt, valid = pair_ground_truth(scene, pair_result.pair, cas, exclude_sky=True)
    phi = cas.column_to_phi(np.arange(cas.width, dtype=np.float64))
    central = np.abs(np.tan(phi)) * cyl.radius <= cyl.width / 2  # the cylinder's FoV
    mask = valid & central[None, :]
    return disparity_metrics(np.where(pred > 0, pred, np.nan), np.where(mask, gt, 0.0))


def evaluate_scene(kind: str, rig, seed: int, height: int, matcher, config=None, device: str = "cpu",
                   fusion_model=None, pair_metrics: bool = True, progress: bool = False, capture=None,
                   refine: bool = False) -> SceneResult:
    """Render ``rig`` in scene ``seed`` of ``kind``, predict and evaluate (depth in the reference ERP grid).

    ``capture`` (a :class:`~mcpdepth.synth.capture.CaptureEffects`) renders the scene as real cameras record
    it: photometric effects on the images, a calibration error in the rig the pipeline is given (the
    ground truth keeps the exact rig). ``refine`` self-calibrates that rig from the images first.
    """
    from ..metrics import depth_metrics
    from ..pipeline import predict
    from ..synth import make_scene, render_rig

    scene = make_scene(seed, kind, rig)
    if capture is not None:
        from ..synth.capture import calibration_error, photometric, plain_scene

        scene = plain_scene(scene, seed, capture)
    rendered = render_rig(scene, rig, height)
    images = {name: rgb for name, (rgb, _) in rendered.items()}
    gt = rendered[rig.reference][1]
    given = rig
    if capture is not None:
        images = {c.name: photometric(images[c.name], seed, i, capture) for i, c in enumerate(rig.cameras)}
        given = calibration_error(rig, seed, capture)
    t0 = time.perf_counter()
    refinement = None
    if refine:
        from ..calibration.refine import refine_rig

        refinement = refine_rig(given, images, pair_height=min(2 * height, 512), subpixel_height=2 * height)
        given = refinement.rig
    refine_seconds = time.perf_counter() - t0
    pred = predict(given, images, matcher, config, device=device, fusion_model=fusion_model, progress=progress)
    seconds = time.perf_counter() - t0
    depth = depth_metrics(pred.depth, gt, max_depth=max_depth_for(kind))
    pairs = {p.pair.name: pair_disparity_metrics(scene, p) for p in pred.pairs} if pair_metrics else {}
    return SceneResult(pred, images, gt, depth, pairs, seconds, refine_seconds, refinement)


def _backend(args):
    from ..matching.factory import create_matcher

    name = args.matcher
    if name == "auto":
        # The shipped CPU-trained mcp-lite works at 64 x 128 only (the demo renders 512 x 1024) and beats SGBM
        # there by less than the issue asks (docs/results.md), so it is used only when asked for (--matcher
        # net); weights of your own (--weights) are taken to be the better backend.
        name = "net" if args.weights else "sgbm"
    if args.flip_average and name != "net":
        raise InputError("--flip-average is for --matcher net (or --weights)")
    check_precision(args)
    # a network matches at the pair height it was trained at, its disparity scaled to the demo's pairs
    return create_matcher(name, args.weights, args.device, args.precision, args.flip_average, match_height="trained")


def run(args) -> int:
    from ..io.atomic import check_writable_dir, write_text_atomic
    from ..metrics import format_metrics_table, mean_metrics
    from ..pipeline import PipelineConfig, write_outputs
    from ..synth import builtin_rig
    from ..visualize import summary_figure

    if args.height < 16:
        raise InputError(f"--height must be at least 16, got {args.height}")
    if args.scenes < 0:
        raise InputError(f"--scenes must be >= 0, got {args.scenes}")
    if args.baseline is not None and not args.baseline > 0:
        raise InputError(f"--baseline must be positive, got {args.baseline}")
    if args.matcher != "auto":
        check_backend_arguments(args)
    check_device(args)  # "auto" too: it ran on and failed with a traceback
    matcher = _backend(args)
    rig = builtin_rig(args.rig, baseline=args.baseline, rotate=args.rotate, seed=args.seed)
    fusion, fusion_model = resolve_fusion(args, matcher.name, rig, args.height)
    out = check_writable_dir(args.out)  # after the backend's errors: a refused run leaves no folder
    config = PipelineConfig(fusion=fusion)
    what = f"{args.kind} scene, {args.rig} rig ({len(rig.cameras)} cameras{', rotated' if args.rotate else ''})"

    if args.scenes:
        rows, times = {}, []
        for i in range(args.scenes):
            seed = args.seed + i
            r = evaluate_scene(args.kind, builtin_rig(args.rig, baseline=args.baseline, rotate=args.rotate, seed=seed),
                               seed, args.height, matcher, config, args.device, fusion_model, pair_metrics=False)
            rows[f"seed {seed}"] = r.depth
            times.append(r.seconds)
        rows["mean"] = mean_metrics(list(rows.values()))
        print(f"{matcher.name}: {args.scenes} {what}, {args.height}x{2 * args.height} ERP")
        print(format_metrics_table(rows))
        summary = {"matcher": matcher.name, "kind": args.kind, "rig": args.rig, "scenes": args.scenes,
                   "predict_seconds_mean": float(np.mean(times)), **{k: rows["mean"][k] for k in rows["mean"]}}
        write_text_atomic(out / "metrics.json", json.dumps(_json_safe(summary), indent=1) + "\n")
        print(json.dumps(_json_safe(summary)))
        return 0

    t0 = time.perf_counter()
    print(f"rendering an {what} at {args.height}x{2 * args.height} ...", flush=True)
    r = evaluate_scene(args.kind, rig, args.seed, args.height, matcher, config, args.device, fusion_model,
                       progress=sys.stderr.isatty())
    pred = r.prediction
    print(f"predicted with {describe_matcher(matcher, 2 * args.height)} + {fusion} fusion in {r.seconds:.1f} s "
          f"({len(pred.pairs)} pairs)\n")
    print(f"depth (range) in {pred.reference.name}'s ERP grid, gt <= {max_depth_for(args.kind):g} m:")
    print(format_metrics_table({matcher.name: r.depth}))
    print("\ndisparity per pair, Cassini domain, central columns (the cylinder's FoV):")
    print(format_metrics_table(r.pairs))
    files = write_outputs(pred, out)
    gt_eval = np.where(r.gt <= max_depth_for(args.kind), r.gt, 0.0)
    figure = summary_figure(out / "summary.png", list(r.images.items()),
                            [(p.pair.name, p.disparity, p.confidence) for p in pred.pairs], pred.depth, gt_eval,
                            title=f"mcpdepth demo: {what}, {matcher.name}; AbsRel {r.depth['absrel']:.4f}, "
                                  f"d1 {r.depth['delta1']:.1f}%, coverage {r.depth['coverage']:.1%} of the scored pixels")
    metrics = {"matcher": matcher.name, "depth": r.depth, "pairs": r.pairs, "predict_seconds": r.seconds}
    write_text_atomic(out / "metrics.json", json.dumps(_json_safe(metrics), indent=1) + "\n")
    print(f"\nwrote {figure.name}, {', '.join(files)}, metrics.json to {out.resolve()} "
          f"({time.perf_counter() - t0:.0f} s in all)")
    return 0


def _json_safe(value):
    """NaN (a metric over no pixels) becomes null, so the file is strict JSON."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    return None if isinstance(value, float) and math.isnan(value) else value
