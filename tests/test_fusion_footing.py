"""Footing bounds: a plain wall standing on a measured floor is bounded at its own range, in any camera orientation
and about either sign of up; a table top nearer than the floor is not the floor; a panel floating above the floor
is bounded loosely, never below its range; floor pixels measured in a segment without a plane count; no level
plane, or nothing to bound, gives nothing; bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

import rooms
from mcpdepth.fusion.footing import footing_bounds
from mcpdepth.geometry.erp import ERP
from mcpdepth.synth.rigs import random_rotation

GRID = ERP(256, 512)
ROTATION = random_rotation(np.random.default_rng(5))  # camera-to-room: the camera is mounted at a random angle
UP = ROTATION.T @ np.array([0.0, -1.0, 0.0])  # the room's up in the camera frame (room frame: y down)
FLOOR = 1


def _room():
    return rooms.room(GRID, rooms.BOX_ROOM, ROTATION)


def _room_rays() -> np.ndarray:
    return GRID.rays()[0] @ ROTATION.T  # (H, W, 3) rays in the room frame


def _bounds(room, labels, floor_mask=None, where=None, up=UP, **kwargs):
    """The walls' bounds with the floor (``floor_mask``, default label 1) measured and its plane accepted."""
    floor = labels == FLOOR if floor_mask is None else floor_mask
    plane = np.where(floor, room, 0.0).astype(np.float32)
    where = (labels >= 2) if where is None else where
    return footing_bounds(plane, floor, plane, floor, labels, GRID, where, up, **kwargs)


def test_a_wall_on_the_floor_is_bounded_at_its_own_range():
    room, labels = _room()
    walls = labels >= 2
    out = _bounds(room, labels)
    assert out.shape == GRID.shape and out.dtype == np.float32
    bounded = walls & (out > 0)
    assert bounded.sum() > 0.95 * walls.sum()  # every wall meets the floor all the way round
    rel = out[bounded] / room[bounded] - 1
    # a bound up to the foot's half-row uncertainty (and the upright resampling's nearest pixel); tight: the floor
    # at the pixel boundary under the edge, the farthest of three one-degree bins
    assert rel.min() > -0.03 and np.median(rel) < 0.06 and np.percentile(rel, 95) < 0.12, (rel.min(), np.median(rel))
    assert not out[~walls].any()
    # up's sign is arbitrary: the same bounds, up to the other upright resampling's nearest pixels
    flipped = _bounds(room, labels, up=-UP)
    both = (flipped > 0) & (out > 0)
    assert both.sum() > 0.95 * bounded.sum() and np.median(np.abs(flipped[both] / out[both] - 1)) < 0.01


def test_an_upright_camera_gives_the_same_bounds_as_a_tilted_one():
    upright = np.eye(3)
    ranges = np.stack([rooms.plane_range(GRID, n, d, upright) for n, d in rooms.BOX_ROOM])
    ranges = np.where(ranges > 0, ranges, np.inf)
    room, labels = ranges.min(0).astype(np.float32), ranges.argmin(0).astype(np.int32)
    out = _bounds(room, labels, up=np.array([0.0, -1.0, 0.0]))
    walls = labels >= 2
    rel = out[walls & (out > 0)] / room[walls & (out > 0)] - 1
    assert (out[walls] > 0).mean() > 0.95 and rel.min() > -0.015 and np.median(rel) < 0.06


def test_a_nearer_table_top_is_not_taken_for_the_floor():
    room, labels = _room()
    rays = _room_rays()
    # a table top 0.7 m below the camera, x 0.6..1.8, z -1.2..1.2: it hides the foot of the wall x = 2.5
    t = 0.7 / np.where(rays[..., 1] > 1e-3, rays[..., 1], np.nan)
    x, z = t * rays[..., 0], t * rays[..., 2]
    top = np.isfinite(t) & (x > 0.6) & (x < 1.8) & (np.abs(z) < 1.2) & (t < room)
    room = np.where(top, t, room).astype(np.float32)
    labels = np.where(top, 6, labels).astype(np.int32)
    level = (labels == FLOOR) | top
    plane = np.where(level, room, 0.0).astype(np.float32)
    walls = labels.copy()
    walls[~np.isin(labels, [2, 3, 4, 5])] = -1
    out = footing_bounds(plane, level, plane, level, labels, GRID, walls >= 0, UP)
    wall = labels == 3  # x = 2.5, behind the table
    behind = wall & (np.abs(room * rays[..., 2]) < 0.8)  # the azimuths where the table hides its foot
    assert behind.sum() > 1000 and not out[behind].any()  # the table's far edge (x = 1.8) would cut it to 0.72x
    assert (out[wall] > 0).sum() > 100  # elsewhere it stands on the floor
    ratio = out[wall & (out > 0)] / room[wall & (out > 0)]
    assert ratio.min() > 0.98 and np.median(ratio) < 1.06


def test_a_panel_floating_above_the_floor_is_bounded_above_its_range():
    room, labels = _room()
    rays = _room_rays()
    # a vertical panel z = 1 facing the camera, x -1..1, from 0.2 m above the floor to the ceiling
    t = 1.0 / np.where(rays[..., 2] > 1e-3, rays[..., 2], np.nan)
    x, y = t * rays[..., 0], t * rays[..., 1]
    panel = np.isfinite(t) & (np.abs(x) < 1.0) & (y < 1.3) & (t < room)
    room = np.where(panel, t, room).astype(np.float32)
    labels = np.where(panel, 6, labels).astype(np.int32)
    out = _bounds(room, labels, where=panel)
    on = panel & (out > 0)
    assert on.sum() > 0.5 * panel.sum()
    ratio = out[on] / room[on]
    # the floor seen under its lower edge lies behind it: a loose bound, never a cut
    assert ratio.min() > 0.98 and np.median(ratio) > 1.1, (ratio.min(), np.median(ratio))


