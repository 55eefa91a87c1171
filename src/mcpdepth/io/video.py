"""Video files as frames: counted without decoding, read forward as RGB arrays, through PyAV (FFmpeg).

A rig's recording may be one video file per camera. :func:`probe_video` opens a file, decodes its first frame
and counts its frames (the video stream's packets, demuxed, not decoded), so that an unreadable file or
cameras whose frame counts differ are found before any work. :class:`VideoReader` decodes frames in order;
asking for frame ``k`` decodes forward to it (a resumed run skips what it already wrote without seeking:
seeking lands on key frames, and decoding forward is the one way to be sure frame ``k`` is the ``k``-th).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["VIDEO_SUFFIXES", "VideoInfo", "probe_video", "VideoReader"]

#: the file suffixes ``predict --frames`` takes as a video rather than a folder (any FFmpeg container is read)
VIDEO_SUFFIXES = (".mp4", ".mkv", ".mov", ".avi", ".webm", ".m4v", ".mpg", ".mpeg", ".ts", ".mts", ".nut")


@dataclass(frozen=True)
class VideoInfo:
    """A video file's frame count and frame size (pixels)."""

    path: Path
    frames: int
    width: int
    height: int


def _error_text(e: Exception) -> str:
    return (getattr(e, "strerror", None) or str(e) or type(e).__name__).splitlines()[0]


def _open(path: Path):
    import av

    if not path.is_file():
        raise InputError("video file not found", str(path))
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError, ValueError) as e:
        raise InputError(f"not a readable video ({_error_text(e)})", str(path)) from None
    if not container.streams.video:
        container.close()
        raise InputError("no video stream in the file", str(path))
    return container


def probe_video(path: str | Path) -> VideoInfo:
    """Open ``path``, decode its first frame and count its frames; :class:`InputError` naming the file if it
    is missing, not a video, has no video stream, or its first frame cannot be decoded."""
    import av

    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        try:
            first = next(container.decode(stream), None)
            if first is None:
                raise InputError("the video has no frames", str(path))
            container.seek(0)
            count = sum(1 for packet in container.demux(stream) if packet.size)
        except av.FFmpegError as e:
            raise InputError(f"not a readable video ({_error_text(e)})", str(path)) from None
        return VideoInfo(path, count, first.width, first.height)
    finally:
        container.close()


class VideoReader:
    """Frame ``k`` of one video file as ``(H, W, 3)`` uint8 RGB, decoding forward (re-opening to go back).

    A frame that cannot be decoded, or beyond the end, is an :class:`InputError` naming the file and frame.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._container = None
        self._frames = None
        self._next = 0  # index of the frame that _frames yields next

    def _restart(self) -> None:
        self.close()
        self._container = _open(self.path)
        self._frames = self._container.decode(self._container.streams.video[0])
        self._next = 0

    def read(self, index: int) -> np.ndarray:
        import av

        if self._container is None or index < self._next:
            self._restart()
        try:
            while True:
                frame = next(self._frames, None)
                if frame is None:
                    raise InputError(f"the video ends before frame {index} ({self._next} frames decoded)", str(self.path))
                self._next += 1
                if self._next - 1 == index:
                    return np.ascontiguousarray(frame.to_ndarray(format="rgb24"))
        except av.FFmpegError as e:
            self.close()  # the decoder's state is unknown: start again if asked for more
            raise InputError(f"frame {index} cannot be decoded ({_error_text(e)})", str(self.path)) from None

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
        self._container, self._frames, self._next = None, None, 0
