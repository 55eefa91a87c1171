"""``mcpdepth rig``: write a rig file from a calibration (OCamCalib folder, OpenCV YAML) or for an ERP top-bottom pair.

    mcpdepth rig from-ocamcalib DIR --out RIG.json [--fov-deg 220] [--frame 00001]
    mcpdepth rig from-opencv CALIB.yaml --out RIG.json [--units-to-m 0.001] [--image cam0=left.png ...]
    mcpdepth rig top-bottom UP.png DOWN.png --out RIG.json [--baseline 0.2]
    mcpdepth rig check RIG.json [IMAGES ...] [--out rig-check/] [--pair-height 512]

``check`` rectifies every pair with the rig, matches features in it, and prints per pair the row error of
the matches (median and 90th percentile, in pixels of the pair and in degrees), then the correction that
self-calibration (``predict``'s default) would apply; it draws each rectified pair with its match lines
into ``--out`` (green: within 1 px of the same row, red: not). For cameras that are not panoramas it also
prints the row error by angle off the optical axis: one that grows toward a fisheye's rim is the lens model.

The rig is validated (as ``load_rig`` would) before it is written, atomically; image paths are stored
relative to the rig file.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import InputError
from ..io.atomic import write_text_atomic
from ..rig import rig_from_json, stored_image_path

#: default baseline of a top-bottom 360° pair (m): the 360SD-Net authors' synthetic data use 0.2 m
DEFAULT_TOP_BOTTOM_BASELINE_M = 0.2


def _image_arg(text: str) -> tuple[str, str]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, path


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("rig", help="write a rig file from a calibration", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="rig_command", metavar="SOURCE", required=True)

    o = sub.add_parser("from-ocamcalib", help="OCamCalib ocam<i>.txt files + poses.txt (SweepNet layout)")
    o.add_argument("folder", type=Path, help="folder with ocam1.txt, ocam2.txt, ... and poses.txt")
    o.add_argument("--poses", type=Path, help="pose file (default FOLDER/poses.txt)")
    o.add_argument("--fov-deg", type=float, help="full lens FoV in degrees (SweepNet: 220); default: the "
                   "largest circle around the center inside the image")
    o.add_argument("--frame", help="set each camera's image to FOLDER/cam<i>/FRAME.png")

    c = sub.add_parser("from-opencv", help="OpenCV calibration YAML/XML (K, D, R, T; fisheye or pinhole)")
    c.add_argument("calibration", type=Path, help="cv2.FileStorage file")
    c.add_argument("--units-to-m", type=float, default=1.0, help="factor from the file's translation units to "
                   "metres (0.001 for mm; default 1)")
    c.add_argument("--fov-deg", type=float, help="full FoV of fisheye cameras (default 180)")
    c.add_argument("--names", default="cam0,cam1", help="names of a stereo file's two cameras (default cam0,cam1)")

    t = sub.add_parser("top-bottom", help="two ERP 360° cameras, one above the other (e.g. 360SD-Net)")
    t.add_argument("up", type=Path, help="image of the upper camera (the reference)")
    t.add_argument("down", type=Path, help="image of the lower camera")
    t.add_argument("--baseline", type=float, default=DEFAULT_TOP_BOTTOM_BASELINE_M,
                   help=f"vertical distance between the camera centers, m (default {DEFAULT_TOP_BOTTOM_BASELINE_M})")

    k = sub.add_parser("check", help="how well the rig's pairs rectify its images; what self-calibration would fix")
    k.add_argument("rig", type=Path, help="rig JSON file")
    k.add_argument("images", nargs="*", type=Path, help="one image per camera in rig order (default: the rig's)")
    k.add_argument("--out", type=Path, default=Path("rig-check"), help="folder for the pictures (default rig-check/)")
    k.add_argument("--pair-height", type=int, default=512, help="rows of the rectified pairs (default 512)")
    k.set_defaults(func=run_check)

    for s in (o, c, t):
        s.add_argument("--out", type=Path, required=True, help="rig JSON file to write")
        s.add_argument("--reference", help="reference camera (default: the first)")
        if s is not t:
            s.add_argument("--image", type=_image_arg, action="append", default=[], metavar="NAME=PATH",
                           help="image of camera NAME (repeatable)")
        s.set_defaults(func=run)
    return p


def _relative_to(out: Path, image: Path) -> str:
    """``image`` as the rig file stores it: relative to the rig file's folder when inside it, else absolute."""
    if not image.is_file():
        raise InputError("image file not found", str(image))
    return stored_image_path(out, image)


