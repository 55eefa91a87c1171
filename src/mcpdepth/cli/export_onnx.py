"""``mcpdepth export-onnx``: write the stereo network as an ONNX graph for a fixed pair size."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("export-onnx", help="export the stereo network to ONNX",
                              description="Export a stereo model (registered config, optional weights) to ONNX "
                                          "with standard operators; inputs left/right (B, 3, H, W) RGB in [0, 1], "
                                          "outputs disparity and confidence (B, H, W).")
    p.add_argument("--config", required=True, help="registered model name (see mcpdepth.stereo.list_models())")
    p.add_argument("--weights", help="weights: .safetensors/.json saved by save_model, or a legacy .tar/.pth "
                                     "(PSMNet / reference MCPDepth) loaded into --config")
    p.add_argument("--out", required=True, help="output .onnx file")
    p.add_argument("--height", type=int, help="pair height H (rows, the 360° axis); default: the config's")
    p.add_argument("--width", type=int, help="pair width W; default: the config's")
    p.add_argument("--max-disparity", type=int, help="override the config's max disparity (no --weights "
                                                     "JSON, or a legacy checkpoint)")
    p.add_argument("--iters", type=int, help="IGEV-Stereo configs: ConvGRU updates the graph unrolls (default: the "
                                             "config's iters)")
    p.add_argument("--opset", type=int, default=17, help="ONNX opset (>= 17, default 17)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..export.onnx import export_onnx
    from ..stereo import create_model, list_models, load_model, load_reference_checkpoint, native_size

    if args.config not in list_models():
        raise InputError(f"unknown config {args.config!r} (known: {', '.join(list_models())})")
    overrides = {} if args.max_disparity is None else {"max_disparity": args.max_disparity}
    try:
        if args.weights and Path(args.weights).suffix in (".safetensors", ".json"):
            model = load_model(args.weights)
        else:
            model = create_model(args.config, **overrides)
            if args.weights:
                load_reference_checkpoint(model, args.weights)
    except ValueError as e:
        if isinstance(e, InputError):
            raise
        raise InputError(str(e), args.weights) from None
    h0, w0 = native_size(args.config)
    height, width = args.height or h0, args.width or w0
    try:
        path = export_onnx(model.eval(), args.out, height, width, opset=args.opset, iters=args.iters)
    except ValueError as e:
        if isinstance(e, InputError):
            raise
        raise InputError(str(e), args.out) from None
    iters = args.iters if args.iters is not None else getattr(model.config, "iters", None)
    unrolled = f", {iters} updates unrolled" if iters is not None else ""
    print(f"wrote {path} ({model.config.name}, {height}x{width}, max disparity {model.config.max_disparity}{unrolled})")
    return 0
