"""Write rendered scenes in three dataset layouts: the project's native one, Deep360's and 3D60's.

Native (one folder per scene)::

    ROOT/<split>/<scene>/rig.json          the rig (``shared/spec/conventions.md``) with image paths
                                           "<cam>.png", plus a top-level "synth" object: seed, kind,
                                           max_range (m; the sky's range), height
    ROOT/<split>/<scene>/<cam>.png         ERP color, H x 2H, uint8 RGB
    ROOT/<split>/<scene>/<cam>_range.npy   float32 H x 2H range in meters; sky = max_range, 0 = no ray
    ROOT/<split>.txt                       the split: one scene folder per line, relative to ROOT

Deep360 (MODE's layout; pair frames from :mod:`mcpdepth.datasets.frames`: a Deep360 Cassini pixel
is our Cassini pixel of the same pair, so the images are rendered straight into our Cassini frames)::

    ROOT/<episode>/<split>/rgb/<frame>_<pair>_rgb1.png   left, Cassini 2H x H (H = ERP height)
    ROOT/<episode>/<split>/rgb/<frame>_<pair>_rgb2.png   right
    ROOT/<episode>/<split>/disp/<frame>_<pair>_disp.npz  arr_0: float32 Cassini disparity (px), every pixel
                                                          with a surface (occluded ones too, as in
                                                          Deep360); valid: bool, seen by both cameras
    ROOT/<episode>/<split>/depth/<frame>_depth.npz       arr_0: float32 range of camera 1 in pair 12's
                                                          Cassini image, sky = max_range (1000 outdoors)

with pairs 12, 13, 14, 23, 24, 34 of the rig's cameras 1..4 (in file order). Pair frames are taken
upright (y = the rig's down axis), as MODE's rotations about the vertical: camera orientations do not
change a Deep360 frame.

3D60 (one folder per subset; paths in the split file are relative to ROOT)::

    ROOT/<subset>/<idx>_<scene>_color_0_<tag>_0.0.png    ERP color (H x 2H, 3D60: 256 x 512), invalid (64, 64, 64)
    ROOT/<subset>/<idx>_<scene>_depth_0_<tag>_0.0.exr    float32 range (m), single channel, invalid = inf
    ROOT/<subset>/<idx>_<scene>_normal_0_<tag>_0.0.exr   float32 unit normals in the camera frame (R, G, B = x, y, z)
    ROOT/<split>.txt                                     9 paths per line: colors, depths, normals of
                                                         Left_Down (center), Right, Up

Tags Left_Down, Right, Up are the rig's cameras 1, 2, 3 (the triangle rig: center, right, up). The sky
is invalid. The EXR is written by the OpenEXR package (:mod:`mcpdepth.io.exr`, ZIP-compressed float32, as
3D60's own files can be); ``depth_format="npy"`` writes ``.npy`` next to the EXR name instead (what
:func:`mcpdepth.datasets.threed60.read_depth` reads when the EXR is missing).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

import numpy as np  # noqa: E402

from ..datasets.frames import DEEP360_DEPTH_PAIR, DEEP360_PAIRS, THREED60_FILE_TAGS, THREED60_INVALID_RGB  # noqa: E402
from ..errors import InputError  # noqa: E402
from ..geometry.cassini import Cassini  # noqa: E402
from ..io.atomic import write_text_atomic  # noqa: E402
from ..io.images import write_image, write_npy, write_npz  # noqa: E402
from ..rig import Rig, StereoPair, pair_rotation  # noqa: E402
from ..io.exr import write_exr  # noqa: E402
from .ground_truth import render_pair, view_camera  # noqa: E402
from .raycast import cast  # noqa: E402
from .render import render_camera, render_rig  # noqa: E402
from .scene import Scene, sky_mask  # noqa: E402

#: Deep360's camera names in pair codes, by position in the rig (cam1 .. cam4 = the rig's cameras 1 .. 4)
_DEEP360_CAMERA_INDEX = {"cam1": 0, "cam2": 1, "cam3": 2, "cam4": 3}
THREED60_TAGS = tuple(THREED60_FILE_TAGS.values())  # Left_Down, Right, Up


def write_split(root: str | Path, split: str, lines: Iterable[str]) -> Path:
    """Write ``ROOT/<split>.txt``, one entry per line."""
    return write_text_atomic(Path(root) / f"{split}.txt", "".join(f"{line}\n" for line in lines))


# ------------------------------------------------------------------------------------------ native

def write_native(root: str | Path, name: str, scene: Scene, rig: Rig, height: int, split: str = "train",
                 supersample: int = 1, capture=None) -> Path:
    """Render every camera of ``rig`` (ERP ``height`` x ``2 height``) and write scene folder ``ROOT/<split>/<name>``.

    ``capture`` (:class:`~mcpdepth.synth.capture.CaptureEffects`) renders it as real cameras record it: plain
    surfaces, the photometric effects on the PNGs, and ``rig.json`` with the calibration error; the
    ``*_range.npy`` ground truth and ``rig_exact.json`` keep the exact rig.
    Returns the folder's path relative to ``root`` (the line of the split file).
    """
    folder = Path(root) / split / name
    written = rig
    if capture is not None:
        from .capture import calibration_error, photometric, plain_scene

        scene = plain_scene(scene, scene.seed, capture)
        written = calibration_error(rig, scene.seed, capture)
    renders = render_rig(scene, rig, height, supersample)
    for i, cam in enumerate(rig.cameras):
        rgb, rng = renders[cam.name]
        if capture is not None:
            rgb = photometric(rgb, scene.seed, i, capture)
        write_image(folder / f"{cam.name}.png", rgb)
        write_npy(folder / f"{cam.name}_range.npy", rng.astype(np.float32))
    if written is not rig:
        exact = rig.to_json()
        for entry in exact["cameras"]:
            entry["image"] = f"{entry['name']}.png"
        write_text_atomic(folder / "rig_exact.json", json.dumps(exact, indent=2) + "\n")
    data = written.to_json()
    for entry in data["cameras"]:
        entry["image"] = f"{entry['name']}.png"
    data["synth"] = {"seed": scene.seed, "kind": scene.kind, "max_range": scene.max_range, "height": int(height)}
    write_text_atomic(folder / "rig.json", json.dumps(data, indent=2) + "\n")
    return Path(split) / name


# ----------------------------------------------------------------------------------------- Deep360

def deep360_pairs_of(rig: Rig) -> list[tuple[str, StereoPair]]:
    """Deep360's six pairs (12 .. 34, :data:`~mcpdepth.datasets.frames.DEEP360_PAIRS`) of the rig's four
    cameras in file order, with upright pair frames (for the Deep360 rig: ``frames.deep360_pairs()``)."""
    if len(rig.cameras) != 4:
        raise InputError(f"the Deep360 layout needs a 4-camera rig, this one has {len(rig.cameras)}", rig._where)
    out = []
    for k, (code, (left, right)) in enumerate(DEEP360_PAIRS.items()):
        a, b = rig.cameras[_DEEP360_CAMERA_INDEX[left]], rig.cameras[_DEEP360_CAMERA_INDEX[right]]
        rot = pair_rotation(a.position, b.position, np.eye(3))
        out.append((code, StereoPair(k, a, b, float(np.linalg.norm(b.position - a.position)), rot)))
    return out


def write_deep360(root: str | Path, frame: int | str, scene: Scene, rig: Rig, height: int = 512,
                  episode: str = "ep1_500frames", split: str = "training", supersample: int = 1) -> list[Path]:
    """Render and write one Deep360 frame (6 Cassini pairs of ``2 height`` x ``height``, disparities, depth).

    ``height`` is the cameras' ERP height (512 gives Deep360's 1024 x 512 pair images). Returns the files.
    """
    base = Path(root) / episode / split
    tag = f"{frame:06d}" if isinstance(frame, int) else str(frame)
    cas = Cassini(height=2 * height, width=height)
    files = []
    for code, pair in deep360_pairs_of(rig):
        left, right, disp, valid, left_range = render_pair(scene, pair, cas, supersample)
        files += [write_image(base / "rgb" / f"{tag}_{code}_rgb1.png", left),
                  write_image(base / "rgb" / f"{tag}_{code}_rgb2.png", right),
                  write_npz(base / "disp" / f"{tag}_{code}_disp.npz", arr_0=disp, valid=valid)]
        if code == DEEP360_DEPTH_PAIR:
            files.append(write_npz(base / "depth" / f"{tag}_depth.npz", arr_0=left_range.astype(np.float32)))
    return files


# -------------------------------------------------------------------------------------------- 3D60

def _write_float_exr(path: Path, image: np.ndarray) -> None:
    write_exr(path, image.astype(np.float32), compression="zip")


def render_normals(scene: Scene, camera, projection) -> np.ndarray:
    """Unit surface normals (float32 (H, W, 3)) in the camera's frame, facing the camera; 0 for the sky."""
    u, v = projection.pixel_grid(np.float64)
    rays, valid = projection.pixel_to_ray(u, v)
    rot = np.asarray(camera.rotation, np.float64)
    hit = cast(scene.primitives, camera.position, rays.reshape(-1, 3) @ rot.T)
    normals = np.where((hit.hit & (hit.t <= scene.max_range))[:, None], hit.normal @ rot, 0.0)
    return np.where(valid[..., None], normals.reshape(*projection.shape, 3), 0.0).astype(np.float32)


