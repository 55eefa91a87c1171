"""Depth that does not flicker: a confidence-weighted filter over a static rig's last frames.

For a rig that does not move, each pixel's range is a fixed surface until something moves through it.
:class:`TemporalFilter` averages each known pixel of the current frame with the same pixel of the last
``frames - 1`` frames, where their range agrees with the current one (within ``rel_tolerance``, 30 %),
weighted by confidence. A pixel whose history disagrees (an object came or went) keeps the current value alone, so moving
objects are not smeared; a pixel the current frame does not know stays unknown (the history might show an
object that has left). It assumes the rig is static: with a moving rig the same pixel sees other surfaces,
and the filter only averages where ranges happen to agree.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["TemporalFilter"]


class TemporalFilter:
    """``update(depth, confidence)`` -> the filtered ``(depth, confidence)``, frame after frame.

    Args:
        frames: how many frames the average spans, the current one included (1 = no filtering).
        rel_tolerance: a past range agrees with the current one within this fraction of it. 0.3: on the
            recording of ``benchmarks/sequence.py`` 1.5 % of the pixel steps change by more than 5 % and carry
            half the flicker; a tolerance of 0.05 left them alone (flicker -40 % with 5 frames), 0.3 halves it
            (docs/results.md section k). An object that moves by less than that between frames is averaged
            with where it was (it lags); one that comes or goes keeps the current range.
    """

    def __init__(self, frames: int = 5, rel_tolerance: float = 0.3):
        if frames < 1 or not rel_tolerance > 0:
            raise ValueError(f"frames must be >= 1 and rel_tolerance > 0, got {frames}, {rel_tolerance}")
        self.frames, self.rel_tolerance = int(frames), float(rel_tolerance)
        self._past: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.frames - 1)

    def update(self, depth: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Filter one frame ``(H, W)`` (range in m, 0 = unknown; confidence in [0, 1]) and remember it.

        The confidence of a filtered pixel is that of the agreeing frames together,
        ``1 - prod(1 - c_i)``: several frames that agree are more likely right than one.
        """
        depth = np.asarray(depth, np.float32)
        confidence = np.asarray(confidence, np.float32)
        if self._past and self._past[-1][0].shape != depth.shape:
            raise ValueError(f"frame size changed from {self._past[-1][0].shape} to {depth.shape}")
        known = depth > 0
        w = np.where(known, np.maximum(confidence, 1e-6), 0.0).astype(np.float64)
        total, weight, miss = w * depth, w.copy(), np.where(known, 1.0 - np.clip(confidence, 0, 1), 1.0)
        for d, c in self._past:
            agree = known & (d > 0) & (np.abs(d - depth) <= self.rel_tolerance * depth)
            wc = np.where(agree, np.maximum(c, 1e-6), 0.0)
            total += wc * d
            weight += wc
            miss *= np.where(agree, 1.0 - np.clip(c, 0, 1), 1.0)
        self._past.append((depth.copy(), confidence.copy()))
        out = np.where(known, total / np.maximum(weight, 1e-12), 0.0).astype(np.float32)
        conf = np.where(known, 1.0 - miss, 0.0).astype(np.float32)
        return out, conf
