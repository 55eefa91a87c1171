"""Depth that does not flicker: a confidence-weighted filter over the rig's last frames, static or moving.

For a rig that does not move, each pixel's range is a fixed surface until something moves through it.
:class:`TemporalFilter` averages each known pixel of the current frame with the same pixel of the last
``frames - 1`` frames, where their range agrees with the current one (within ``rel_tolerance``, 30 %),
weighted by confidence. A pixel whose history disagrees (an object came or went) keeps the current value alone, so moving
objects are not smeared; a pixel the current frame does not know stays unknown (the history might show an
object that has left). With ``motion="static"`` it assumes the rig is static: with a moving rig the same pixel
sees other surfaces, and the filter only averages where ranges happen to agree.

With ``motion="estimate"`` (a moving rig, ``predict --frames --temporal K --temporal-motion estimate``) the rig's
motion from the previous frame is estimated from the two fused range maps (:func:`mcpdepth.egomotion.estimate_motion`,
point-to-plane ICP, from the previous frame's motion) and each past frame is forward-splatted into the current
view (:func:`mcpdepth.egomotion.warp_range`, z-buffer) before the same average. Where the motion cannot be
estimated (too few points or inliers, degenerate geometry, not converged) the history is dropped: that frame
passes through unfiltered, :attr:`TemporalFilter.last_motion` says why and :attr:`TemporalFilter.failures`
counts such frames. It assumes a rigid rig, a mostly static scene, and a motion between frames small enough for
ICP from the previous frame's motion (a few cm and degrees at 10 frames/s).
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["TemporalFilter", "MOTIONS"]

#: how the filter relates past frames to the current one: the same pixel, or the estimated rig motion
MOTIONS = ("static", "estimate")


class TemporalFilter:
    """``update(depth, confidence)`` -> the filtered ``(depth, confidence)``, frame after frame.

    Args:
        frames: how many frames the average spans, the current one included (1 = no filtering).
        rel_tolerance: a past range agrees with the current one within this fraction of it. 0.3: on the
            recording of ``benchmarks/sequence.py`` 1.5 % of the pixel steps change by more than 5 % and carry
            half the flicker; a tolerance of 0.05 left them alone (flicker -40 % with 5 frames), 0.3 halves it
            (docs/results.md section k). An object that moves by less than that between frames is averaged
            with where it was (it lags); one that comes or goes keeps the current range.
        motion: ``"static"`` (the rig does not move: pixel ``(v, u)`` of a past frame is pixel ``(v, u)`` now) or
            ``"estimate"`` (the rig moves: its motion is estimated from the range maps and the past frames are
            warped into the current view; the frames must then be ERP maps ``(H, 2H)`` of the reference camera).

    After each :meth:`update` with ``motion="estimate"``, :attr:`last_motion` is the
    :class:`~mcpdepth.egomotion.MotionEstimate` from the previous frame (None on the first frame) and
    :attr:`failures` the number of frames whose motion could not be estimated (each passed through unfiltered,
    its history dropped; the next frame is related to it). A frame with no history (the first, or one after a
    failure) is returned as it came.
    """

    def __init__(self, frames: int = 5, rel_tolerance: float = 0.3, motion: str = "static"):
        if frames < 1 or not rel_tolerance > 0:
            raise ValueError(f"frames must be >= 1 and rel_tolerance > 0, got {frames}, {rel_tolerance}")
        if motion not in MOTIONS:
            raise ValueError(f"motion must be one of {', '.join(MOTIONS)}, got {motion!r}")
        self.frames, self.rel_tolerance, self.motion = int(frames), float(rel_tolerance), motion
        self._past: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.frames - 1)
        # motion "estimate": each past frame's Cloud with its motion into the current frame's view
        self._clouds: deque = deque(maxlen=self.frames - 1)
        self._last_cloud = None  # the previous frame's Cloud (ICP's source), kept even when frames == 1
        self._velocity = None  # the previous frame's motion, ICP's start
        self.last_motion = None
        self.failures = 0

    def update(self, depth: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Filter one frame ``(H, W)`` (range in m, 0 = unknown; confidence in [0, 1]) and remember it.

        The confidence of a filtered pixel is that of the agreeing frames together,
        ``1 - prod(1 - c_i)``: several frames that agree are more likely right than one.
        """
        depth = np.asarray(depth, np.float32)
        confidence = np.asarray(confidence, np.float32)
        if self.motion == "estimate":
            return self._update_moving(depth, confidence)
        if self._past and self._past[-1][0].shape != depth.shape:
            raise ValueError(f"frame size changed from {self._past[-1][0].shape} to {depth.shape}")
        out = self._average(depth, confidence, self._past)
        self._past.append((depth.copy(), confidence.copy()))
        return out

    def _update_moving(self, depth: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`update` for a moving rig: estimate the motion, warp the history, average; a failure drops
        the history and returns the frame as it is."""
        from .egomotion import compose, estimate_motion, prepare_cloud, warp_range

        prev = self._last_cloud
        if prev is not None and prev.depth.shape != depth.shape:
            raise ValueError(f"frame size changed from {prev.depth.shape} to {depth.shape}")
        cloud = prepare_cloud(depth, confidence)
        self._last_cloud = cloud
        self.last_motion = None
        if prev is not None:
            self.last_motion = estimate_motion(prev, cloud, self._velocity)
        if prev is None or not self.last_motion.ok:
            # the first frame, or a motion not estimated: the history restarts here, the frame passes as it is
            self.failures += prev is not None
            self._velocity = None
            self._clouds.clear()
            self._remember(cloud)
            return depth.copy(), confidence.copy()
        motion = (self.last_motion.rotation, self.last_motion.translation)
        self._velocity = motion
        self._clouds = deque(((c, compose(motion, m)) for c, m in self._clouds), maxlen=self.frames - 1)
        out = self._average(depth, confidence, [warp_range(c, m) for c, m in self._clouds])
        self._remember(cloud)
        return out

    def _remember(self, cloud) -> None:
        """Keep ``cloud`` as the newest past frame (its motion into the current view: none yet)."""
        if self.frames > 1:
            self._clouds.append((cloud, (np.eye(3), np.zeros(3))))

    def _average(self, depth: np.ndarray, confidence: np.ndarray, history) -> tuple[np.ndarray, np.ndarray]:
        """The confidence-weighted average of ``depth`` with the ``(depth, confidence)`` maps of ``history``
        where they agree with it (the current frame's grid)."""
        known = depth > 0
        w = np.where(known, np.maximum(confidence, 1e-6), 0.0).astype(np.float64)
        total, weight, miss = w * depth, w.copy(), np.where(known, 1.0 - np.clip(confidence, 0, 1), 1.0)
        for d, c in history:
            agree = known & (d > 0) & (np.abs(d - depth) <= self.rel_tolerance * depth)
            wc = np.where(agree, np.maximum(c, 1e-6), 0.0)
            total += wc * d
            weight += wc
            miss *= np.where(agree, 1.0 - np.clip(c, 0, 1), 1.0)
        out = np.where(known, total / np.maximum(weight, 1e-12), 0.0).astype(np.float32)
        conf = np.where(known, 1.0 - miss, 0.0).astype(np.float32)
        return out, conf
