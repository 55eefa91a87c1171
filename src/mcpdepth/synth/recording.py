"""The recording layout: a synthetic rig's frames as ``predict --frames`` reads them, with ground truth.

::

    ROOT/rig.json                     the rig (with capture mode's calibration error, if asked), a top-level
                                      "synth" object: seed, kind, max_range, height, frames, motion, fps
    ROOT/rig_exact.json               the exact rig (only with the calibration effect)
    ROOT/frames/<cam>/<frame>.png     ERP colour, H x 2H uint8 RGB; <frame> = 000000, 000001, ...
    ROOT/range/<cam>/<frame>.npy      float32 H x 2H ground-truth range (m), sky = max_range
    ROOT/walker.json                  motion "walk": the walker's centre (m, rig frame) in each frame
    ROOT/poses.json                   motion "rig": the rig's true pose in each frame (rig-to-scene, the scene
                                      frame = the rig frame of frame 0) and the reference camera's motion from
                                      the previous frame (see :func:`rig_poses`)

so that ``mcpdepth predict --rig ROOT/rig.json --out OUT --frames ROOT/frames/<cam> ...`` (cameras in rig
order) runs it and ``OUT/<frame>/depth.npy`` compares with ``ROOT/range/<reference>/<frame>.npy``. Every file
is written atomically; a frame is a pure function of the scene, the motion and its index, so frames can be
rendered in any order or in parallel.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io.atomic import write_text_atomic
from ..io.images import write_image, write_npy
from ..rig import Rig
from .motion import FPS, WALKER_HEIGHT, WALKER_RADIUS, RigPath, Walk, rig_at, scene_at
from .render import render_rig
from .scene import Scene

__all__ = ["frame_name", "write_recording_frame", "write_recording_rig", "rig_poses"]


def frame_name(index: int) -> str:
    return f"{index:06d}"


def write_recording_frame(root: str | Path, index: int, scene: Scene, rig: Rig, height: int, motion: str,
                          walk: Walk | None = None, capture=None, supersample: int = 1,
                          path: RigPath | None = None) -> None:
    """Render frame ``index`` of every camera and write its images and ground truth under ``root``.

    With motion ``rig``, ``path`` moves the rig (:func:`mcpdepth.synth.motion.rig_at`); the ground truth is
    each camera's range from where it is in that frame.

    ``scene`` is the recording's still scene (capture mode's plain surfaces already applied by the caller, as
    :func:`write_recording_rig` returns it); ``capture`` adds the photometric effects with fresh noise in
    every frame (:func:`mcpdepth.synth.capture.photometric` with ``frame``)."""
    root = Path(root)
    if motion == "rig":
        if path is None:
            raise ValueError("motion 'rig' needs a planned rig path")
        renders = render_rig(scene, rig_at(rig, path, index), height, supersample)
    else:
        renders = render_rig(scene_at(scene, index, motion, walk), rig, height, supersample)
    for i, cam in enumerate(rig.cameras):
        rgb, rng = renders[cam.name]
        if capture is not None:
            from .capture import photometric

            rgb = photometric(rgb, scene.seed, i, capture, frame=index)
        write_image(root / "frames" / cam.name / f"{frame_name(index)}.png", rgb)
        write_npy(root / "range" / cam.name / f"{frame_name(index)}.npy", rng.astype(np.float32))


def write_recording_rig(root: str | Path, scene: Scene, rig: Rig, height: int, frames: int, motion: str,
                        walk: Walk | None = None, capture=None, path: RigPath | None = None) -> Scene:
    """Write ``rig.json`` (and ``rig_exact.json``, ``walker.json``, ``poses.json``); returns the scene the frames
    are rendered from (with capture mode's plain surfaces where ``capture`` asks for them)."""
    root = Path(root)
    written = rig
    if capture is not None:
        from .capture import calibration_error, plain_scene

        scene = plain_scene(scene, scene.seed, capture)
        written = calibration_error(rig, scene.seed, capture)
    if written is not rig:
        write_text_atomic(root / "rig_exact.json", json.dumps(rig.to_json(), indent=2) + "\n")
    data = written.to_json()
    data["synth"] = {"seed": scene.seed, "kind": scene.kind, "max_range": scene.max_range, "height": int(height),
                     "frames": int(frames), "motion": motion, "fps": FPS}
    write_text_atomic(root / "rig.json", json.dumps(data, indent=2) + "\n")
    if walk is not None:
        centres = {frame_name(k): [round(float(x), 6) for x in walk.position(k)] for k in range(frames)}
        write_text_atomic(root / "walker.json", json.dumps({"radius": WALKER_RADIUS, "height": WALKER_HEIGHT, "centre": centres},
                                                           indent=1) + "\n")
    if path is not None:
        write_text_atomic(root / "poses.json", json.dumps(rig_poses(rig, path, frames), indent=1) + "\n")
    return scene


def _rounded(a: np.ndarray) -> list:
    return np.round(np.asarray(a, np.float64), 9).tolist()


def rig_poses(rig: Rig, path: RigPath, frames: int) -> dict:
    """``poses.json``'s content: per frame name, ``rig_to_scene`` ``{"rotation": 3x3, "translation": 3}``
    (``X_scene = R @ X_rig + t``, m) and, from frame 1 on, ``reference_motion`` ``{"rotation", "translation"}``:
    the reference camera's motion from the previous frame, ``X_k = R @ X_{k-1} + t`` for a static point in the
    reference camera's frame at frames ``k-1`` and ``k`` (what :func:`mcpdepth.egomotion.estimate_motion`
    estimates)."""
    ref = rig.reference_camera
    out: dict = {"convention": "rig_to_scene: X_scene = R X_rig + t; reference_motion: X_k = R X_(k-1) + t "
                               "in the reference camera's frame; metres", "reference": ref.name, "frames": {}}
    prev = None
    for k in range(frames):
        rot, t = path.pose(k)
        cam_r, cam_t = rot @ ref.rotation, rot @ ref.position + t  # reference camera-to-scene
        entry: dict = {"rig_to_scene": {"rotation": _rounded(rot), "translation": _rounded(t)}}
        if prev is not None:
            r0, t0 = prev  # X_k = cam_r^T (cam_r0 X_0 + t0 - cam_t)
            entry["reference_motion"] = {"rotation": _rounded(cam_r.T @ r0), "translation": _rounded(cam_r.T @ (t0 - cam_t))}
        out["frames"][frame_name(k)] = entry
        prev = (cam_r, cam_t)
    return out
