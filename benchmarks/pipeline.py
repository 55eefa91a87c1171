"""Acceptance figures of the training-free pipeline (SGBM + classical fusion) on held-out synthetic scenes.

For each case (scene kind, built-in rig, baseline, rotated cameras) it renders ``--scenes`` held-out scenes
at ``--height`` x 2 ``--height`` ERP, runs the pipeline and evaluates the fused range in the reference
camera's ERP grid (gt <= 20 m indoors, <= 100 m outdoors: the 1000 m sky is left out) with
:func:`mcpdepth.metrics.depth_metrics` (errors on the pixels the prediction covers, plus coverage).
Each case also reports coverage and errors when the fused confidence is thresholded (``--thresholds``):
the confidence ranks the pixels by reliability, so a user trades coverage for accuracy with it.
Two ceilings say what the figures can be compared with (both from the renderer's ground truth):
``observable`` is the fraction of evaluated pixels whose surface point some *other* camera sees (the rest
are occluded from every partner, e.g. the floor under a camera hidden by a near table: no stereo method
can measure them, so coverage above it is interpolation), and the errors are split into the near field
(range below the rig's longest baseline, where two views of a point differ by more than ~53°) and the rest.
``pair-measurable`` narrows ``observable`` to the points some pair's cylinders could measure at all
(:func:`pair_measurable`): for a 2-camera rig, not the cones around its baseline.
Prints one table row per case, then ONE JSON line with everything. A case is ``OK`` when it meets the clean
table's targets (:data:`TARGETS`), or in capture mode the capture targets (:data:`CAPTURE_TARGETS`: coverage of
the observable pixels for 3 or more cameras; a 2-camera rig is held to coverage of its pair-measurable pixels
only, as issue 17 asks, and its ``meets_accuracy_target`` says whether it also met the 3+ camera AbsRel and δ1).

    .venv/bin/python benchmarks/pipeline.py                 # the full matrix, 1 scene per case
    .venv/bin/python benchmarks/pipeline.py --scenes 2 --height 256 --cases indoor-triangle
    .venv/bin/python benchmarks/pipeline.py --scenes 3 --capture calibration --refine   # capture mode

``--capture`` renders the scenes as real cameras record them (:mod:`mcpdepth.synth.capture`): any of
``plain, exposure, white_balance, gamma, noise, jpeg, calibration``, or ``photometric`` (the five image
effects) or ``all``; the pipeline gets the rig file with the calibration error, the ground truth keeps the
exact rig. ``--suite capture`` runs the spec's six rigs instead of the README's nine.
``--refine`` self-calibrates the rig from the images before matching (:mod:`mcpdepth.calibration.refine`);
its time is part of ``predict`` and also reported alone, with each camera's recovered rotation error.
With the completion on (the default; ``--no-complete`` turns it off) each case also reports the measured and
the inferred pixels apart (``Prediction.measured``), how many unobservable pixels were filled, and the
completion's time. ``--no-tones`` matches without the pairs' tone mapping. Outdoors it also reports how much of
the sky (the renderer's 1000 m, left out of the metrics) was given a range: none of it should be.

``--matcher reference`` times the official weights' path (issue 22) where the weights themselves cannot be
had: checkpoints in the reference's layout (``MCPDepth_disparity_Deep360.tar``'s network, 272 disparities,
and ``MCPDepth_fusion_Deep360.tar``'s ModeFusion) with random weights are written, imported with
``mcpdepth weights import`` and run as ``predict --weights ... --fusion net --fusion-weights ...`` does: stage 1
on the native 1024-row pairs, the fusion in the first pair's Cassini grid. The errors are those of random
weights (meaningless); the time per stage is what the official weights would take.

    .venv/bin/python benchmarks/pipeline.py --matcher reference --cases indoor-square-0.5m --no-complete
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np

#: name -> (kind, rig, baseline or None for the rig's own, rotated)
CASES = {
    "indoor-triangle": ("indoor", "triangle", None, False),
    "indoor-triangle-rot": ("indoor", "triangle", None, True),
    "indoor-square-0.5m": ("indoor", "square", 0.5, False),
    "indoor-square-1m-rot": ("indoor", "square", None, True),
    "indoor-vertical": ("indoor", "vertical", None, False),
    "outdoor-square": ("outdoor", "square", None, False),
    "outdoor-square-rot": ("outdoor", "square", None, True),
    "outdoor-triangle-1m": ("outdoor", "triangle", 1.0, False),
    "outdoor-vertical-1m": ("outdoor", "vertical", 1.0, False),
}
#: the rigs of the capture-mode benchmark (``shared/spec/capture-mode.md``); the 0.3 m top-bottom pair is
#: the vertical rig at 0.3 m
CASES.update({
    "indoor-triangle-0.3m": ("indoor", "triangle", 0.3, False),
    "indoor-vertical-0.3m": ("indoor", "vertical", 0.3, False),
    "indoor-square-0.5m-rot": ("indoor", "square", 0.5, True),
    "outdoor-triangle-0.6m-rot": ("outdoor", "triangle", 0.6, True),
})
SUITES = {
    "clean": ("indoor-triangle", "indoor-triangle-rot", "indoor-square-0.5m", "indoor-square-1m-rot",
              "indoor-vertical", "outdoor-square", "outdoor-square-rot", "outdoor-triangle-1m", "outdoor-vertical-1m"),
    "capture": ("indoor-square-0.5m", "indoor-square-0.5m-rot", "indoor-triangle-0.3m", "indoor-vertical-0.3m",
                "outdoor-triangle-0.6m-rot", "outdoor-square"),
}


#: the clean table's acceptance thresholds, per kind: (max AbsRel, min delta1 %), and the coverage of the view a
#: rig of 3 or more cameras needs
TARGETS = {"indoor": (0.03, 97.0), "outdoor": (0.10, 90.0)}
MIN_COVERAGE_3PLUS = 0.98
#: capture mode's (issue 17): per kind as above; coverage of the observable pixels (3 or more cameras) or of the
#: pair-measurable ones (2 cameras)
CAPTURE_TARGETS = {"indoor": (0.035, 96.0), "outdoor": (0.06, 93.0)}
CAPTURE_MIN_OBSERVABLE = 0.97
CAPTURE_MIN_PAIR_MEASURABLE = 0.90


def accuracy_targets(kind: str, capture: bool) -> tuple[float, float]:
    """``(max AbsRel, min δ1 %)`` of a case of ``kind`` in the clean table or (``capture``) the capture suite."""
    return (CAPTURE_TARGETS if capture else TARGETS)[kind]


def judge(kind: str, cameras: int, capture: bool, metrics: dict, of_observable: float, of_measurable: float
          ) -> tuple[bool, bool]:
    """``(meets its targets, meets the AbsRel and δ1 targets)`` of a case's mean ``metrics`` (``absrel``,
    ``delta1`` %, ``coverage`` of the view) and coverages of its observable and pair-measurable pixels.

    Issue 17 asks a 2-camera rig's captures for coverage of what its pairs can measure only: its accuracy is
    reported, not judged. The clean table does not judge a 2-camera rig's coverage.
    """
    max_absrel, min_d1 = accuracy_targets(kind, capture)
    if capture:
        covered = (of_observable >= CAPTURE_MIN_OBSERVABLE if cameras >= 3 else
                   of_measurable >= CAPTURE_MIN_PAIR_MEASURABLE)
    else:
        covered = cameras < 3 or metrics["coverage"] >= MIN_COVERAGE_3PLUS
    accurate = metrics["absrel"] <= max_absrel and metrics["delta1"] >= min_d1
    return (covered if capture and cameras < 3 else accurate and covered), accurate


def max_baseline(rig) -> float:
    return max(p.baseline for p in rig.pairs())


def observability(kind: str, rig, seed: int, gt: np.ndarray, grid, max_depth: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masks ``(H, W)`` of the reference grid: the evaluated pixels, those some other camera sees, the near field.

    The reference pixel's surface point (from the ground-truth range) is cast toward every other camera's
    center; it is observable when nothing lies in between for at least one of them.
    """
    from mcpdepth.synth import make_scene
    from mcpdepth.synth.raycast import visible_from

    scene = make_scene(seed, kind, rig)  # the scene evaluate_scene rendered (deterministic by seed)
    ref = rig.reference_camera
    rays, _ = grid.rays()
    ok = np.isfinite(gt) & (gt > 0) & (gt <= max_depth)
    pts = (rays[ok] @ np.asarray(ref.rotation, np.float64).T) * gt[ok, None] + np.asarray(ref.position, np.float64)
    seen = np.zeros(len(pts), bool)
    for cam in rig.cameras:
        if cam.name != ref.name:
            seen |= visible_from(scene.primitives, cam.position, pts, rel_tol=1e-3, abs_tol=5e-3)
    obs = np.zeros(gt.shape, bool)
    obs[ok] = seen
    return ok, obs, ok & (gt < max_baseline(rig))