def top_bottom_rig(baseline: float, images: dict[str, str] | None = None) -> dict:
    """Rig JSON of two level ERP cameras, ``up`` (reference, origin) above ``down`` (``baseline`` m lower, +y)."""
    images = images or {}
    cams = [{"name": n, "model": "erp", "position": [0.0, y, 0.0], "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
             **({"image": images[n]} if n in images else {})} for n, y in (("up", 0.0), ("down", float(baseline)))]
    return {"reference": "up", "cameras": cams}


def run(args) -> int:
    from ..calibration import rig_from_ocamcalib, rig_from_opencv_yaml

    out: Path = args.out
    images = {n: _relative_to(out, Path(p)) for n, p in getattr(args, "image", [])}
    if args.rig_command == "from-ocamcalib":
        data = rig_from_ocamcalib(args.folder, poses=args.poses, fov_deg=args.fov_deg)
        if args.frame:
            for cam in data["cameras"]:
                images.setdefault(cam["name"], _relative_to(out, args.folder / cam["name"] / f"{args.frame}.png"))
    elif args.rig_command == "from-opencv":
        names = tuple(n.strip() for n in args.names.split(","))
        if len(names) != 2 or not all(names):
            raise InputError(f"--names must be two names separated by a comma, got {args.names!r}", str(args.calibration))
        data = rig_from_opencv_yaml(args.calibration, units_to_m=args.units_to_m, fov_deg=args.fov_deg, names=names)
    else:
        if not args.baseline > 0:
            raise InputError(f"--baseline must be positive, got {args.baseline:g}", str(out))
        images = {"up": _relative_to(out, args.up), "down": _relative_to(out, args.down)}
        data = top_bottom_rig(args.baseline, images)
    for cam in data["cameras"]:
        if cam["name"] in images:
            cam["image"] = images[cam["name"]]
    unknown = sorted(set(images) - {c["name"] for c in data["cameras"]})
    if unknown:
        raise InputError(f"--image names unknown camera(s): {', '.join(unknown)}", str(out))
    if args.reference:
        data["reference"] = args.reference
    rig = rig_from_json(data, out)  # validate before writing
    write_text_atomic(out, json.dumps(data, indent=2) + "\n")
    pairs = ", ".join(f"{p.name} {p.baseline:.3f} m" for p in rig.pairs())
    print(f"wrote {out}: {len(rig.cameras)} cameras ({', '.join(rig.names)}), reference {rig.reference}; "
          f"pairs: {pairs}")
    return 0


def _row_stats(dy: "np.ndarray", pair_height: int) -> str:
    """``N matches, row error median ... px (...°), 90th percentile ..., within 1 px: ..%``."""
    import numpy as np

    if dy.size == 0:
        return "no matches"
    a = np.abs(dy)
    deg = 360.0 / pair_height
    med, p90 = float(np.median(a)), float(np.percentile(a, 90))
    return (f"{dy.size} matches, row error median {med:.2f} px ({med * deg:.3f}°), 90th percentile {p90:.2f} px "
            f"({p90 * deg:.3f}°), within 1 px: {np.mean(a < 1.0):.0%}")


