"""Occlusion from a pair's own view: does a camera of a pair see a given 3D point, by its own matches?

The completion fills a reference pixel only where some other camera could see the filled point
(:func:`~mcpdepth.fusion.completion.seen_by_another_camera`). The reference's range map alone cannot say
so: it misses occluders the reference does not see, and behind a near object its pixels may hold the
object's range. Each pair's disparity map, by contrast, is the scene as its two cameras see it. A point
``X`` at distance ``rho`` from the pair's baseline line would have disparity ``R B / rho`` (the cylinder's
``d = R B / rho``, the same seen from either camera); where the camera's own map, in the direction of
``X``, holds a confident disparity clearly larger, a surface nearer than ``X`` lies on that ray: the camera
does not see ``X``.

The left camera's map is the disparity map itself; the right camera's is that map warped to the right
image (each left pixel ``u`` lands at ``u - d``; the nearest surface, the largest disparity, wins).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.cylindrical import Cylindrical
from ..rig import Camera, StereoPair

__all__ = ["PairView", "right_view_disparity"]


def right_view_disparity(disparity: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The left-view disparity ``(H, W)`` (px, 0 = none) warped to the right image: ``(disparity, confidence)``.

    Left pixel ``(v, u)`` with disparity ``d`` is right pixel ``(v, round(u - d))``; where several land on one
    right pixel the largest disparity (the nearest surface) wins, with its confidence.
    """
    disparity = np.asarray(disparity, np.float32)
    confidence = np.asarray(confidence, np.float32)
    h, w = disparity.shape
    v, u = np.nonzero(disparity > 0)
    d = disparity[v, u]
    ur = np.rint(u - d).astype(np.int64)
    ok = (ur >= 0) & (ur < w)
    v, ur, d, c = v[ok], ur[ok], d[ok], confidence[v[ok], u[ok]]
    order = np.argsort(d, kind="stable")  # ascending: the last write, the largest disparity, wins
    out_d = np.zeros((h, w), np.float32)
    out_c = np.zeros((h, w), np.float32)
    out_d[v[order], ur[order]] = d[order]
    out_c[v[order], ur[order]] = c[order]
    return out_d, out_c


@dataclass(frozen=True)
class PairView:
    """One pair's matches, to ask whether its cameras see world points (see the module docstring).

    ``disparity`` and ``confidence`` are the pair's ``(H, W)`` left-view maps on ``projection`` (px, 0 = none).
    """

    pair: StereoPair
    projection: Cylindrical
    disparity: np.ndarray
    confidence: np.ndarray

    def blocks(self, camera: Camera, points: np.ndarray, min_confidence: float = 0.5, tolerance: float = 0.1,
               min_gap: float = 1.0) -> np.ndarray:
        """``(N,)`` bool: world ``points`` ``(N, 3)`` (m) that ``camera`` (the pair's left or right) sees behind a nearer surface.

        A point is blocked when the camera's map, at the point's pixel, holds a disparity of confidence at
        least ``min_confidence`` that exceeds the point's own by more than ``tolerance`` of it and at least
        ``min_gap`` px. Points outside the pair image, or on pixels without a confident match, are not
        blocked (no evidence).
        """
        seen, expected, ok = self._look(camera, points, min_confidence)
        return ok & (seen - expected > np.maximum(tolerance * expected, min_gap))

    def sees_past(self, camera: Camera, points: np.ndarray, min_confidence: float = 0.5, tolerance: float = 0.1,
                  min_gap: float = 1.0) -> np.ndarray:
        """``(N,)`` bool: world ``points`` ``(N, 3)`` in whose direction ``camera`` confidently sees a farther surface.

        The free-space test: the camera's confident disparity there is smaller than the point's own by more
        than ``tolerance`` of it and ``min_gap`` px, so the camera looks through where the point would be,
        and nothing is there (a fill that extended a near surface past its edge).
        """
        seen, expected, ok = self._look(camera, points, min_confidence)
        return ok & (expected - seen > np.maximum(tolerance * expected, min_gap))

    def _look(self, camera: Camera, points: np.ndarray, min_confidence: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The camera's confident disparity toward each point, the point's own disparity, and where both exist."""
        if camera.name == self.pair.left.name:
            disp, conf = self.disparity, self.confidence
        elif camera.name == self.pair.right.name:
            disp, conf = self._right()
        else:
            raise ValueError(f"camera {camera.name!r} is not in pair {self.pair.name}")
        local = (np.asarray(points, np.float64) - np.asarray(camera.position, np.float64)) @ np.asarray(
            self.pair.rotation, np.float64)  # world -> pair axes, from this camera's center
        u, v, ok = self.projection.ray_to_pixel(local)
        rho = np.hypot(local[:, 1], local[:, 2])
        expected = self.projection.radius * self.pair.baseline / np.maximum(rho, 1e-9)
        h, w = disp.shape
        ui = np.clip(np.rint(u).astype(np.int64), 0, w - 1)
        vi = np.mod(np.rint(v).astype(np.int64), h)
        seen_d, seen_c = disp[vi, ui], conf[vi, ui]
        return seen_d, expected, ok & (seen_d > 0) & (seen_c >= min_confidence)

    def _right(self) -> tuple[np.ndarray, np.ndarray]:
        cached = self.__dict__.get("_right_view")
        if cached is None:
            cached = right_view_disparity(self.disparity, self.confidence)
            object.__setattr__(self, "_right_view", cached)  # computed once per pair
        return cached
