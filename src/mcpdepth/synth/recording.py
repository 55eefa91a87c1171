"""The recording layout: a synthetic rig's frames as ``predict --frames`` reads them, with ground truth.

::

    ROOT/rig.json                     the rig (with capture mode's calibration error, if asked), a top-level
                                      "synth" object: seed, kind, max_range, height, frames, motion, fps
    ROOT/rig_exact.json               the exact rig (only with the calibration effect)
    ROOT/frames/<cam>/<frame>.png     ERP colour, H x 2H uint8 RGB; <frame> = 000000, 000001, ...
    ROOT/range/<cam>/<frame>.npy      float32 H x 2H ground-truth range (m), sky = max_range
    ROOT/walker.json                  motion "walk": the walker's centre (m, rig frame) in each frame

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
from .motion import FPS, WALKER_HEIGHT, WALKER_RADIUS, Walk, scene_at
from .render import render_rig
from .scene import Scene

__all__ = ["frame_name", "write_recording_frame", "write_recording_rig"]


def frame_name(index: int) -> str:
    return f"{index:06d}"


def write_recording_frame(root: str | Path, index: int, scene: Scene, rig: Rig, height: int, motion: str,
                          walk: Walk | None = None, capture=None, supersample: int = 1) -> None:
    """Render frame ``index`` of every camera and write its images and ground truth under ``root``.

    ``scene`` is the recording's still scene (capture mode's plain surfaces already applied by the caller, as
    :func:`write_recording_rig` returns it); ``capture`` adds the photometric effects with fresh noise in
    every frame (:func:`mcpdepth.synth.capture.photometric` with ``frame``)."""
    root = Path(root)
    renders = render_rig(scene_at(scene, index, motion, walk), rig, height, supersample)
    for i, cam in enumerate(rig.cameras):
        rgb, rng = renders[cam.name]
        if capture is not None:
            from .capture import photometric

            rgb = photometric(rgb, scene.seed, i, capture, frame=index)
        write_image(root / "frames" / cam.name / f"{frame_name(index)}.png", rgb)
        write_npy(root / "range" / cam.name / f"{frame_name(index)}.npy", rng.astype(np.float32))


def write_recording_rig(root: str | Path, scene: Scene, rig: Rig, height: int, frames: int, motion: str,
                        walk: Walk | None = None, capture=None) -> Scene:
    """Write ``rig.json`` (and ``rig_exact.json``, ``walker.json``); returns the scene the frames are rendered
    from (with capture mode's plain surfaces where ``capture`` asks for them)."""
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
    return scene
