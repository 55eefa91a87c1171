"""``mcpdepth convert IN OUT --to KIND``: reproject an ERP panorama into another projection.

The output is drawn in a pair frame (x on the baseline, roll as :func:`mcpdepth.rig.pair_rotation`):
``--axis X,Y,Z`` gives the baseline direction in the input camera's frame (default ``1,0,0``, for which
the pair frame is the camera frame), or ``--rig RIG.json --pair L,R`` takes the frame of that pair of a
rig, IN being the image of the pair's left camera unless ``--camera`` names the right one.
Images (PNG, JPEG, ...; 8 or 16 bit) are resampled bilinearly, ``.npy``/``.npz`` arrays (depth,
disparity, masks) with nearest neighbours unless ``--mode`` says otherwise. Pixels without a source
ray (the dice's empty cells) are 0.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np

from ..cameras import camera_projection
from ..errors import InputError
from ..geometry import ERP, Cassini, Cubemap, Cylindrical, Perspective, build_map, remap
from ..geometry.base import Projection
from ..io.images import read_image, read_npy, write_image, write_npy
from ..rig import load_rig, pair_rotation

TARGETS = ("erp", "cassini", "cylindrical", "cubemap", "perspective")
ARRAY_SUFFIXES = (".npy", ".npz")


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("convert", help="reproject an ERP panorama (cassini, cylindrical, cubemap, ...)",
                              description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="IN", help="ERP panorama (W = 2H): an image, or a .npy/.npz array")
    p.add_argument("output", metavar="OUT", help="output file (an image, or .npy for array input)")
    p.add_argument("--to", required=True, choices=TARGETS, help="output projection")
    frame = p.add_argument_group("pair frame")
    frame.add_argument("--axis", metavar="X,Y,Z", help="baseline direction in the camera frame (default 1,0,0)")
    frame.add_argument("--rig", metavar="RIG.json", help="rig file; with --pair")
    frame.add_argument("--pair", metavar="L,R", help="the pair's left and right camera names")
    frame.add_argument("--camera", metavar="NAME", help="which camera of the pair IN shows (default: the left one)")
    size = p.add_argument_group("output size")
    size.add_argument("--height", type=int, help="rows (erp: input rows; cassini/cylindrical: input columns, "
                                                 "the 360° axis; perspective: 3/4 of the input rows)")
    size.add_argument("--width", type=int, help="columns (default 2H for erp, H/2 for cassini/cylindrical, "
                                                "the input rows for perspective)")
    size.add_argument("--fov", type=float, help="cylindrical: horizontal FoV in degrees (sets the width; "
                                                "default 2 atan(pi/2) = 115.1)")
    size.add_argument("--layout", choices=("dice", "horizontal"), default="dice", help="cubemap layout")
    size.add_argument("--face-size", type=int, help="cubemap face size in pixels (default: input rows / 2)")
    view = p.add_argument_group("perspective view (in the pair frame)")
    view.add_argument("--persp-fov", type=float, default=90.0, help="horizontal FoV, degrees (default 90)")
    view.add_argument("--yaw", type=float, default=0.0, help="degrees, positive toward +x (right)")
    view.add_argument("--pitch", type=float, default=0.0, help="degrees, positive up (-y)")
    p.add_argument("--mode", choices=("bilinear", "nearest"), help="interpolation (default: bilinear for images, "
                                                                   "nearest for arrays)")
    p.set_defaults(func=run)
    return p


def parse_axis(text: str) -> np.ndarray:
    """``"X,Y,Z"`` -> unit vector; InputError naming ``--axis`` when it is not three finite numbers, not all 0."""
    try:
        axis = np.array([float(t) for t in text.split(",")])
    except ValueError:
        axis = np.zeros(0)
    if axis.shape != (3,) or not np.all(np.isfinite(axis)):
        raise InputError(f"expected three numbers X,Y,Z, got {text!r}", "--axis")
    n = float(np.linalg.norm(axis))
    if n < 1e-9:
        raise InputError("the baseline direction must not be zero", "--axis")
    return axis / n


def _frame(args) -> tuple[np.ndarray, object | None]:
    """(rotation camera -> pair frame, the rig camera IN shows or None)."""
    if args.rig is None:
        if args.pair or args.camera:
            raise InputError("--pair and --camera need --rig", "--rig")
        axis = parse_axis(args.axis) if args.axis is not None else np.array([1.0, 0.0, 0.0])
        return pair_rotation(np.zeros(3), axis, np.eye(3)).T, None
    if args.axis is not None:
        raise InputError("give either --axis or --rig/--pair, not both", "--axis")
    if not args.pair:
        raise InputError("--rig needs --pair L,R", "--pair")
    names = [n.strip() for n in args.pair.split(",")]
    if len(names) != 2 or not all(names):
        raise InputError(f"expected two camera names L,R, got {args.pair!r}", "--pair")
    rig = load_rig(args.rig)
    pair = rig.pair(*names)
    camera = pair.left if args.camera is None else rig.camera(args.camera)
    if camera is not pair.left and camera is not pair.right:
        raise InputError(f"camera {camera.name!r} is not in the pair {pair.name}", "--camera")
    return pair.camera_to_pair(camera), camera


def _read(path: Path) -> np.ndarray:
    if path.suffix.lower() in ARRAY_SUFFIXES:
        data = read_npy(path)
        if data.ndim not in (2, 3) or not (np.issubdtype(data.dtype, np.number) or data.dtype == np.bool_):
            raise InputError(f"expected a numeric (H, W) or (H, W, C) array, got {data.dtype} {data.shape}", str(path))
        return data
    img = read_image(path, color=True)
    # a gray file comes back with three equal channels; keep it single-channel
    return img[..., 0] if (img[..., 0:1] == img).all() else img


def _check_output(args, is_array: bool) -> Path:
    out = Path(args.output)
    if out.is_dir():
        raise InputError("output is a folder, expected a file name", str(out))
    if is_array:
        if out.suffix.lower() != ".npy":
            raise InputError("array input is written as .npy", str(out))
    elif out.suffix.lower() in ARRAY_SUFFIXES or not cv2.haveImageWriter(str(out)):
        raise InputError(f"cannot write an image with suffix {out.suffix!r} (use .png, .jpg, .tif, ...)", str(out))
    return out


def _positive(value: int | None, name: str) -> None:
    if value is not None and value <= 0:
        raise InputError(f"must be a positive number of pixels, got {value}", name)


def target_projection(args, in_height: int, in_width: int) -> tuple[Projection, np.ndarray]:
    """The output projection and the rotation from its frame into the pair frame."""
    for name in ("height", "width", "face_size"):
        _positive(getattr(args, name), "--" + name.replace("_", "-"))
    view = np.eye(3)
    try:
        if args.to == "erp":
            h = args.height or in_height
            proj = ERP(h, args.width or 2 * h)
        elif args.to == "cassini":
            h = args.height or in_width
            proj = Cassini(h, args.width or h // 2)
        elif args.to == "cylindrical":
            if args.fov is not None and args.width is not None:
                raise InputError("give --width or --fov, not both", "--fov")
            proj = Cylindrical.for_pair(args.height or in_width, width=args.width, fov_deg=args.fov)
        elif args.to == "cubemap":
            proj = Cubemap.from_face_size(args.face_size or max(in_height // 2, 1), args.layout)
        else:
            w = args.width or in_height
            proj = Perspective.from_fov(args.height or max(3 * in_height // 4, 1), w, args.persp_fov)
            view = _yaw_pitch(math.radians(args.yaw), math.radians(args.pitch))
    except InputError:
        raise
    except ValueError as e:  # the projections' own size checks
        raise InputError(str(e), "--" + args.to) from None
    return proj, view


def _yaw_pitch(yaw: float, pitch: float) -> np.ndarray:
    """View-to-frame rotation: turn the optical axis +z by ``yaw`` toward +x, then up (toward -y) by ``pitch``."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    r_yaw = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    r_pitch = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    return r_yaw @ r_pitch


def run(args) -> int:
    src_path = Path(args.input)
    camera_to_pair, camera = _frame(args)
    image = _read(src_path)
    is_array = src_path.suffix.lower() in ARRAY_SUFFIXES
    out = _check_output(args, is_array)
    h, w = image.shape[:2]
    if camera is not None and camera.model != "erp":
        src = camera_projection(camera, h, w)
    else:
        if w != 2 * h:
            raise InputError(f"an ERP panorama must be 2:1 (W = 2H), got {w}x{h}", str(src_path))
        src = ERP(h, w)
    dst, view = target_projection(args, h, w)
    # build_map wants the rotation taking output-frame rays into the input camera's frame
    smap = build_map(src, dst, rotation=camera_to_pair.T @ view)
    result = remap(image, smap, mode=args.mode or ("nearest" if is_array else "bilinear"))
    if is_array:
        write_npy(out, result)
    else:
        write_image(out, result)
    print(f"wrote {out} ({args.to}, {dst.height}x{dst.width})")
    return 0