def _draw_pair(path: Path, left, right, pl, pr) -> Path:
    """The two rectified images side by side with a line per match (green within 1 px of its row, else red)."""
    import cv2
    import numpy as np

    from ..io.images import write_image

    canvas = np.ascontiguousarray(np.concatenate([left, right], axis=1))
    w = left.shape[1]
    for (xl, yl), (xr, yr) in zip(pl, pr):
        colour = (40, 200, 40) if abs(yl - yr) < 1.0 else (230, 40, 40)
        cv2.line(canvas, (int(round(xl)), int(round(yl))), (int(round(xr)) + w, int(round(yr))), colour, 1,
                 cv2.LINE_AA)
    return write_image(path, canvas)


def _print_off_axis(rig, matches) -> None:
    """For each camera that is not a panorama, its matches' row error by angle off its optical axis: a lens
    model that is wrong toward a fisheye's rim shows as an error that grows there (:mod:`..calibration.diagnostics`)."""
    from ..calibration.diagnostics import RIM_DEG, row_error_by_off_axis_angle
    from ..cameras import MODELS

    bands = row_error_by_off_axis_angle(matches)
    for cam in rig.cameras:
        if MODELS[cam.model].panoramic or not bands.get(cam.name):
            continue
        text = ", ".join(f"{b.low_deg:.0f}-{b.high_deg:.0f}° {b.median_px:.2f} px ({b.count}, {b.within_1px:.0%} "
                         f"within 1 px)" for b in bands[cam.name])
        inner = [b for b in bands[cam.name] if b.high_deg <= RIM_DEG and b.count >= 10]
        rim = [b for b in bands[cam.name] if b.low_deg >= RIM_DEG and b.count >= 10]
        hint = ""
        if inner and rim and min(b.median_px for b in rim) > 1.5 * max(b.median_px for b in inner):
            hint = "; grows toward the rim: the lens model there, not the pose (self-calibration does not fix it)"
        print(f"  {cam.name} ({cam.model}) row error by angle off its axis: {text}{hint}")


def run_check(args) -> int:
    from ..calibration.refine import pair_feature_matches, refine_rig
    from ..io.atomic import check_writable_dir
    from ..pairs import pair_projection, rectify_pair
    from ..pipeline import PipelineConfig, load_rig_images, output_size
    from ..rig import load_rig

    if args.pair_height < 64 or args.pair_height % 2:
        raise InputError(f"--pair-height must be an even number >= 64, got {args.pair_height}")
    rig = load_rig(args.rig)
    out = check_writable_dir(args.out)
    images = load_rig_images(rig, args.images)
    # the last Lucas-Kanade at the pairs' own resolution, as predict refines
    _, native = output_size(rig, images, PipelineConfig())
    matches = pair_feature_matches(rig, images, args.pair_height, subpixel_height=native)
    dst = pair_projection(args.pair_height)
    print(f"{args.rig}: {len(rig.cameras)} cameras, {len(matches)} pairs, rectified at {args.pair_height} rows "
          f"(1 px = {360.0 / args.pair_height:.3f}°)")
    for pair, m in zip(rig.pairs(), matches):
        dy = m.pixels_left[:, 1] - m.pixels_right[:, 1]
        left, right = rectify_pair(images[pair.left.name], images[pair.right.name], pair, dst)
        picture = _draw_pair(out / f"{pair.name}.png", left, right, m.pixels_left, m.pixels_right)
        print(f"  {pair.name} ({pair.baseline:.3f} m): {_row_stats(dy, args.pair_height)}; {picture.name}")
    _print_off_axis(rig, matches)
    refinement = refine_rig(rig, images, args.pair_height, matches=matches)
    print(refinement.summary())
    for name, (before, after) in refinement.row_error_px.items():
        print(f"  {name}: median row error {before[0]:.2f} -> {after[0]:.2f} px, 90th percentile "
              f"{before[1]:.2f} -> {after[1]:.2f} px after the correction")
    return 0
