"""Vertical rim planes: a plain wall matched along its creases with the ceiling and the floor only (where a tilted
camera's pairs find texture) takes the vertical plane of those creases, where the rim does not surround it for a
plane of three degrees of freedom; a wall matched along one vertical corner gets none (every vertical plane through
it fits); a ceiling gets none; interior measurements seen through the plane; bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

import rooms
from mcpdepth.fusion.planes import nearest_edge_pixel, segment_interior
from mcpdepth.fusion.rim_planes import rim_planes, vertical_rim_planes
from mcpdepth.geometry.erp import ERP
from mcpdepth.synth.rigs import random_rotation
from test_fusion_level_rim_planes import _crease

GRID = ERP(128, 256)
ROTATION = random_rotation(np.random.default_rng(5))  # the camera is mounted at a random angle
UP = ROTATION.T @ np.array([0.0, -1.0, 0.0])  # the room's up (y down) in the camera frame
NONE = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
CEILING, FLOOR, WALL, SIDE = 0, 1, 3, 4  # rooms.BOX_ROOM's labels: the wall is x = +2.5, the side z = -3


def _creases(room, labels, segment, others):
    """The room's range on ``segment``'s rim along its creases with ``others`` (the crease's range), 0 else."""
    edge_range = room.ravel()[nearest_edge_pixel(labels, 3)].reshape(GRID.shape)
    keep = np.any([_crease(labels, segment, o) for o in others], axis=0) & (labels == segment)
    return np.where(keep, edge_range, 0.0).astype(np.float32)


def test_a_wall_matched_along_its_ceiling_and_floor_creases_takes_its_vertical_plane():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    wall = labels == WALL
    depth = _creases(room, labels, WALL, (CEILING, FLOOR))
    assert (depth > 0).sum() > 100
    fill, ok = vertical_rim_planes(depth, depth > 0, labels, GRID, *NONE, wall, UP)
    assert ok[wall].all() and not ok[~wall].any()
    filled = wall & (fill > 0)
    assert filled.sum() > 0.9 * wall.sum()
    np.testing.assert_allclose(fill[filled], room[filled], rtol=0.01)
    # the up direction's sign and length do not matter
    again, _ = vertical_rim_planes(depth, depth > 0, labels, GRID, *NONE, wall, -2.0 * UP)
    np.testing.assert_allclose(again, fill, rtol=1e-5)
    # about a wrong up (30 degrees off, toward the wall's normal) the creases fit no vertical plane
    tilt = ROTATION.T @ np.array([np.sin(np.pi / 6), -np.cos(np.pi / 6), 0.0])
    _, tilt_ok = vertical_rim_planes(depth, depth > 0, labels, GRID, *NONE, wall, tilt)
    assert not tilt_ok.any()
    # ... but the ceiling's crease alone, 53 % of the rim, fixes one: half the rim would not do
    loose, loose_ok = vertical_rim_planes(depth, depth > 0, labels, GRID, *NONE, wall, tilt, min_inlier_fraction=0.5)
    assert loose_ok[wall].all() and np.median(loose[wall & (loose > 0)] / room[wall & (loose > 0)]) < 0.8


def test_a_wall_matched_along_one_vertical_corner_gets_no_plane():
    """Every vertical plane through a vertical line fits it: the rival test refuses them."""
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    wall = labels == WALL
    depth = _creases(room, labels, WALL, (SIDE,))
    assert (depth > 0).sum() > 60  # more than the 50 inliers a plane needs
    # 2 % noise, as matches have: exact ranges one pixel apart across the corner's raster would fix the plane
    depth = (depth * np.exp(np.random.default_rng(0).uniform(-0.02, 0.02, GRID.shape))).astype(np.float32)
    fill, ok = vertical_rim_planes(depth, depth > 0, labels, GRID, *NONE, wall, UP)
    assert not ok.any() and not fill.any()


def test_a_ceiling_matched_all_around_gets_no_vertical_plane():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    ceiling = labels == CEILING
    depth = _creases(room, labels, CEILING, (2, 3, 4, 5))
    assert (depth > 0).sum() > 200
    fill, ok = vertical_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP)
    assert not ok.any() and not fill.any()


def test_interior_measurements_behind_the_plane_refuse_it_only_where_they_outnumber_those_for_it():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    wall = labels == WALL
    rim = _creases(room, labels, WALL, (CEILING, FLOOR))
    inside = wall & segment_interior(labels, 3) & (np.random.default_rng(1).random(GRID.shape) < 0.5)
    share = 0.6  # of the interior 30 % behind the wall, the rest on it (a plain wall's far matches)
    behind_some = inside & (np.random.default_rng(2).random(GRID.shape) < share)
    assert behind_some.sum() > (rim > 0).sum()  # more than the rim's inliers: the level rim pass's rule refuses
    assert behind_some.sum() < (rim > 0).sum() + (inside & ~behind_some).sum()
    mixed = np.where(inside, np.where(behind_some, 1.3, 1.0) * room, rim).astype(np.float32)
    fill, ok = vertical_rim_planes(mixed, mixed > 0, labels, GRID, *NONE, wall, UP)
    assert ok[wall].all()
    filled = wall & (fill > 0)
    np.testing.assert_allclose(fill[filled], room[filled], rtol=0.01)
    # all of it behind (a second surface joined to the wall by colour): no plane
    behind = np.where(inside, 1.3 * room, rim).astype(np.float32)
    fill, ok = vertical_rim_planes(behind, behind > 0, labels, GRID, *NONE, wall, UP)
    assert not ok.any() and not fill.any()
    # unless they are one pair's unchecked matches
    _, ok = vertical_rim_planes(behind, behind > 0, labels, GRID, *NONE, wall, UP, check_interior=False)
    assert ok[wall].all()


def test_vertical_rim_planes_rejects_bad_inputs():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    wall = labels == WALL
    with pytest.raises(ValueError, match="up"):
        vertical_rim_planes(room, wall, labels, GRID, *NONE, wall, np.zeros(3))
    with pytest.raises(ValueError, match="grid"):
        vertical_rim_planes(room[:-1], wall[:-1], labels[:-1], GRID, *NONE, wall, UP)
