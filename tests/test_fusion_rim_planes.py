"""Rim planes: a plain wall or ceiling whose interior matches are noise takes the plane of its creases, the
ceiling's zenith included; an occluder's range on part of the rim does not move it; support along one edge only,
segments with a plane or texture, too few matches and bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

import rooms
from mcpdepth.fusion.planes import nearest_edge_pixel, segment_edges, segment_interior, segment_planes
from mcpdepth.fusion.rim_planes import rim_planes
from mcpdepth.geometry.erp import ERP
from mcpdepth.synth.rigs import random_rotation

GRID = ERP(128, 256)
ROTATION = random_rotation(np.random.default_rng(3))  # the camera is mounted at a random angle
NONE = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
PLAIN = np.ones(GRID.shape, bool)


def _matched(room, labels, interior_share=0.15, seed=0):
    """What one pair's window matcher gives a painted room: within 3 px of every edge the edge's range (the
    crease has texture), inside a sparse scatter of ranges 0.5-2x off."""
    rng = np.random.default_rng(seed)
    rim = ~segment_interior(labels, 3)
    edge_range = room.ravel()[nearest_edge_pixel(labels, 3)].reshape(GRID.shape)
    noise = np.exp(rng.uniform(np.log(0.5), np.log(2.0), GRID.shape))
    inside = ~rim & (rng.random(GRID.shape) < interior_share)
    depth = np.where(rim, edge_range, np.where(inside, room * noise, 0.0)).astype(np.float32)
    return depth, depth > 0


def test_a_painted_room_takes_its_creases_planes_and_the_ceiling_its_zenith():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth, measured = _matched(room, labels)
    # control: the interior's noise fits no plane, so the earlier passes leave the room to the local fits
    _, free_ok = segment_planes(depth, measured, labels, GRID)
    assert not free_ok.any()
    fill, ok = rim_planes(depth, measured, labels, GRID, *NONE, PLAIN, check_interior=False)
    assert ok.all()
    assert (fill > 0).mean() > 0.97
    filled = fill > 0
    rel = np.abs(fill[filled] / room[filled] - 1)
    assert np.median(rel) < 1e-3 and np.percentile(rel, 99) < 0.01, (np.median(rel), np.percentile(rel, 99))
    # the ceiling 1.2 m up is filled at its zenith too, nearer than any of its creases (2 m or farther away)
    zenith = GRID.rays()[0] @ (ROTATION.T @ np.array([0.0, -1.0, 0.0])) > np.cos(np.radians(10))
    assert (labels[zenith] == 0).all() and (fill[zenith] > 0).all()
    assert np.abs(fill[zenith] / room[zenith] - 1).max() < 0.01


def test_an_occluders_range_on_part_of_the_rim_does_not_move_the_plane():
    planes = rooms.BOX_ROOM + [([0, 0, -1], 1.5)]  # a panel 1.5 m away in front of the 3 m wall (label 4)
    room, labels = rooms.room(GRID, planes, ROTATION)
    rays = GRID.rays()[0] @ ROTATION.T  # in the room frame
    panel = (labels == 6) & (np.abs(rays[..., 0] / rays[..., 2]) < 0.25) & (np.abs(rays[..., 1] / rays[..., 2]) < 0.2)
    labels = np.where(labels == 6, np.where(panel, 6, 4), labels).astype(np.int32)
    room = np.where(labels == 4, rooms.plane_range(GRID, [0, 0, -1], 3.0, ROTATION), room).astype(np.float32)
    depth, measured = _matched(room, labels)
    wall = labels == 4
    # the wall's rim around the panel carries the panel's range, as a window matcher fattens the occluder
    near_panel = wall & ~segment_interior(np.where(panel, 1, 0), 3)
    depth = np.where(near_panel, rooms.plane_range(GRID, [0, 0, -1], 1.5, ROTATION), depth).astype(np.float32)
    assert near_panel.sum() > 0.2 * (wall & measured & ~segment_interior(labels, 3)).sum()
    fill, ok = rim_planes(depth, measured, labels, GRID, *NONE, PLAIN, check_interior=False)
    assert ok[wall].all()
    on_wall = wall & (fill > 0)
    assert on_wall.sum() > 0.95 * wall.sum()
    assert np.abs(fill[on_wall] / room[on_wall] - 1).max() < 0.01


def test_cross_checked_interior_measurements_that_contradict_the_rim_refuse_its_plane():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth, measured = _matched(room, labels, interior_share=0.0)
    inside = segment_interior(labels, 3) & (np.random.default_rng(1).random(GRID.shape) < 0.1)
    wall = labels == 4
    # measurements inside the wall agree with its rim: the plane stands
    agreeing = np.where(inside, room, depth).astype(np.float32)
    _, ok = rim_planes(agreeing, agreeing > 0, labels, GRID, *NONE, wall)
    assert ok[wall].all()
    # 30 % farther than the rim says (a second surface behind, joined to it by colour): no plane
    behind = np.where(inside, 1.3 * room, depth).astype(np.float32)
    fill, ok = rim_planes(behind, behind > 0, labels, GRID, *NONE, wall)
    assert not ok.any() and not fill.any()
    # unless they are one pair's unchecked matches (on a plain interior, noise)
    _, ok = rim_planes(behind, behind > 0, labels, GRID, *NONE, wall, check_interior=False)
    assert ok[wall].all()


def test_support_along_one_edge_only_gives_no_plane():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth, measured = _matched(room, labels, interior_share=0.0)
    floor = labels == 1
    # the floor's rim matched only where it meets the wall at x = +2.5 (label 3): pixels whose nearest edge
    # pixel lies on that edge, on either side of it
    flat = labels.ravel()
    p, q = segment_edges(labels).T
    on_edge = np.zeros(flat.size, bool)
    on_edge[p[(flat[p] == 1) & (flat[q] == 3) | (flat[p] == 3) & (flat[q] == 1)]] = True
    by_wall = floor & on_edge[nearest_edge_pixel(labels, 3)].reshape(GRID.shape)
    one_edge = np.where(floor & ~by_wall, 0.0, depth).astype(np.float32)
    assert (by_wall & (one_edge > 0)).sum() > 150  # enough matches: the hull refuses the plane, not their count
    fill, ok = rim_planes(one_edge, one_edge > 0, labels, GRID, *NONE, floor)
    assert not ok.any() and not fill.any()
    # control: the whole rim fixes it
    fill, ok = rim_planes(depth, measured, labels, GRID, *NONE, floor)
    assert ok[floor].all() and (fill[floor] > 0).mean() > 0.95


def test_segments_with_a_plane_or_texture_or_too_few_matches_are_left_alone():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth, measured = _matched(room, labels)
    wall = labels == 4
    earlier = np.where(wall, 7.0, 0.0).astype(np.float32)
    fill, ok = rim_planes(depth, measured, labels, GRID, earlier, wall, PLAIN, check_interior=False)
    np.testing.assert_array_equal(fill[wall], earlier[wall])
    assert ok.all() and (fill[~wall] > 0).mean() > 0.95  # the others still take theirs
    fill, ok = rim_planes(depth, measured, labels, GRID, *NONE, ~wall)  # the wall is textured
    assert not ok[wall].any() and not fill[wall].any()
    few = measured & (np.cumsum(measured.ravel()).reshape(GRID.shape) <= 40)
    fill, ok = rim_planes(np.where(few, depth, 0.0), few, labels, GRID, *NONE, PLAIN)
    assert not ok.any() and not fill.any()


def test_rim_planes_rejects_bad_inputs():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth, measured = _matched(room, labels)
    with pytest.raises(ValueError, match="grid"):
        rim_planes(depth[:-1], measured[:-1], labels[:-1], GRID, *NONE, PLAIN)
    with pytest.raises(ValueError, match="rim"):
        rim_planes(depth, measured, labels, GRID, *NONE, PLAIN, rim=0)
