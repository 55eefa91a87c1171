"""Analytic ground truth for the fusion tests: a closed box room with spheres, ranges in closed form.

Helpers used by the other ``test_fusion_*`` files (imported from this module), and tests of the helpers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mcpdepth.geometry.stereo import range_to_cylindrical_disparity
from mcpdepth.pairs import pair_projection
from mcpdepth.rig import make_rig

SQUARE = {"cam0": (0.0, 0.0, 0.0), "cam1": (1.0, 0.0, 0.0), "cam2": (0.0, 0.0, -1.0), "cam3": (1.0, 0.0, -1.0)}


@dataclass(frozen=True)
class Room:
    """Axis-aligned box ``lo..hi`` (rig frame, m) seen from inside, plus spheres ``(center, radius)``."""

    lo: tuple = (-3.0, -1.5, -4.0)
    hi: tuple = (4.0, 1.2, 3.0)
    spheres: tuple = field(default_factory=tuple)

    def range(self, origin, rays: np.ndarray) -> np.ndarray:
        """Range (m) along unit ``rays`` (..., 3) from ``origin`` (3,) to the nearest surface."""
        o = np.asarray(origin, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hi = (np.asarray(self.hi) - o) / rays
            t_lo = (np.asarray(self.lo) - o) / rays
        t_axis = np.where(rays > 0, t_hi, np.where(rays < 0, t_lo, np.inf))
        t = t_axis.min(-1)
        for c, rad in self.spheres:
            oc = np.asarray(c, float) - o
            bb = rays @ oc
            disc = bb * bb - (oc @ oc - rad * rad)
            root = np.sqrt(np.where(disc > 0, disc, 0.0))
            hit = np.where(bb - root > 1e-9, bb - root, np.where(bb + root > 1e-9, bb + root, np.inf))
            t = np.minimum(t, np.where(disc > 0, hit, np.inf))
        return t


def square_rig(reference: str = "cam0"):
    return make_rig(SQUARE, reference=reference)


def reference_range(room: Room, camera, grid) -> np.ndarray:
    """True range ``(H, W)`` of the grid's pixels from ``camera`` (grid in the camera's frame)."""
    rays, _ = grid.rays()
    return room.range(camera.position, rays @ np.asarray(camera.rotation).T)


def pair_gt(room: Room, pair, height: int):
    """Cylindrical projection, true disparity ``(H, W)`` and true left range of ``pair`` (height rows)."""
    proj = pair_projection(height, "cylindrical")
    rays, _ = proj.rays()
    rng = room.range(pair.left.position, rays @ np.asarray(pair.rotation).T)
    return proj, range_to_cylindrical_disparity(rng, proj, pair.baseline), rng


def test_room_range_closed_form():
    room = Room(lo=(-1, -1, -1), hi=(2, 1, 3), spheres=(((0.0, 0.0, 2.0), 0.5),))
    rays = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]], float)
    np.testing.assert_allclose(room.range((0, 0, 0), rays), [2, 1, 1, 1.5, 1])
    diag = np.array([1, 0, 1]) / np.sqrt(2)
    np.testing.assert_allclose(room.range((0, 0, 0), diag), 2 * np.sqrt(2))  # corner x=2, z=2 (sphere missed)


def test_pair_gt_disparity_matches_geometry():
    rig = square_rig()
    room = Room()
    pair = rig.pairs()[0]
    proj, disp, rng = pair_gt(room, pair, 64)
    assert disp.shape == (64, 32) and (disp > 0).all()
    rays, _ = proj.rays()
    pts = pair.left.position + (rays * rng[..., None]) @ pair.rotation.T
    # the same points seen from the right camera: rows agree, columns shift by the disparity
    d_r = (pts - pair.right.position) @ pair.rotation
    u_r, v_r, _ = proj.ray_to_pixel(d_r / np.linalg.norm(d_r, axis=-1, keepdims=True))
    u, v = proj.pixel_grid()
    np.testing.assert_allclose(v_r, v, atol=1e-9)
    np.testing.assert_allclose(u - u_r, disp, atol=1e-6)