def pair_measurable(rig, prediction, images: dict, gt: np.ndarray, matcher, config) -> np.ndarray:
    """``(H, W)`` bool: pixels whose true surface point some pair of the exact rig could measure (both its
    cameras' images hold it and its disparity is resolvable, :func:`~mcpdepth.fusion.completion.pairs_covering`
    at the pipeline's pair height): what the cylinders can observe, e.g. not along a 2-camera rig's baseline."""
    from mcpdepth.fusion.completion import pairs_covering
    from mcpdepth.matching.base import min_resolvable_disparity

    pair_h = prediction.pairs[0].projection.height
    shapes = {name: image.shape[:2] for name, image in images.items()}
    depth = np.where(np.isfinite(gt) & (gt > 0), gt, 0.0)
    count = pairs_covering(depth, prediction.grid, rig.reference_camera, rig.pairs(), shapes, pair_h,
                           min_resolvable_disparity(matcher, pair_h, config.max_range_error))
    return count > 0


def reference_layout_backend():
    """A matcher and a fusion network from random weights in the reference checkpoints' layout, through
    ``mcpdepth weights import`` (the path the official ``.tar`` files take)."""
    import tempfile
    from pathlib import Path

    import torch

    from mcpdepth.fusion import ModeFusionNet
    from mcpdepth.matching.factory import create_matcher, load_fusion_model
    from mcpdepth.reference_weights import import_reference_checkpoint
    from mcpdepth.stereo import create_model

    torch.manual_seed(0)
    with tempfile.TemporaryDirectory(prefix="mcpdepth-ref-") as tmp:
        tmp = Path(tmp)
        disp = create_model("mcp-deep360", attention_wrap=False, circular_padding=False)
        state = {f"module.{k}": v for k, v in disp.state_dict().items()}
        # the reference's names: the 3D network is dres*/classif* at top level, not volume.*
        state = {k.replace("module.volume.", "module."): v for k, v in state.items()}
        torch.save({"state_dict": state}, tmp / "MCPDepth_disparity_Deep360.tar")
        fusion = ModeFusionNet()
        torch.save({"state_dict": {f"module.feature_extraction.{k}": v for k, v in fusion.state_dict().items()}},
                   tmp / "MCPDepth_fusion_Deep360.tar")
        import_reference_checkpoint(tmp / "MCPDepth_disparity_Deep360.tar", tmp / "disp.safetensors")
        import_reference_checkpoint(tmp / "MCPDepth_fusion_Deep360.tar", tmp / "fusion.safetensors")
        matcher = create_matcher("net", tmp / "disp.safetensors", "cpu", "auto", False, match_height="trained")
        return matcher, load_fusion_model(tmp / "fusion.safetensors")  # prepared as predict prepares it


