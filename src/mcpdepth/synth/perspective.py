"""Rectified perspective (pinhole) stereo pairs cut from a 360° pair, for training on perspective images only.

Both pinhole cameras share one frame: x on the baseline from L to R (the pair frame's x), looking along
the pair frame's z turned by ``theta`` about the baseline (theta = 0: the middle of the pair's panorama;
any theta keeps the images rectified). Disparity is the pinhole one, ``fx B / z`` px.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry.perspective import Perspective
from ..rig import StereoPair
from .ground_truth import disparity_from_range, view_camera
from .render import render_camera
from .scene import Scene


def view_rotation(pair: StereoPair, theta: float = 0.0) -> np.ndarray:
    """Camera-to-rig rotation of the pinhole views: the pair frame turned by ``theta`` (rad) about its x axis."""
    c, s = math.cos(theta), math.sin(theta)
    return pair.rotation @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def render_perspective_pair(scene: Scene, pair: StereoPair, projection: Perspective, theta: float = 0.0,
                            supersample: int = 1, exclude_sky: bool = False
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Render a rectified pinhole pair of ``pair``'s cameras.

    Returns ``(left uint8 (H, W, 3), right uint8 (H, W, 3), disparity float32 (H, W) px, valid bool (H, W))``;
    a point at column u in the left image is at u - disparity in the right one.
    """
    rot = view_rotation(pair, theta)
    left, left_range = render_camera(scene, view_camera(pair.left.name, pair.left.position, rot), projection,
                                     supersample)
    right, _ = render_camera(scene, view_camera(pair.right.name, pair.right.position, rot), projection, supersample)
    disp, valid = disparity_from_range(scene, pair.left.position, pair.right.position, rot, projection, left_range,
                                       exclude_sky)
    return left, right, disp, valid
