"""Ground truth of a stereo pair rendered in a rectified pair projection (cylindrical, Cassini or pinhole).

Both cameras look through the same projection in the same frame (``rotation``: projection frame to
rig; for a :class:`~mcpdepth.rig.StereoPair` that is ``pair.rotation``, x on the baseline from L to R).
A pixel's surface point is cast from L; its disparity is ``u_L - u_R``, u_R being the column where R
sees the point, which is the projection's own formula (cylindrical ``R B / rho``, Cassini
``(phi_L - phi_R) W / π``, pinhole ``f B / z``). The pixel is valid where R sees that point too (cast
R -> point: nothing in between). Sky pixels take the point at ``scene.max_range`` from L.
"""

from __future__ import annotations

import numpy as np

from ..geometry.base import Projection
from ..rig import Camera, StereoPair
from .raycast import visible_from
from .render import render_camera, render_range
from .scene import Scene, sky_mask


def view_camera(name: str, position: np.ndarray, rotation: np.ndarray) -> Camera:
    """A camera at ``position`` (rig frame, m) whose frame is ``rotation`` (camera-to-rig), for rendering."""
    return Camera(name=name, model="erp", position=np.array(position, np.float64),
                  rotation=np.array(rotation, np.float64))


def disparity_from_range(scene: Scene, origin_left: np.ndarray, origin_right: np.ndarray, rotation: np.ndarray,
                         projection: Projection, range_left: np.ndarray, exclude_sky: bool = False
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Disparity (float32 (H, W) px) and validity (bool (H, W)) of L's range map ``range_left`` (m).

    Disparity is ``u_L - u_R`` wherever L has a surface point (0 where it has none); ``valid`` is where the
    point is also visible from R (and, with ``exclude_sky``, is not the sky).
    """
    u, v = projection.pixel_grid(np.float64)
    rays, ok = projection.pixel_to_ray(u, v)
    rng = np.asarray(range_left, np.float64)
    ok = ok & (rng > 0)
    rot = np.asarray(rotation, np.float64)
    points = np.asarray(origin_left, np.float64) + rng[..., None] * (rays @ rot.T)
    u_r, _, _ = projection.ray_to_pixel((points - np.asarray(origin_right, np.float64)) @ rot)
    disp = np.where(ok, u - u_r, 0.0)
    ok &= np.isfinite(disp)
    valid = np.zeros(ok.shape, bool)
    valid[ok] = visible_from(scene.primitives, origin_right, points[ok])
    if exclude_sky:
        valid &= ~sky_mask(range_left, scene)
    return np.where(ok, disp, 0.0).astype(np.float32), valid


def pair_ground_truth(scene: Scene, pair: StereoPair, projection: Projection, exclude_sky: bool = False
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Disparity (float32 (H, W) px, positive, L column minus R column) and validity (bool (H, W)) of ``pair``
    in its pair image ``projection`` (from :func:`mcpdepth.pairs.pair_projection`); see the module docstring."""
    left = view_camera(pair.left.name, pair.left.position, pair.rotation)
    rng = render_range(scene, left, projection)
    return disparity_from_range(scene, pair.left.position, pair.right.position, pair.rotation, projection, rng,
                                exclude_sky)


def render_pair(scene: Scene, pair: StereoPair, projection: Projection, supersample: int = 1,
                exclude_sky: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Both rectified images of ``pair`` rendered in ``projection`` plus ground truth.

    Returns ``(left uint8 (H, W, 3), right uint8 (H, W, 3), disparity float32 (H, W), valid bool (H, W),
    left_range float32 (H, W))`` — the last is L's range (m) in the pair image (Deep360's depth map).
    """
    left_rgb, left_range = render_camera(scene, view_camera(pair.left.name, pair.left.position, pair.rotation),
                                         projection, supersample)
    right_rgb, _ = render_camera(scene, view_camera(pair.right.name, pair.right.position, pair.rotation),
                                 projection, supersample)
    disp, valid = disparity_from_range(scene, pair.left.position, pair.right.position, pair.rotation, projection,
                                       left_range, exclude_sky)
    return left_rgb, right_rgb, disp, valid, left_range
