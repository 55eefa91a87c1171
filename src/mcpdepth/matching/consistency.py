"""Photometric plausibility of a range map: does the surface it claims look the same from another camera?

A pair that does not contain the reference camera sees the scene from elsewhere: behind a near object
(seen by the reference) it sees the wall, and its splat puts that wall where the reference sees the
object. Geometry alone cannot tell (the pairs that would see the object may have failed on it), but
the images can: move each reference pixel's claimed 3D point into another camera and compare the colour
there with the reference's own. On the true surface they agree (the scenes are matte); a disoccluded
background candidate lands on a different surface and does not.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..cameras import camera_projection
from ..geometry.base import Projection, cached_rays
from ..rig import Camera
from .sgbm import ncc_weight, to_gray, window_ncc

__all__ = ["correlation_term", "reprojection_residual"]


def reprojection_residual(depth: np.ndarray, grid: Projection, reference_gray: np.ndarray, reference: Camera,
                          camera: Camera, camera_gray: np.ndarray, window: int = 5,
                          rotation_to_grid: np.ndarray | None = None) -> np.ndarray:
    """Mean absolute gray difference (gray levels) between the reference and ``camera`` at ``depth``'s points.

    ``camera``'s samples are first mapped to the reference's gray mean and standard deviation over the
    compared pixels, so a global exposure or gain difference between the cameras does not count.

    Args:
        depth: ``(H, W)`` range (m, 0 = none) in ``grid`` (reference camera's frame turned by ``rotation_to_grid``).
        reference_gray: ``(H, W)`` float32 gray image of the reference in ``grid`` (0..255).
        camera, camera_gray: the other camera and its own image as float32 gray ``(h, w)``.
        window: odd box (grid pixels) the absolute differences are averaged over, ignoring pixels
            without a comparison (so a lone pixel is judged on itself and its like neighbours).

    Returns:
        ``(H, W)`` float32 residual, NaN where there is no depth or ``camera`` does not see the point.
    """
    rays, valid = cached_rays(grid)  # the same grid for every pair and camera of a prediction
    pts = rays * np.where(valid & (depth > 0), depth, np.nan)[..., None]
    rg = np.eye(3) if rotation_to_grid is None else np.asarray(rotation_to_grid, np.float64)
    # grid frame -> reference camera -> rig -> this camera
    rot = np.asarray(camera.rotation, np.float64).T @ np.asarray(reference.rotation, np.float64) @ rg.T
    t = np.asarray(camera.rotation, np.float64).T @ (np.asarray(reference.position, np.float64)
                                                     - np.asarray(camera.position, np.float64))
    x = pts @ rot.T + t
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        dirs = x / norm
    ok = np.isfinite(dirs).all(-1) & (norm[..., 0] > 0)
    dirs = np.where(ok[..., None], dirs, np.array([0.0, 0.0, 1.0]))
    proj = camera_projection(camera, camera_gray.shape[0], camera_gray.shape[1])
    u, v, seen = proj.ray_to_pixel(dirs)
    border = cv2.BORDER_WRAP if proj.periodic_axis == "u" else cv2.BORDER_REPLICATE
    sample = cv2.remap(np.ascontiguousarray(camera_gray, np.float32), u.astype(np.float32), v.astype(np.float32),
                       cv2.INTER_LINEAR, borderMode=border)
    ok &= seen
    if ok.sum() > 1:
        # cameras of a real rig differ in exposure and gain: match the sample's gray mean and spread to the
        # reference's over the compared pixels (one affine map per image) before comparing
        mu_s, mu_r = float(sample[ok].mean()), float(reference_gray[ok].mean())
        sd_s, sd_r = float(sample[ok].std()), float(reference_gray[ok].std())
        sample = (sample - mu_s) * (sd_r / sd_s if sd_s > 1e-3 else 1.0) + mu_r
    diff = np.where(ok, np.abs(sample - reference_gray), 0.0).astype(np.float32)
    k = (window, window)
    total = cv2.boxFilter(diff, cv2.CV_32F, k, normalize=False, borderType=cv2.BORDER_REFLECT)
    count = cv2.boxFilter(ok.astype(np.float32), cv2.CV_32F, k, normalize=False, borderType=cv2.BORDER_REFLECT)
    return np.where(ok, total / np.maximum(count, 1.0), np.nan).astype(np.float32)


def correlation_term(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, floor: float, window: int = 7,
                     blur: float = 0.8) -> np.ndarray:
    """``(H, W)`` float32 in [0, 1]: :func:`~mcpdepth.matching.sgbm.ncc_weight` of each match's correlation z (0 = none).

    ``left``/``right`` are a rectified pair's images (``(H, W, 3)`` or ``(H, W)``, uint8 or float in [0, 1]),
    ``disparity`` px along the rows (``L(u) ~ R(u - d)``, 0 = no match); z is the zero-mean normalized
    cross-correlation of the matched ``window`` boxes after a ``blur`` px Gaussian
    (:func:`~mcpdepth.matching.sgbm.window_ncc`). Two cameras' sensor noise does not correlate, so a match on a
    plain wall that only the noise "textures" scores about 0, and a match on shared texture about 1, whatever
    the matcher.
    """
    gl, gr = (to_gray(x).astype(np.float32) for x in (left, right))
    if blur > 0:
        gl, gr = (cv2.GaussianBlur(g, (0, 0), blur) for g in (gl, gr))
    d = np.asarray(disparity, np.float32)
    return ncc_weight(window_ncc(gl, gr, np.where(d > 0, d, np.nan).astype(np.float32), window), floor)
