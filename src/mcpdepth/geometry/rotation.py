"""Rotation matrices from rotation vectors and back to an angle: the one place the project computes them."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["rotation_from_vector", "rotation_angle_deg"]


def rotation_from_vector(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a rotation vector ``(3,)`` (axis times angle in radians), Rodrigues' formula.

    Equal to ``cv2.Rodrigues`` to float64 rounding (tests/test_calibration.py); the identity below 1e-15 rad.
    """
    angle = float(np.linalg.norm(rvec))
    if angle < 1e-15:
        return np.eye(3)
    k = np.asarray(rvec, float) / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """The angle (degrees, 0..180) of a rotation matrix ``(3, 3)``."""
    return math.degrees(math.acos(float(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0))))
