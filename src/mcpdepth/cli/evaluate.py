"""``mcpdepth evaluate``: the paper's depth metrics of a prediction against a ground-truth range map."""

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
    p.add_argument("--pred", required=True, type=Path, help="prediction folder (its depth.npy) or a .npy/.npz/.png file")
    p.add_argument("--gt", required=True, type=Path, help="ground-truth range: .npy/.npz in meters or uint16 .png in mm")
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
