"""Sequences: one ``predict`` per frame of a rig's recording, with everything loaded once, resumable.

Each camera's frames are a folder of images, or a video file. Frames are matched across cameras by file name
(stem), or, where the names differ but every folder holds as many images, by their sorted order; video frames
by their index (frame ``k`` of every file, named ``000123``). Everything built for
the first frame stays warm for the next: the rig (self-calibrated once, on the first frame that allows it),
the matcher or network, and the sampling maps of every pair (cached by :mod:`mcpdepth.geometry.remap`).

Each frame is written to ``OUT/<frame>/`` through a temporary ``OUT/.<frame>.partial/`` folder renamed at
the end, so a frame folder exists only when complete. A rerun skips the frames already there, and a killed
run loses at most the frame in flight. A frame whose image is missing or unreadable is reported in one line
and skipped. Frame counts that differ between the cameras, an unreadable video, or a video frame size that
does not fit its camera are errors before any work.
"""

from __future__ import annotations

import functools
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from .errors import InputError
from .io.video import VIDEO_SUFFIXES, VideoReader, probe_video

__all__ = ["Frame", "match_frames", "FrameLoader", "run_sequence", "run_pipelined", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


@dataclass(frozen=True)
class Frame:
    """One frame of a recording: its name (the output folder) and one path per camera, in rig order: the
    image files, or the video files whose frame ``index`` (0-based) it is."""

    name: str
    images: tuple[Path, ...]
    index: int | None = None


def _images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise InputError("frames folder not found", str(folder))
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _is_video(path: Path) -> bool:
    return not path.is_dir() and (path.is_file() or path.suffix.lower() in VIDEO_SUFFIXES)


@functools.lru_cache(maxsize=256)
def _probe_file(path: Path, mtime_ns: int, size: int):
    return probe_video(path)


def _probe(path: Path):
    """:func:`probe_video`, once per file and version of it (the frame loader asks again for the sizes)."""
    try:
        st = path.stat()
    except OSError:
        return probe_video(path)  # its one-line error
    return _probe_file(path, st.st_mtime_ns, st.st_size)


def _frame_name(index: int, count: int) -> str:
    return f"{index:0{max(6, len(str(count)))}d}"


def _count_error(cameras: Sequence[str], counts: Sequence[int], sources: Sequence[Path], what: str) -> InputError:
    detail = ", ".join(f"{c}: {n}" for c, n in zip(cameras, counts))
    return InputError(f"the cameras' frame counts differ{what} ({detail})", str(sources[counts.index(min(counts))]))


def match_frames(folders: Sequence[str | Path], cameras: Sequence[str]) -> list[Frame]:
    """The frames of ``folders`` (one folder or video file per camera of ``cameras``, in that order), matched
    by name or index.

    Raises :class:`InputError` when the count is not the camera count, folders and videos are mixed, a folder
    has no images, a video cannot be read, the videos' frame counts differ, or the folders hold different
    numbers of images under different names (which frame goes with which is unknown).
    """
    folders = [Path(f) for f in folders]
    if len(folders) != len(cameras):
        raise InputError(f"--frames needs one folder per camera, or one video per camera, in rig order ({', '.join(cameras)}), "
                         f"got {len(folders)}")
    videos = [_is_video(f) for f in folders]
    if any(videos) and not all(videos):
        raise InputError("--frames takes a folder per camera or a video per camera, not both",
                         str(folders[videos.index(True)]))
    if all(videos):
        counts = [_probe(f).frames for f in folders]
        if len(set(counts)) > 1:
            raise _count_error(cameras, counts, folders, "")
        return [Frame(_frame_name(i, counts[0]), tuple(folders), i) for i in range(counts[0])]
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
        raise _count_error(cameras, counts, folders, " and their file names do not match")
    return [Frame(_frame_name(i, counts[0]), tuple(files[i] for files in lists)) for i in range(counts[0])]


class FrameLoader:
    """``loader(frame)`` -> ``{camera name: (H, W, 3) uint8 RGB}``: the frame's images, read from its files
    (:func:`mcpdepth.pipeline.load_rig_images`, with its checks) or decoded from the cameras' videos.

    For videos, the frame sizes are checked against the cameras once, here (an :class:`InputError` naming the
    file before any work), as ``load_rig_images`` checks image files: an ERP frame is 2:1, a rig's ERP frames
    have one size, and each fits its camera model. The decoders stay open between frames (frames are read in
    order); :meth:`close` closes them.
    """

    def __init__(self, rig, frames: Sequence[Frame]):
        from .cameras import ImageSizes

        self.rig = rig
        self.readers: list[VideoReader] = []
        self.sizes: list[tuple[int, int]] = []
        if not frames or frames[0].index is None:
            return
        sizes = ImageSizes("video frame")
        for cam, path in zip(rig.cameras, frames[0].images):
            info = _probe(path)
            h, w = info.height, info.width
            sizes.check(cam, h, w, path)
            self.readers.append(VideoReader(path))
            self.sizes.append((h, w))

    def __call__(self, frame: Frame) -> dict:
        if frame.index is None:
            from .pipeline import load_rig_images

            return load_rig_images(self.rig, frame.images)
        images = {}
        for cam, reader, size in zip(self.rig.cameras, self.readers, self.sizes):
            img = reader.read(frame.index)
            if img.shape[:2] != size:
                raise InputError(f"frame {frame.index} is {img.shape[1]}x{img.shape[0]}, the video's first "
                                 f"{size[1]}x{size[0]}", str(reader.path))
            images[cam.name] = img
        return images

    def close(self) -> None:
        for reader in self.readers:
            reader.close()


def run_sequence(frames: Sequence[Frame], out: str | Path, process: Callable[[Frame, Path], None],
                 progress: bool = True, log=None) -> dict[str, object]:
    """Run ``process(frame, folder)`` for every frame not yet in ``out``, each into a fresh temporary folder
    renamed to ``out/<frame.name>`` when it returns. An :class:`InputError` from a frame is one line on
    ``log`` (default standard error) and the frame is skipped; anything else stops the run (the frame in
    flight is discarded).

    Returns ``{"done": [...], "skipped": [...], "failed": [...], "seconds_per_frame": float}``.
    """
    return run_pipelined(frames, out, lambda frame: frame, _inline(lambda frame: None),
                         lambda frame, _, folder: process(frame, folder), progress=progress, log=log)


class _Done:
    """A finished future's face for work done at once in this process (``run_pipelined`` with one worker)."""

    def __init__(self, fn: Callable, payload):
        try:
            self._value, self._error = fn(payload), None
        except Exception as e:  # noqa: BLE001 - raised again by result(), as a pool's future does
            self._value, self._error = None, e

    def result(self):
        if self._error is not None:
            raise self._error
        return self._value

    def cancel(self) -> bool:
        return False


def _inline(fn: Callable) -> Callable:
    return lambda payload: _Done(fn, payload)


def run_pipelined(frames: Sequence[Frame], out: str | Path, load: Callable, submit: Callable, finish: Callable,
                  in_flight: int = 1, progress: bool = True, log=None) -> dict[str, object]:
    """Every frame not yet in ``out``, in three stages: ``load(frame)`` here, ``submit(payload)`` (a future:
    the frame's computation, here or in a worker process), and ``finish(frame, result, folder)`` here, in frame
    order, into a fresh temporary folder renamed to ``out/<frame.name>`` when it returns.

    Up to ``in_flight`` frames are loaded and submitted ahead of the one being finished (1: one frame at a
    time), so that workers compute the next frames while this process writes; a killed run loses at most
    those. An :class:`InputError` from any stage is one line on ``log`` (default standard error) and the
    frame is skipped; anything else stops the run, cancels what was submitted and leaves no partial folder.

    Returns ``{"done": [...], "skipped": [...], "failed": [...], "seconds_per_frame": float}`` (wall time
    from the first load to the last frame written, per frame written).
    """
    from collections import deque

    from tqdm import tqdm

    log = sys.stderr if log is None else log
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done, skipped, failed = [], [], []
    todo = []
    for f in frames:
        (skipped if (out / f.name).is_dir() else todo).append(f)
    bar = tqdm(total=len(todo), desc="frames", unit="frame", disable=not progress, file=log)
    queue = iter(todo)
    pending: deque = deque()

    def fail(frame: Frame, error: InputError) -> None:
        failed.append(frame.name)
        bar.update()
        tqdm.write(f"frame {frame.name}: skipped: {error}", file=log)

    def fill() -> None:
        while len(pending) < max(1, in_flight):
            frame = next(queue, None)
            if frame is None:
                return
            try:
                pending.append((frame, submit(load(frame))))
            except InputError as e:
                fail(frame, e)

    t0 = time.perf_counter()
    partial = None
    try:
        fill()
        while pending:
            frame, future = pending.popleft()
            try:
                result = future.result()
            except InputError as e:
                fail(frame, e)
                fill()
                continue
            if in_flight > 1:
                fill()  # the next frames start while this one is written
            partial = out / f".{frame.name}.partial"
            shutil.rmtree(partial, ignore_errors=True)  # what a killed run left
            partial.mkdir()
            try:
                finish(frame, result, partial)
            except InputError as e:
                shutil.rmtree(partial, ignore_errors=True)
                partial = None
                fail(frame, e)
                fill()
                continue
            os.replace(partial, out / frame.name)
            partial = None
            done.append(frame.name)
            bar.update()
            fill()
    except BaseException:
        if partial is not None:
            shutil.rmtree(partial, ignore_errors=True)
        for _, future in pending:
            future.cancel()
        raise
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    return {"done": done, "skipped": [f.name for f in skipped], "failed": failed,
            "seconds_per_frame": seconds / len(done) if done else float("nan")}
