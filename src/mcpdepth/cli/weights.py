"""``mcpdepth weights import REF.tar --out W.safetensors``: a reference checkpoint as this project's weights.

The checkpoint (MCPDepth's ``MCPDepth_disparity_Deep360.tar`` or ``MCPDepth_fusion_Deep360.tar``, MODE's
``ckpt_disp_ModeDisparity_Deep360.tar``, PSMNet's ``pretrained_sceneflow_new.tar``, or the official IGEV-Stereo
``sceneflow.pth``) is read with
``torch.load(weights_only=True)``; which stage it is, is read off its keys. The safetensors and the JSON
beside it carry what the reference implies (``mcpdepth.reference_weights``): give them to ``predict
--weights`` (stage 1) or ``--fusion-weights`` (stage 2), ``evaluate`` and ``export-onnx``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("weights", help="import the reference's released checkpoints",
                              description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    imp = sub.add_parser("import", help="a reference .tar/.pth -> .safetensors + .json")
    imp.add_argument("checkpoint", type=Path, metavar="REF.tar", help="the reference checkpoint")
    imp.add_argument("--out", type=Path, required=True, help="the .safetensors to write (its .json goes beside it)")
    imp.add_argument("--max-disparity", type=int, help="stage 1: hypotheses (default 272 with attention, 192 "
                                                       "without, as the reference's test scripts; IGEV: 192)")
    imp.add_argument("--input-shift", type=int, default=None,
                     help="the reference loader's column shift (default 3, IGEV-Stereo 0; 0 for PSMNet's Scene Flow "
                          "weights)")
    imp.add_argument("--max-depth", type=float, default=1000.0, help="stage 2: maximum depth in metres (Deep360: 1000)")
    imp.set_defaults(func=run_import)
    return p


def run_import(args: argparse.Namespace) -> int:
    from ..errors import InputError
    from ..reference_weights import import_reference_checkpoint

    if args.max_disparity is not None and (args.max_disparity <= 0 or args.max_disparity % 16):
        raise InputError(f"--max-disparity must be a positive multiple of 16, got {args.max_disparity}")
    if args.input_shift is not None and not 0 <= args.input_shift < 64:
        raise InputError(f"--input-shift must be in 0..63, got {args.input_shift}")
    if not args.max_depth > 0:
        raise InputError(f"--max-depth must be > 0, got {args.max_depth}")
    done = import_reference_checkpoint(args.checkpoint, args.out, args.max_disparity, args.input_shift,
                                       args.max_depth)
    flag = "--fusion-weights" if done.kind == "fusion" else "--weights"
    print(f"wrote {done.weights} and {done.config}: {done.summary}; use it as predict {flag} {done.weights}")
    return 0
