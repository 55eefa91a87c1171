"""``mcpdepth predict``: depth, confidence and a point cloud from one frame of a calibrated rig."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from .overrides import config_overrides


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "predict", help="metric 360° depth from the images of a calibrated rig",
        description="Match every camera pair of the rig on cylindrical panoramas, splat the pairs' range into the "
                    "reference camera's ERP grid and fuse them. Writes depth.npy (float32 range in m, 0 = unknown), "
                    "depth.png (uint16 mm), confidence.npy, points.ply and colorized PNGs into --out.")
    p.add_argument("images", nargs="*", type=Path, help="one image per camera, in rig order (default: the rig's 'image' paths)")
    p.add_argument("--frames", nargs="+", type=Path, default=None, metavar="DIR|VIDEO",
                   help="a recording: one folder of frames per camera, in rig order, matched by file name (or by "
                        "sorted order where the names differ), or one video file per camera (frame k of each, "
                        "written to OUT/<k, 6 digits>/); writes OUT/<frame>/, skips frames already written")
    p.add_argument("--rig", required=True, type=Path, help="rig JSON file (shared/spec/conventions.md)")
    p.add_argument("--out", required=True, type=Path, help="output folder (created if needed)")
    add_backend_arguments(p)
    p.add_argument("--height", type=int, default=None,
                   help="output ERP rows (width = 2x); default the reference ERP image's (at most 1024, said when capped), "
                        "else --pair-height / 2")
    p.add_argument("--pair-height", type=int, default=None, help="rows of the cylindrical pair panoramas (default 2 x --height)")
    p.add_argument("--min-depth", type=float, default=0.3, help="nearest distance to a baseline to search for (m)")
    p.add_argument("--photo-max", type=float, default=None,
                   help="gray-level residual beyond which a pair without the reference camera is not trusted "
                        "(default 12; 0 = no photometric check; raise it for noisy cameras)")
    p.add_argument("--fusion-tolerance", type=float, default=None,
                   help="relative range difference within which pairs agree in the classical fusion "
                        "(default: 1.0 for sgbm, 5.0 for the net, see pipeline.FUSION_DEFAULTS)")
    p.add_argument("--fusion-precision", choices=["baseline", "disparity"], default=None,
                   help="weights of the fused median: B^2 per pair, or each candidate's precision "
                        "(default: baseline for sgbm, disparity for the net)")
    p.add_argument("--no-refine", action="store_true",
                   help="trust the rig file as it is: no self-calibration of the cameras' rotations and baseline "
                        "directions from the images (default: refine, write rig_refined.json, print the correction)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="with --frames: predict N frames at a time in N worker processes (each as a separate "
                        "predict call would, so the outputs are the same; the time per frame falls where cores "
                        "are free; default 1)")
    p.add_argument("--temporal", type=int, default=0, metavar="K",
                   help="with --frames: average each pixel over the last K frames where their ranges agree, "
                        "weighted by confidence; moving objects keep the current frame's range; a static rig, "
                        "or a moving one with --temporal-motion estimate (mcpdepth.temporal; 0 = off)")
    p.add_argument("--temporal-motion", default="static", metavar="static|estimate",
                   help="with --temporal: static (the rig stands still, default) or estimate (a moving rig: its "
                        "motion between frames is estimated from the fused range maps by ICP and the past frames "
                        "are warped into the current view; a frame whose motion cannot be estimated passes "
                        "unfiltered; OUT/<frame>/motion.json)")
    p.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="override PipelineConfig fields (mcpdepth.pipeline: numbers, true/false or none), e.g. "
                        "--set plane_snap=0 to keep every measured pixel's own match")
    p.add_argument("--no-complete", action="store_true",
                   help="leave the pixels no two pairs measured unknown (default: fill them by edge-aware plane "
                        "fits from the measured ones, marked in measured.png)")
    p.add_argument("--exr", action="store_true", help="also write depth.exr (float32 range in m, 0 = unknown)")
    p.add_argument("--glb", action="store_true",
                   help="also write points.glb: the coloured point cloud as binary glTF, y up (what web viewers, "
                        "Blender and most 3D tools open; mcpdepth.io.glb)")
    p.add_argument("--pairs", action="store_true",
                   help="also write pairs.npz: each pair's range in the output grid (what mcpdepth view toggles)")
    p.add_argument("--view", action="store_true", help="open the 3D viewer on the outputs at the end (mcpdepth view)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run)
    return p


def add_backend_arguments(p: argparse.ArgumentParser, matchers=("sgbm", "net", "onnx"), default_matcher: str = "sgbm") -> None:
    """The options shared by predict and demo that choose and place the stage-1 and stage-2 backends."""
    p.add_argument("--matcher", choices=list(matchers), default=default_matcher,
                   help="stage 1: classical SGBM (no weights), the stereo network, or its ONNX export"
                        f"{' (auto: shipped weights if any, else SGBM)' if 'auto' in matchers else ''}; default {default_matcher}")
    p.add_argument("--weights", type=Path, default=None, help="network weights (.safetensors) or .onnx file")
    p.add_argument("--fusion", choices=["auto", "classical", "net"], default="auto",
                   help="stage 2; auto (default): the learned fusion with a network matcher when --fusion-weights "
                        "are given or a shipped fusion network fits the rig, else classical")
    p.add_argument("--fusion-weights", type=Path, default=None, help="fusion network weights (.safetensors)")
    p.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    p.add_argument("--precision", choices=["auto", "fp32", "bf16"], default="auto",
                   help="network precision; auto (default): bf16 on a CPU whose oneDNN runs bf16 convolutions "
                        "natively (AVX512-BF16/AMX), else fp32")
    p.add_argument("--flip-average", action="store_true",
                   help="--matcher net: also match every pair mirrored about its baseline plane and average the "
                        "two disparities (twice the matching time; AbsRel -2 to -3 %% on the validation scenes)")


def resolve_fusion(args, matcher: str, rig, height: int) -> tuple[str, object]:
    """``(fusion, model)``: "auto" made concrete for this rig, ``matcher`` (its name) and output ERP ``height``.

    "auto" is the learned fusion for a network matcher when ``--fusion-weights`` are given, or when a shipped
    fusion network fits the rig's cameras and pairs and the output grid is the one it was trained in
    (:data:`mcpdepth.weights.FUSION_GRID`); otherwise the classical fusion.
    """
    from ..matching.factory import load_fusion_model
    from ..weights import FUSION_GRID, shipped_fusion_weights

    weights, fusion = args.fusion_weights, args.fusion
    if weights is not None:  # a file given is checked even where the classical fusion leaves it unused
        from ..io.weights import check_weights_file

        check_weights_file(weights)
    if fusion == "auto":
        if weights is None and height == FUSION_GRID[0]:
            weights = shipped_fusion_weights(len(rig.cameras), len(rig.pairs()))
        fusion = "net" if matcher in ("net", "onnx") and weights is not None else "classical"
    # weights None: load_fusion_model looks up the shipped network for the rig (a one-line error if none fits)
    model = load_fusion_model(weights, args.device, rig) if fusion == "net" else None
    return fusion, model


def check_precision(args) -> None:
    """An explicit ``--precision bf16`` on a CPU without native bf16 convolutions is refused (not run slowly)."""
    if args.precision == "bf16" and args.device == "cpu":
        from ..cpu import bf16_convolution_native, cpu_model_name

        if not bf16_convolution_native():
            raise InputError(f"--precision bf16: this CPU ({cpu_model_name()}) has no native bf16 convolution "
                             "(oneDNN needs AVX512-BF16/AMX or AVX-NE-CONVERT); use --precision auto or fp32")


def describe_matcher(matcher, pair_height: int) -> str:
    """``net (fp32) at 512-row pairs, disparity scaled x2 to 1024-row pairs, searching 192 px (trained on 128
    rows)``; the name for other matchers."""
    if matcher.name != "net":
        return matcher.name
    text = f"net ({matcher.precision})"
    origin = getattr(matcher.model.config, "origin", "")
    if origin:  # e.g. a reference checkpoint imported by ``mcpdepth weights import``: say it runs as the reference
        text += f" [{origin}: the reference's padding, offsets and input shift]"
    rows = matcher.match_rows(pair_height)
    trained = matcher.trained_pair_height
    if rows != pair_height:
        what = "its trained " if rows == trained else ""
        text += f" at {what}{rows}-row pairs, disparity scaled x{pair_height / rows:g} to {pair_height}-row pairs"
    if trained and rows != trained:
        text += f", searching {matcher.search_range(rows)} px (trained on {trained} rows)"
    return text


def warn_pair_height(matcher, pair_height: int | None) -> None:
    """One line on stderr when ``--pair-height`` runs the network at another size than it was trained at."""
    trained = getattr(matcher, "trained_pair_height", None)
    if pair_height is not None and trained is not None and pair_height != trained:
        search = getattr(matcher, "search_range", None)
        reach = (f", searching {search(matcher.match_rows(pair_height))} px of disparity" if callable(search)
                 else "")
        print(f"warning: the network was trained on {trained}-row pairs; --pair-height {pair_height} runs it at "
              f"{pair_height} rows{reach} (leave --pair-height out to match at {trained} and scale the disparity)",
              file=sys.stderr)


def check_device(args) -> None:
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise InputError("--device cuda: no CUDA device is available here")


def check_backend_arguments(args) -> None:
    check_device(args)
    check_precision(args)
    if args.flip_average and args.matcher != "net":
        raise InputError("--flip-average is for --matcher net")
    if args.matcher == "sgbm" and args.weights is not None:
        raise InputError("--weights is for --matcher net or onnx; SGBM needs none", str(args.weights))


def run(args) -> int:
    from ..io.atomic import check_writable_dir
    from ..pipeline import load_rig_images, predict, write_outputs
    from ..rig import load_rig

    for name in ("height", "pair_height"):
        v = getattr(args, name)
        if v is not None and v < 8:
            raise InputError(f"--{name.replace('_', '-')} must be at least 8, got {v}")
    if not args.min_depth > 0:
        raise InputError(f"--min-depth must be positive, got {args.min_depth}")
    check_backend_arguments(args)
    t0 = time.perf_counter()
    rig = load_rig(args.rig)
    if args.frames and args.images:
        raise InputError("give the images or --frames, not both")
    if args.temporal < 0 or (args.temporal and not args.frames):
        raise InputError("--temporal K (K >= 0) needs --frames")
    if args.temporal_motion not in ("static", "estimate"):
        raise InputError(f"--temporal-motion must be static or estimate, got {args.temporal_motion!r}")
    if args.temporal_motion != "static" and not args.temporal:
        raise InputError("--temporal-motion estimate needs --temporal K (K >= 1)")
    out = check_writable_dir(args.out)  # before any work: fail fast, write nothing
    if args.frames:
        from .predict_frames import run_frames

        if args.workers < 1:
            raise InputError(f"--workers must be >= 1, got {args.workers}")
        code = run_frames(args, rig, out)
        return _view(out) if args.view else code
    images = load_rig_images(rig, args.images)
    setup = _setup(args, rig, images)
    refinement = None
    if not args.no_refine:
        from ..calibration.refine import refine_rig

        refinement = refine_rig(rig, images, pair_height=min(setup.pair_height, 512),
                                subpixel_height=setup.pair_height)
        rig = refinement.rig
        if not args.quiet:
            print(refinement.summary())
    pred = predict(rig, images, setup.matcher, setup.config, device=args.device, fusion_model=setup.fusion_model,
                   progress=not args.quiet and sys.stderr.isatty())
    files = write_outputs(pred, out, exr=args.exr, pairs=args.pairs)
    files.update(write_glb_output(pred, out) if args.glb else {})
    if refinement is not None:
        rig.write(out / "rig_refined.json")
        files["rig_refined.json"] = out / "rig_refined.json"
    if not args.quiet:
        print(_summary(pred, setup, time.perf_counter() - t0))
        print(f"wrote {', '.join(files)} to {out}")
    return _view(out) if args.view else 0


def write_glb_output(pred, out: Path) -> dict[str, Path]:
    """``points.glb`` beside ``points.ply``: the same points and colours (:mod:`mcpdepth.io.glb`)."""
    from ..io.glb import write_glb
    from ..pipeline import range_to_points

    return {"points.glb": write_glb(out / "points.glb", *range_to_points(pred.depth, pred.grid, pred.image))}


def _view(out: Path) -> int:
    from .view import serve

    return serve(out)


@dataclass
class _Setup:
    matcher: object
    config: object
    fusion: str
    fusion_model: object
    pair_height: int


def _setup(args, rig, images) -> _Setup:
    """The matcher, the pipeline settings and the fusion, from the arguments and one frame's images."""
    from ..matching.factory import create_matcher
    from ..pipeline import PipelineConfig, output_size

    # the network matches at the pair height it was trained at unless --pair-height says otherwise: matching
    # larger pairs as given (match_height="auto") wins on clean scenes and loses on capture-mode ones
    # (docs/results.md section f)
    matcher = create_matcher(args.matcher, args.weights, args.device, args.precision, args.flip_average,
                             match_height="trained" if args.pair_height is None else None)
    warn_pair_height(matcher, args.pair_height)
    height, pair_height = output_size(rig, images, PipelineConfig(height=args.height, pair_height=args.pair_height))
    full = output_size(rig, images, PipelineConfig(height=args.height, pair_height=args.pair_height, max_auto_height=0))
    if height < full[0] and not args.quiet:
        print(f"working size {2 * height}x{height} ERP ({pair_height}-row pairs): the images would give "
              f"{2 * full[0]}x{full[0]}; --height sets it")
    fusion, fusion_model = resolve_fusion(args, matcher.name, rig, height)
    if args.photo_max is not None and args.photo_max < 0:
        raise InputError(f"--photo-max must be >= 0, got {args.photo_max}")
    if args.fusion_tolerance is not None and not args.fusion_tolerance > 0:
        raise InputError(f"--fusion-tolerance must be > 0, got {args.fusion_tolerance}")
    extra = {} if args.photo_max is None else {"photo_max": args.photo_max}
    extra.update(fusion_tolerance=args.fusion_tolerance, fusion_precision=args.fusion_precision)
    config = PipelineConfig(height=height, pair_height=pair_height, min_depth=args.min_depth,
                            fusion=fusion, complete=not args.no_complete, **extra)
    if args.set:  # named fields win over the flags that set them too
        config = dataclasses.replace(config, **config_overrides(args.set, config))
    return _Setup(matcher, config, fusion, fusion_model, pair_height)


def _summary(pred, setup: _Setup, seconds: float) -> str:
    cover = float((pred.depth > 0).mean())
    measured = "" if pred.measured is None else f" (measured {float(pred.measured.mean()):.1%})"
    fusion = setup.fusion
    cfg = getattr(setup.fusion_model, "config", None)
    if getattr(cfg, "arch", "") == "mode":
        fusion += f" [reference ModeFusion{', ' + cfg.origin if cfg.origin else ''}, in the first pair's Cassini grid]"
    return (f"{len(pred.pairs)} pairs, {describe_matcher(setup.matcher, setup.pair_height)} + {fusion} fusion, "
            f"{pred.grid.width}x{pred.grid.height} ERP of {pred.reference.name}, coverage {cover:.1%}{measured}, "
            f"{seconds:.1f} s")
