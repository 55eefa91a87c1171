"""Import OCamCalib (Scaramuzza) calibrations: ``calib_results.txt``-style files plus a rig pose file.

The text file (OCamCalib's ``export`` / the C ``get_ocam_model`` format) holds, after ``#`` comments:
``pol`` (count then ascending coefficients), ``invpol`` (same), the center ``row col`` (0-based),
the affine ``c d e`` and the image ``height width``.

The pose file (SweepNet / OmniMVS ``poses.txt``) has one line per camera, ``rx ry rz tx ty tz``:
a rotation vector (radians) and a translation in millimetres, the first camera being the origin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry.rotation import rotation_from_vector
from ..io.text import read_text_file


def _numbers(line: str, path: Path, what: str) -> list[float]:
    try:
        return [float(x) for x in line.split()]
    except ValueError:
        raise InputError(f"{what}: expected numbers, got {line.strip()[:60]!r}", str(path)) from None


def read_ocam_file(path: str | Path) -> dict:
    """Read one OCamCalib text file into the rig file's ``ocam`` fields (see :mod:`mcpdepth.cameras`).

    Returns ``{"model": "ocam", "pol", "invpol", "xc", "yc", "affine", "image_size"}``; ``image_size`` is
    ``[width, height]``. Raises InputError naming the file when it is missing or malformed.
    """
    path = Path(path)
    text = read_text_file(path, "OCamCalib file")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 5:
        raise InputError(f"not an OCamCalib file: expected 5 data lines (pol, invpol, center, affine, size), "
                         f"got {len(lines)}", str(path))
    polys = []
    for line, what in zip(lines[:2], ("pol", "invpol")):
        vals = _numbers(line, path, what)
        n = int(vals[0]) if vals and vals[0] == int(vals[0]) else -1
        if n < 1 or len(vals) != n + 1:
            raise InputError(f"{what}: the count {vals[0] if vals else '?'} does not match "
                             f"{len(vals) - 1} coefficients", str(path))
        polys.append(vals[1:])
    center = _numbers(lines[2], path, "center")
    affine = _numbers(lines[3], path, "affine")
    size = _numbers(lines[4], path, "image size")
    if len(center) != 2 or len(affine) != 3 or len(size) != 2:
        raise InputError("center must be 2 numbers (row col), affine 3 (c d e), size 2 (height width)", str(path))
    if not all(np.isfinite(polys[0] + polys[1] + center + affine)):
        raise InputError("contains NaN or infinity", str(path))
    if not polys[0][0] < 0:
        raise InputError(f"pol[0] must be negative, got {polys[0][0]:g}", str(path))
    height, width = size
    if height != int(height) or width != int(width) or height <= 0 or width <= 0:
        raise InputError(f"image size must be positive integers, got {height:g} x {width:g}", str(path))
    return {"model": "ocam", "pol": polys[0], "invpol": polys[1], "xc": center[0], "yc": center[1],
            "affine": affine, "image_size": [int(width), int(height)]}


def read_poses_file(path: str | Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read a SweepNet/OmniMVS pose file: per camera ``(rotation 3x3, position (3,) in metres)``.

    Each line is ``rx ry rz tx ty tz``: a rotation vector (radians) and a translation (mm). Checked on the
    SweepNet real rig (rectified pairs put matched features on the same rows only this way), both are
    **camera-to-rig** in our camera frame (x right, y down, z forward; OCamCalib's own axes already
    converted, see :mod:`mcpdepth.geometry.ocam`): ``X_rig = R(r) X_cam + t``, so ``t`` is the camera center.
    """
    path = Path(path)
    text = read_text_file(path, "pose file")
    poses = []
    for k, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        vals = _numbers(line, path, f"line {k}")
        if len(vals) != 6 or not np.all(np.isfinite(vals)):
            raise InputError(f"line {k}: expected 6 finite numbers (rx ry rz tx ty tz), got {len(vals)}", str(path))
        poses.append((rotation_from_vector(np.asarray(vals[:3])), np.asarray(vals[3:]) / 1000.0))
    if not poses:
        raise InputError("no poses in the file", str(path))
    return poses


def ocam_files(folder: str | Path) -> list[Path]:
    """The OCamCalib files of a calibration folder: ``ocam1.txt, ocam2.txt, ...`` in numeric order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("calibration folder not found", str(folder))
    files = sorted(folder.glob("ocam*.txt"), key=lambda p: (len(p.stem), p.stem))
    if not files:
        raise InputError("no ocam*.txt files in the calibration folder", str(folder))
    return files


def rig_from_ocamcalib(folder: str | Path, poses: str | Path | None = None, fov_deg: float | None = None,
                       images: dict[str, str] | None = None, reference: str | None = None) -> dict:
    """A rig JSON object (``shared/spec/conventions.md``) from a SweepNet-style calibration folder.

    ``folder`` holds ``ocam<i>.txt`` (camera ``cam<i>``) and ``poses.txt`` (or ``poses``: one line per camera,
    in the same order). ``fov_deg`` (full lens FoV, e.g. 220 for SweepNet's lenses) bounds each camera's valid
    rays; without it the mask is the largest circle around the center inside the image. ``images`` maps
    camera names to image paths (relative to where the rig file will be written).
    """
    files = ocam_files(folder)
    pose_path = Path(poses) if poses is not None else Path(folder) / "poses.txt"
    pose_list = read_poses_file(pose_path)
    if len(pose_list) != len(files):
        raise InputError(f"{len(pose_list)} poses for {len(files)} ocam files ({', '.join(f.name for f in files)})",
                         str(pose_path))
    cameras = []
    for f, (rot, pos) in zip(files, pose_list):
        name = "cam" + f.stem[len("ocam"):]
        entry = {"name": name, **read_ocam_file(f), "position": pos.tolist(), "rotation": rot.tolist()}
        if fov_deg is not None:
            entry["fov_deg"] = float(fov_deg)
        if images and name in images:
            entry["image"] = images[name]
        cameras.append(entry)
    return {"reference": reference or cameras[0]["name"], "cameras": cameras}
