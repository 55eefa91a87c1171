"""Occlusion from a pair's own matches: the right view's warp, points behind a surface are blocked, points in front
of it are seen past, points on it neither, for both cameras; no evidence without a confident match."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.fusion.visibility import PairView, right_view_disparity
from mcpdepth.geometry.cylindrical import Cylindrical
from mcpdepth.rig import make_rig

ROOM = 3.0  # a spherical room of this radius (m) around the left camera


def _view(confidence: float = 1.0):
    rig = make_rig({"a": (0, 0, 0), "b": (0.5, 0, 0)})
    pair = rig.pairs()[0]
    proj = Cylindrical.for_pair(512)
    rays, valid = proj.pixel_to_ray(*np.meshgrid(np.arange(proj.width), np.arange(proj.height)))
    rho = ROOM * np.hypot(rays[..., 1], rays[..., 2])  # the room's distance from the baseline line
    disp = np.where(valid, proj.radius * pair.baseline / rho, 0.0).astype(np.float32)
    return rig, PairView(pair, proj, disp, np.full(disp.shape, confidence, np.float32))


def _room_points(view, n: int = 200) -> np.ndarray:
    """World points on the room's wall, toward the middle of the pair image (well inside it)."""
    rng = np.random.default_rng(0)
    u = rng.uniform(0.3, 0.7, n) * view.projection.width
    v = rng.uniform(0, view.projection.height, n)
    rays, _ = view.projection.pixel_to_ray(u, v)
    return (rays * ROOM) @ np.asarray(view.pair.rotation).T  # pair frame -> world (a at the origin)


def test_right_view_warp_puts_each_match_at_u_minus_d_and_the_nearest_wins():
    disp = np.zeros((2, 10), np.float32)
    disp[0, 6] = 2.0
    disp[1, 5], disp[1, 7] = 1.0, 3.0  # both land on column 4: the larger disparity (nearer) is kept
    conf = np.where(disp > 0, 0.5, 0.0).astype(np.float32)
    conf[1, 7] = 0.9
    d, c = right_view_disparity(disp, conf)
    assert d[0, 4] == 2.0 and c[0, 4] == 0.5
    assert d[1, 4] == 3.0 and c[1, 4] == pytest.approx(0.9)
    assert (d > 0).sum() == 2


@pytest.mark.parametrize("side", ["a", "b"])
def test_behind_the_wall_is_blocked_in_front_is_seen_past_on_it_neither(side):
    rig, view = _view()
    cam = rig.camera(side)
    wall = _room_points(view)
    c = np.asarray(cam.position, np.float64)
    # along the camera's own ray to each wall point: before it, on it, beyond it
    before, beyond = c + 0.6 * (wall - c), c + 1.6 * (wall - c)
    assert view.blocks(cam, beyond).mean() > 0.95
    assert not view.blocks(cam, before).any() and not view.blocks(cam, wall).any()
    assert view.sees_past(cam, before).mean() > 0.95
    assert not view.sees_past(cam, beyond).any() and view.sees_past(cam, wall).mean() < 0.05


def test_no_confident_match_is_no_evidence():
    rig, view = _view(confidence=0.2)
    cam = rig.camera("a")
    wall = _room_points(view)
    assert not view.blocks(cam, 1.6 * wall).any() and not view.sees_past(cam, 0.6 * wall).any()
    assert view.blocks(cam, 1.6 * wall, min_confidence=0.1).mean() > 0.95  # the same map, trusted


def test_a_camera_outside_the_pair_is_an_error():
    rig, view = _view()
    other = make_rig({"a": (0, 0, 0), "c": (0, 0, 1.0)}).camera("c")
    with pytest.raises(ValueError, match="not in pair"):
        view.blocks(other, np.zeros((1, 3)))
