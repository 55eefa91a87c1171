"""Sequences: one ``predict`` per frame of a rig's recording, with everything loaded once, resumable.

Each camera's frames are a folder of images. Frames are matched across cameras by file name (stem), or,
where the names differ but every folder holds as many images, by their sorted order. Everything built for
the first frame stays warm for the next: the rig (self-calibrated once, on the first frame that allows it),
the matcher or network, and the sampling maps of every pair (cached by :mod:`mcpdepth.geometry.remap`).

Each frame is written to ``OUT/<frame>/`` through a temporary ``OUT/.<frame>.partial/`` folder renamed at
the end, so a frame folder exists only when complete. A rerun skips the frames already there, and a killed
run loses at most the frame in flight. A frame whose image is missing or unreadable is reported in one line
and skipped.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from .errors import InputError

__all__ = ["Frame", "match_frames", "run_sequence", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


@dataclass(frozen=True)
class Frame:
    """One frame of a recording: its name (the output folder) and one image path per camera, in rig order."""

    name: str
    images: tuple[Path, ...]


def _images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise InputError("frames folder not found", str(folder))
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def match_frames(folders: Sequence[str | Path], cameras: Sequence[str]) -> list[Frame]:
    """The frames of ``folders`` (one per camera of ``cameras``, in that order), matched by name or index.

    Raises :class:`InputError` when the folder count is not the camera count, a folder has no images, or the
    folders hold different numbers of images under different names (which frame goes with which is unknown).
    """
    folders = [Path(f) for f in folders]
    if len(folders) != len(cameras):
        raise InputError(f"--frames needs one folder per camera in rig order ({', '.join(cameras)}), "
                         f"got {len(folders)}")
    lists = [_images(f) for f in folders]
    for folder, files in zip(folders, lists):
        if not files:
            raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in the frames folder", str(folder))
    stems = [{p.stem: p for p in files} for files in lists]
    if all(set(s) == set(stems[0]) for s in stems[1:]):
        names = sorted(stems[0])
        return [Frame(n, tuple(s[n] for s in stems)) for n in names]
    counts = [len(files) for files in lists]
    if len(set(counts)) > 1:
        detail = ", ".join(f"{c}: {n}" for c, n in zip(cameras, counts))
        raise InputError(f"the cameras' frame counts differ and their file names do not match ({detail})",
                         str(folders[counts.index(min(counts))]))
    width = max(6, len(str(counts[0])))
    return [Frame(f"{i:0{width}d}", tuple(files[i] for files in lists)) for i in range(counts[0])]


def run_sequence(frames: Sequence[Frame], out: str | Path, process: Callable[[Frame, Path], None],
                 progress: bool = True, log=None) -> dict[str, object]:
    """Run ``process(frame, folder)`` for every frame not yet in ``out``, each into a fresh temporary folder
    renamed to ``out/<frame.name>`` when it returns. An :class:`InputError` from a frame is one line on
    ``log`` (default standard error) and the frame is skipped; anything else stops the run (the frame in
    flight is discarded).

    Returns ``{"done": [...], "skipped": [...], "failed": [...], "seconds_per_frame": float}``.
    """
    from tqdm import tqdm

    log = sys.stderr if log is None else log
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done, skipped, failed, times = [], [], [], []
    todo = []
    for f in frames:
        (skipped if (out / f.name).is_dir() else todo).append(f)
    bar = tqdm(todo, desc="frames", unit="frame", disable=not progress, file=log)
    for frame in bar:
        partial = out / f".{frame.name}.partial"
        shutil.rmtree(partial, ignore_errors=True)  # what a killed run left
        partial.mkdir()
        t0 = time.perf_counter()
        try:
            process(frame, partial)
        except InputError as e:
            shutil.rmtree(partial, ignore_errors=True)
            failed.append(frame.name)
            tqdm.write(f"frame {frame.name}: skipped: {e}", file=log)
            continue
        except BaseException:
            shutil.rmtree(partial, ignore_errors=True)
            raise
        os.replace(partial, out / frame.name)
        times.append(time.perf_counter() - t0)
        done.append(frame.name)
    return {"done": done, "skipped": [f.name for f in skipped], "failed": failed,
            "seconds_per_frame": sum(times) / len(times) if times else float("nan")}