def config_overrides(items: list[str], config, flag: str = "--set") -> dict:
    """:func:`mcpdepth.cli.overrides.config_overrides`, its error as the script's exit message."""
    from mcpdepth.cli.overrides import config_overrides as parse
    from mcpdepth.errors import InputError

    try:
        return parse(items, config, flag)
    except InputError as e:
        raise SystemExit(str(e)) from None


def main(argv=None) -> int:
    from mcpdepth.cli.demo import HELD_OUT_SEED, evaluate_scene, max_depth_for
    from mcpdepth.matching import SGBMMatcher
    from mcpdepth.metrics import depth_metrics, format_metrics_table, mean_metrics
    from mcpdepth.pipeline import PipelineConfig
    from mcpdepth.synth import builtin_rig
    from mcpdepth.synth.scene import OUTDOOR_MAX_RANGE_M

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=512)
    ap.add_argument("--scenes", type=int, default=1)
    ap.add_argument("--seed", type=int, default=HELD_OUT_SEED + 500)
    ap.add_argument("--suite", choices=list(SUITES), default="clean",
                    help="clean: the README's table; capture: the six rigs of shared/spec/capture-mode.md")
    ap.add_argument("--cases", nargs="*", default=None, choices=list(CASES), help="instead of the suite's cases")
    ap.add_argument("--min-confidence", type=float, default=None, help="override PipelineConfig.min_confidence")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="override PipelineConfig fields (numbers or true/false), e.g. --set plane_extent=0")
    ap.add_argument("--thresholds", type=float, nargs="*", default=[0.2, 0.4],
                    help="fused-confidence thresholds to report coverage / errors at")
    ap.add_argument("--capture", default="", help="capture-mode effects, comma-separated (see above)")
    ap.add_argument("--refine", action="store_true", help="self-calibrate the rig from the images first")
    ap.add_argument("--no-complete", action="store_true", help="leave unmeasured pixels unknown (PipelineConfig.complete)")
    ap.add_argument("--no-tones", action="store_true", help="match without tone mapping (PipelineConfig.match_tones)")
    ap.add_argument("--matcher", choices=["sgbm", "net", "reference"], default="sgbm",
                    help="stage 1: SGBM, or the shipped network at its trained pair height (classical fusion), or "
                         "random weights in the reference checkpoints' layout (time only; see above)")
    ap.add_argument("--weights", default=None, help="--matcher net: stereo weights (default: the shipped ones)")
    ap.add_argument("--net-height", default="trained", choices=["auto", "trained"],
                    help="--matcher net: match at the trained pair height (as predict), or up to 4x it with the "
                         "range grown (auto)")
    ap.add_argument("--sgbm-all-columns", action="store_true",
                    help="SGBM on the whole widened pair images, as before it matched only the columns kept "
                         "(docs/results.md section s)")
    ap.add_argument("--sgbm-set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="override SGBMConfig fields, e.g. --sgbm-set texture_scale=1.2")
    args = ap.parse_args(argv)
    from mcpdepth.calibration.refine import rotation_angle_deg
    from mcpdepth.synth.capture import parse_effects

    capture = parse_effects(args.capture)
    names = capture.names() if capture is not None else []
    cases = args.cases or list(SUITES[args.suite])
    config = PipelineConfig(complete=not args.no_complete, match_tones=not args.no_tones)
    if args.min_confidence is not None:
        config = dataclasses.replace(config, min_confidence=args.min_confidence)
    overrides = config_overrides(args.set, config)
    config = dataclasses.replace(config, **overrides)

    fusion_model = None
    if args.matcher == "net":
        from mcpdepth.matching.factory import create_matcher

        matcher = create_matcher("net", args.weights, "cpu", "auto", False, match_height=args.net_height)
    elif args.matcher == "reference":
        matcher, fusion_model = reference_layout_backend()
        config = dataclasses.replace(config, fusion="net")
    else:
        from mcpdepth.matching.sgbm import SGBMConfig

        sgbm = SGBMConfig()
        matcher = SGBMMatcher(dataclasses.replace(sgbm, **config_overrides(args.sgbm_set, sgbm, "--sgbm-set")))
        if args.sgbm_all_columns:
            matcher.takes_columns = False  # match_pair then passes no columns
    rows, results = {}, {}
    for name in cases:
        kind, rig_name, baseline, rotate = CASES[name]
        max_depth = max_depth_for(kind)
        per_scene, seconds, cams = [], [], 0
        gated = {t: [] for t in args.thresholds}
        observable, on_observable, near_field, far_field = [], [], [], []
        measurable, on_measurable = [], []
        refine_seconds, rotation_error, completion_seconds = [], [], []
        measured, inferred, unobservable_filled = [], [], []
        sky_share, sky_filled = [], []
        stage_seconds = []
        for i in range(args.scenes):
            # the case's place in CASES (not in this run) picks its scenes, so a subset reproduces the full run
            seed = args.seed + 37 * i + list(CASES).index(name)  # new cases are appended: old seeds stay
            rig = builtin_rig(rig_name, baseline=baseline, rotate=rotate, seed=seed)
            cams = len(rig.cameras)
            r = evaluate_scene(kind, rig, seed, args.height, matcher, config, pair_metrics=False, capture=capture,
                               refine=args.refine, fusion_model=fusion_model)
            stage_seconds.append(r.prediction.timings)
            refine_seconds.append(r.refine_seconds)
            if r.refinement is not None:
                used = r.refinement.rig
                rotation_error.append(max(rotation_angle_deg(used.camera(c.name).rotation @ c.rotation.T)
                                          for c in rig.cameras))
            per_scene.append(r.depth)
            evaluated, obs, near = observability(kind, rig, seed, r.gt, r.prediction.grid, max_depth)
            observable.append(float(obs.sum() / max(int(evaluated.sum()), 1)))
            on_observable.append(depth_metrics(r.prediction.depth, r.gt, max_depth=max_depth, mask=obs))
            reach = obs & pair_measurable(rig, r.prediction, r.images, r.gt, matcher, config)
            measurable.append(float(reach.sum() / max(int(evaluated.sum()), 1)))
            on_measurable.append(depth_metrics(r.prediction.depth, r.gt, max_depth=max_depth, mask=reach))
            near_field.append(depth_metrics(r.prediction.depth, r.gt, max_depth=max_depth, mask=near))
            far_field.append(depth_metrics(r.prediction.depth, r.gt, max_depth=max_depth, mask=~near))
            seconds.append(r.seconds)
            completion_seconds.append(r.prediction.timings.get("completion", 0.0))
            if r.prediction.measured is not None:
                m = r.prediction.measured
                measured.append(depth_metrics(np.where(m, r.prediction.depth, 0.0), r.gt, max_depth=max_depth, mask=obs))
                inferred.append(depth_metrics(np.where(m, 0.0, r.prediction.depth), r.gt, max_depth=max_depth, mask=obs))
                unseen = evaluated & ~obs
                unobservable_filled.append(float(((r.prediction.depth > 0) & unseen).sum() / max(int(unseen.sum()), 1)))
            sky = r.gt >= np.float32(OUTDOOR_MAX_RANGE_M)  # the renderer's sky: no surface, any range is wrong
            if sky.any():
                sky_share.append(float(sky.mean()))
                sky_filled.append(float(((r.prediction.depth > 0) & sky).sum() / sky.sum()))
            for t in args.thresholds:
                kept = np.where(r.prediction.confidence >= t, r.prediction.depth, 0.0)
                gated[t].append(depth_metrics(kept, r.gt, max_depth=max_depth))
        m = mean_metrics(per_scene)
        by_threshold = {f"{t:g}": {k: mean_metrics(v)[k] for k in ("absrel", "delta1", "coverage")} for t, v in gated.items()}
        of_observable, of_measurable = mean_metrics(on_observable)["coverage"], mean_metrics(on_measurable)["coverage"]
        ok, accurate = judge(kind, cams, capture, m, of_observable, of_measurable)
        max_absrel, min_d1 = accuracy_targets(kind, capture)
        rows[f"{name} ({cams} cams)"] = m
        results[name] = {"kind": kind, "cameras": cams, "absrel": m["absrel"], "delta1": m["delta1"],
                         "coverage": m["coverage"], "sqrel_paper": m["sqrel_paper"], "rmse": m["rmse"],
                         "predict_seconds": float(np.mean(seconds)), "meets_target": bool(ok),
                         "meets_accuracy_target": bool(accurate),
                         "observable": float(np.mean(observable)),
                         "coverage_of_observable": of_observable,
                         "pair_measurable": float(np.mean(measurable)),
                         "coverage_of_pair_measurable": of_measurable,
                         "near_field": {k: mean_metrics(near_field)[k] for k in ("absrel", "delta1", "coverage", "n")},
                         "far_field": {k: mean_metrics(far_field)[k] for k in ("absrel", "delta1", "coverage", "n")},
                         "confidence_thresholds": by_threshold,
                         "refine_seconds": float(np.mean(refine_seconds)) if args.refine else None,
                         "max_rotation_error_deg": float(np.max(rotation_error)) if rotation_error else None,
                         "completion_seconds": float(np.mean(completion_seconds)),
                         "stage_seconds": {k: float(np.mean([t[k] for t in stage_seconds])) for k in stage_seconds[0]}}
        if measured:
            mm, mi = mean_metrics(measured), mean_metrics(inferred)
            results[name]["measured"] = {k: mm[k] for k in ("absrel", "delta1", "coverage")}
            results[name]["inferred"] = {k: mi[k] for k in ("absrel", "delta1", "coverage")}
            results[name]["unobservable_filled"] = float(np.mean(unobservable_filled))
        if sky_share:
            results[name]["sky"] = float(np.mean(sky_share))
            results[name]["sky_given_a_range"] = float(np.mean(sky_filled))
        print(f"{name}: AbsRel {m['absrel']:.4f}  d1 {m['delta1']:.2f}%  coverage {m['coverage']:.2%}  "
              f"predict {np.mean(seconds):.1f} s  {'OK' if ok else 'below target'}"
              + ("" if accurate or not ok else f" (coverage; not the {kind} AbsRel {max_absrel} / d1 {min_d1}% of 3+ cameras)")
              + "".join(f" | conf>={t}: AbsRel {v['absrel']:.4f} d1 {v['delta1']:.2f}% cov {v['coverage']:.2%}"
                        for t, v in by_threshold.items()), flush=True)
        nf, ff = results[name]["near_field"], results[name]["far_field"]
        print(f"    observable {results[name]['observable']:.2%} (covered {results[name]['coverage_of_observable']:.2%} of it;"
              f" pair-measurable {results[name]['pair_measurable']:.2%}, covered "
              f"{results[name]['coverage_of_pair_measurable']:.2%} of it)"
              f" | near field (< {max_baseline(rig):.2f} m, {nf['n']} px): AbsRel {nf['absrel']:.4f} d1 {nf['delta1']:.2f}%"
              f" | far field: AbsRel {ff['absrel']:.4f} d1 {ff['delta1']:.2f}% cov {ff['coverage']:.2%}", flush=True)
        if measured:
            print(f"    measured: {mm['coverage']:.2%} of observable, AbsRel {mm['absrel']:.4f} d1 {mm['delta1']:.2f}% | "
                  f"inferred: {mi['coverage']:.2%}, AbsRel {mi['absrel']:.4f} d1 {mi['delta1']:.2f}% | "
                  f"unobservable filled {results[name]['unobservable_filled']:.1%} | completion "
                  f"{results[name]['completion_seconds']:.2f} s", flush=True)
        if sky_share:
            print(f"    sky: {results[name]['sky']:.1%} of the view, given a range at "
                  f"{results[name]['sky_given_a_range']:.1%} of it (left out of the metrics)", flush=True)
        st = results[name]["stage_seconds"]
        rest = np.mean(seconds) - np.mean(refine_seconds) - sum(st.values())
        print("    time per stage: " + ", ".join(f"{k} {v:.2f} s" for k, v in st.items())
              + f", self-calibration {np.mean(refine_seconds):.2f} s, the rest {rest:.2f} s (reference image, "
              f"fused outputs) of predict's {np.mean(seconds):.1f} s", flush=True)
        if args.refine:
            print(f"    worst camera rotation error after the self-calibration "
                  f"{results[name]['max_rotation_error_deg']:.3f}°", flush=True)
    print()
    print(format_metrics_table(rows))
    four = [v["predict_seconds"] for v in results.values() if v["cameras"] == 4]
    summary = {"benchmark": "pipeline", "matcher": matcher.name, "height": args.height, "scenes_per_case": args.scenes,
               "capture": names, "refine": bool(args.refine), "complete": config.complete,
               "match_tones": config.match_tones, "overrides": overrides, "sgbm_overrides": args.sgbm_set,
               "cases": results, "all_meet_target": all(v["meets_target"] for v in results.values()),
               "predict_seconds_4cam_max": max(four) if four else None}
    print(json.dumps(summary, default=lambda v: None if isinstance(v, float) and math.isnan(v) else v))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
