"""``mcpdepth evaluate``: the paper's metrics of a prediction against a ground-truth range map
(``--pred/--gt``), or of weights over a dataset split with the paper's protocol (``--data/--root/--weights``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.images import read_image, read_npy


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "evaluate", help="depth metrics of a prediction against ground truth",
        description="Compare a predicted range map with a ground-truth range map (same ERP grid) with the "
                    "paper's metrics: MAE, RMSE, AbsRel, SqRel (mean (p-t)^2/t) and SqRel(paper) (mean (p-t)^2/t^2, "
                    "as MODE's code), SILog, delta1-3, on 0 < gt <= max depth and the pixels the prediction covers.")
    p.add_argument("--pred", type=Path, help="prediction folder (its depth.npy) or a .npy/.npz/.png file")
    p.add_argument("--gt", type=Path, help="ground-truth range: .npy/.npz in meters or uint16 .png in mm")
    d = p.add_argument_group("dataset protocol (disparity in the Cassini domain on the central columns; "
                             "depth after resampling to ERP)")
    d.add_argument("--data", choices=["deep360", "3d60", "sd360", "native", "prepared"], help="dataset layout")
    d.add_argument("--root", type=Path, help="dataset root folder")
    d.add_argument("--weights", type=Path, help="stage-1 stereo weights (.safetensors with its .json)")
    d.add_argument("--fusion-weights", type=Path, help="stage-2 fusion weights: also report depth metrics")
    d.add_argument("--split", default=None, help="split name or split file (default: the protocol's test split; 3D60 has none: "
                        "give its split file); 'all': every frame")
    d.add_argument("--limit", type=int, default=0, help="evaluate the first N items only (0 = all)")
    d.add_argument("--protocol", choices=["reference", "project"], default="reference",
                   help="Deep360, cylindrical pairs: 'reference' is MCPDepth's test (gt <= 272 px, Cassini columns "
                        "93:419), with which the paper's numbers were made; 'project': gt <= 192 px and every "
                        "column the cylinder covers (docs/datasets.md)")
    d.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--max-depth", type=float, default=None, help="evaluate only gt <= this range (m)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON line instead of a table")
    p.set_defaults(func=run)
    return p


def read_range(path: Path) -> np.ndarray:
    """A range map in meters from ``.npy``/``.npz`` (float) or ``.png`` (uint16 mm; 0 = unknown), ``(H, W)`` float32."""
    if path.is_dir():
        path = path / "depth.npy"
    if path.suffix.lower() == ".png":
        img = read_image(path, color=False)
        if img.dtype != np.uint16:
            raise InputError("a depth PNG must be 16-bit (millimeters)", str(path))
        arr = img.astype(np.float32) / 1000.0
    else:
        arr = read_npy(path)
    arr = np.squeeze(np.asarray(arr))
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"expected a 2-D numeric range map, got shape {arr.shape} ({arr.dtype})", str(path))
    return arr.astype(np.float32)


def run(args) -> int:
    if args.data is not None:
        return run_dataset(args)
    if args.pred is None or args.gt is None:
        raise InputError("give --pred and --gt, or --data, --root and --weights")
    from ..metrics import depth_metrics, format_metrics_table

    if args.max_depth is not None and not args.max_depth > 0:
        raise InputError(f"--max-depth must be positive, got {args.max_depth}")
    pred, gt = read_range(args.pred), read_range(args.gt)
    if pred.shape != gt.shape:
        raise InputError(f"prediction is {pred.shape[1]}x{pred.shape[0]} but the ground truth "
                         f"{gt.shape[1]}x{gt.shape[0]}", str(args.pred))
    m = depth_metrics(pred, gt, max_depth=args.max_depth)
    if not m["n"]:
        raise InputError("no pixel to evaluate (no valid ground truth under the prediction)", str(args.gt))
    if args.json:
        print(json.dumps({k: (float(v) if k != "n" else int(v)) for k, v in m.items()}))
    else:
        print(format_metrics_table({str(args.pred): m}))
        print("SqRel = mean((p-t)^2/t); SqRel(paper) = mean((p-t)^2/t^2) as in MODE/MCPDepth's tables; "
              "d1-3 in %; cover% = evaluated pixels with a prediction")
    return 0


def run_dataset(args) -> int:
    from ..metrics import format_metrics_table
    from ..training.evaluate_dataset import evaluate_dataset

    if args.root is None or args.weights is None:
        raise InputError("--data needs --root and --weights")
    if not args.root.is_dir():
        raise InputError("dataset root is not a folder", str(args.root))
    if args.limit < 0:
        raise InputError(f"--limit must be >= 0 (0 = every item), got {args.limit}")
    for w in (args.weights, args.fusion_weights):
        if w is not None and not w.is_file():
            raise InputError("weights file not found", str(w))
    res = evaluate_dataset(args.data, args.root, args.weights, split=args.split, fusion_weights=args.fusion_weights,
                           device=args.device, limit=args.limit, protocol=args.protocol)
    if args.json:
        print(json.dumps({k: {m: float(v) for m, v in row.items()} for k, row in res.items()}))
    else:
        for stage, row in res.items():
            print(f"{stage} metrics ({args.data}, {args.root}):")
            print(format_metrics_table({str(args.weights.name): row}))
    return 0