def write_3d60(root: str | Path, index: int, name: str, scene: Scene, rig: Rig, height: int = 256,
               subset: str = "Matterport3D", supersample: int = 1, depth_format: str = "exr") -> str:
    """Render the rig's three cameras (Left_Down, Right, Up) as ERP ``height`` x ``2 height`` and write them.

    ``depth_format``: ``"exr"`` (3D60's) or ``"npy"`` (next to the EXR name). Returns the split-file line.
    """
    if len(rig.cameras) != 3:
        raise InputError(f"the 3D60 layout needs a 3-camera rig (center, right, up), this one has {len(rig.cameras)}",
                         rig._where)
    if depth_format not in ("exr", "npy"):
        raise ValueError(f"depth_format must be 'exr' or 'npy', got {depth_format!r}")
    from ..cameras import camera_projection

    folder = Path(root) / subset
    stem = f"{index}_{name}"
    paths: dict[str, list[str]] = {"color": [], "depth": [], "normal": []}
    for cam, tag in zip(rig.cameras, THREED60_TAGS):
        proj = camera_projection(cam, height, 2 * height)
        rgb, rng = render_camera(scene, cam, proj, supersample)
        invalid = sky_mask(rng, scene) | (rng <= 0)
        rgb[invalid] = THREED60_INVALID_RGB
        depth = np.where(invalid, np.inf, rng).astype(np.float32)
        normals = render_normals(scene, view_camera(cam.name, cam.position, cam.rotation), proj)
        names = {k: f"{stem}_{k}_0_{tag}_0.0.{'png' if k == 'color' else 'exr'}" for k in paths}
        write_image(folder / names["color"], rgb)
        if depth_format == "exr":
            _write_float_exr(folder / names["depth"], depth)
        else:
            write_npy((folder / names["depth"]).with_suffix(".npy"), depth)
        _write_float_exr(folder / names["normal"], normals)
        for k in paths:
            paths[k].append(f"./{subset}/{names[k]}")
    return " ".join(paths["color"] + paths["depth"] + paths["normal"])