def test_a_measured_pixel_beyond_the_bound_ends_it_up_the_column():
    room, labels = _room()
    rays = _room_rays()
    # a low box face x = 1.5, z -1..1, up to 1 m above the floor, in one segment with the wall x = 2.5 above it
    t = 1.5 / np.where(rays[..., 0] > 1e-3, rays[..., 0], np.nan)
    y, z = t * rays[..., 1], t * rays[..., 2]
    box = np.isfinite(t) & (np.abs(z) < 1.0) & (y > 0.5) & (t < room)
    room = np.where(box, t, room).astype(np.float32)
    wall = (labels == 3) & ~box
    labels = np.where(box, 3, labels).astype(np.int32)
    floor = labels == FLOOR
    above = wall & (np.abs(room * rays[..., 2]) < 1.5)  # the wall's part right above the box
    plane = np.where(floor, room, 0.0).astype(np.float32)
    measured = floor | (above & (np.arange(GRID.height) % 3 == 0)[:, None])  # the wall's matches, every third row
    depth = np.where(measured, room, 0.0).astype(np.float32)
    out = footing_bounds(depth, measured, plane, floor, labels, GRID, labels == 3, UP)
    on = box & (out > 0)
    assert on.sum() > 0.8 * box.sum()
    ratio = out[on] / room[on]
    assert ratio.min() > 0.98 and np.median(ratio) < 1.06  # the box stands on the floor
    # the wall behind is 1.67x beyond the box's footing: its first match ends the bound, two rows at most stay
    cut = above & (out > 0) & (out < room)
    assert cut.sum() < 0.1 * above.sum(), (cut.sum(), above.sum())
    no_stop = footing_bounds(depth, measured, plane, floor, labels, GRID, labels == 3, UP, violation=100.0)
    assert (above & (no_stop > 0) & (no_stop < room)).sum() > 0.5 * above.sum()


def test_measured_floor_pixels_without_a_plane_count():
    room, labels = _room()
    floor = labels == FLOOR
    half = floor & (_room_rays()[..., 0] > 0)  # the floor's x > 0 half has a plane, the rest only matches
    plane = np.where(half, room, 0.0).astype(np.float32)
    depth = np.where(floor, room, 0.0).astype(np.float32)
    split = np.where(floor & ~half, 6, labels).astype(np.int32)
    walls = split >= 2
    walls &= split != 6
    out = footing_bounds(depth, floor, plane, half, split, GRID, walls, UP)
    wall = split == 2  # x = -2: it stands on the half without a plane
    assert (out[wall] > 0).mean() > 0.9
    rel = out[wall & (out > 0)] / room[wall & (out > 0)] - 1
    assert rel.min() > -0.02 and np.median(rel) < 0.06
    # without its matches that wall has no floor to stand on
    assert not footing_bounds(plane, half, plane, half, split, GRID, walls, UP)[wall].any()


def test_a_fill_on_the_floor_is_not_bounded_as_if_upright():
    """A plain patch of floor in front of a wall, its own segment, its lower edge on the measured floor: bounded as an
    upright surface it would be cut to its edge's distance; its fill at the floor's height marks it as floor."""
    room, labels = _room()
    rays = _room_rays()
    t = room
    x, z = t * rays[..., 0], t * rays[..., 2]
    patch = (labels == FLOOR) & (x > 1.2) & (x < 2.2) & (np.abs(z) < 1.0)  # a rug on the floor before wall x = 2.5
    labels = np.where(patch, 6, labels).astype(np.int32)
    floor = labels == FLOOR
    plane = np.where(floor, room, 0.0).astype(np.float32)
    as_upright = footing_bounds(plane, floor, plane, floor, labels, GRID, patch, UP)
    assert (patch & (as_upright > 0) & (as_upright < 0.9 * room)).sum() > 0.3 * patch.sum()
    right = footing_bounds(plane, floor, plane, floor, labels, GRID, patch, UP, fill=room)
    assert not right[patch].any()
    far = footing_bounds(plane, floor, plane, floor, labels, GRID, patch, UP, fill=1.6 * room)  # a fill off the floor
    np.testing.assert_array_equal(far, as_upright)


def test_no_level_plane_or_nothing_to_bound_gives_nothing():
    room, labels = _room()
    walls = labels >= 2
    plane = np.where(walls, room, 0.0).astype(np.float32)  # only vertical planes
    assert not footing_bounds(plane, walls, plane, walls, labels, GRID, walls, UP).any()
    assert not _bounds(room, labels, where=np.zeros(GRID.shape, bool)).any()


def test_bad_inputs_raise():
    room, labels = _room()
    floor = labels == FLOOR
    plane = np.where(floor, room, 0.0).astype(np.float32)
    with pytest.raises(ValueError, match="where"):
        footing_bounds(plane, floor, plane, floor, labels, GRID, floor[:-1], UP)
    with pytest.raises(ValueError, match="grid"):
        footing_bounds(plane[:-1], floor[:-1], plane[:-1], floor[:-1], labels[:-1], GRID, floor[:-1], UP)
    with pytest.raises(ValueError, match="up"):
        footing_bounds(plane, floor, plane, floor, labels, GRID, floor, np.zeros(3))
    for bad in (dict(level_deg=0), dict(floor_share=1.0), dict(reach=0), dict(bin_deg=0), dict(spread_bins=-1),
                dict(violation=0.9), dict(fill_floor_tolerance=-0.1)):
        with pytest.raises(ValueError, match="need"):
            footing_bounds(plane, floor, plane, floor, labels, GRID, floor, UP, **bad)
