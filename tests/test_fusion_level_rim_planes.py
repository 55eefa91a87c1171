"""Level rim planes: a plain ceiling matched along one crease only (a fisheye's view cuts off the rest) takes the
level plane of that crease, its zenith included, where a plane of three degrees of freedom is not fixed; a wall
matched along its top crease does not; rival heights, measurements seen through the plane, segments with a plane
or texture, and bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

import rooms
from mcpdepth.fusion.planes import nearest_edge_pixel, segment_edges, segment_interior
from mcpdepth.fusion.rim_planes import level_rim_planes, rim_planes
from mcpdepth.geometry.erp import ERP, erp_angular_distance
from mcpdepth.synth.rigs import random_rotation

GRID = ERP(128, 256)
ROTATION = random_rotation(np.random.default_rng(5))  # the camera is mounted at a random angle
UP = ROTATION.T @ np.array([0.0, -1.0, 0.0])  # the room's up (y down) in the camera frame
NONE = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
PLAIN = np.ones(GRID.shape, bool)
CEILING, FLOOR, WALL = 0, 1, 3  # rooms.BOX_ROOM's labels: the wall is x = +2.5


def _crease(labels, a, b):
    """``(H, W)`` bool: the pixels of segments ``a`` and ``b`` whose nearest edge pixel (within 3 px) lies on
    the edge between them: where a window matcher takes the crease's range."""
    flat = labels.ravel()
    p, q = segment_edges(labels).T
    on_edge = np.zeros(flat.size, bool)
    on_edge[p[(flat[p] == a) & (flat[q] == b) | (flat[p] == b) & (flat[q] == a)]] = True
    near = on_edge[nearest_edge_pixel(labels, 3)].reshape(GRID.shape)
    return near & ~segment_interior(labels, 3) & np.isin(labels, (a, b))


def _one_crease(room, labels, segment, other):
    """The room's range on ``segment``'s rim along its crease with ``other`` only (the crease's range), 0 else."""
    edge_range = room.ravel()[nearest_edge_pixel(labels, 3)].reshape(GRID.shape)
    keep = _crease(labels, segment, other) & (labels == segment)
    return np.where(keep, edge_range, 0.0).astype(np.float32)


def test_a_ceiling_matched_along_one_crease_takes_its_level_plane_to_the_zenith():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth = _one_crease(room, labels, CEILING, WALL)
    ceiling = labels == CEILING
    assert (depth > 0).sum() > 100
    # control: a plane of three degrees of freedom through one straight crease is free to turn about it
    fill, ok = rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling)
    assert not ok.any() and not fill.any()
    fill, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP)
    assert ok[ceiling].all() and not ok[~ceiling].any() and not fill[~ceiling].any()
    filled = fill > 0
    # the crease is 2.5 m from the foot of the camera's perpendicular (2.7 m away): all nearer is filled
    assert filled[ceiling & (room < 2.6)].all()
    assert filled[ceiling].mean() > 0.4
    assert np.abs(fill[filled] / room[filled] - 1).max() < 0.01
    zenith = GRID.rays()[0] @ UP > np.cos(np.radians(10))
    assert filled[zenith].all()
    # the up direction's sign does not matter
    again, _ = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, -3.0 * UP)
    np.testing.assert_allclose(again, fill, rtol=1e-5)


def test_a_wall_matched_along_its_top_crease_is_not_the_ceilings_plane():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth = _one_crease(room, labels, WALL, CEILING)
    assert (depth > 0).sum() > 100
    # the crease is level, but most of the wall lies below the camera's horizon, where the ceiling is not
    fill, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, labels == WALL, UP)
    assert not ok.any() and not fill.any()


def test_creases_at_two_heights_pick_no_plane():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    a, b = _one_crease(room, labels, CEILING, WALL), _one_crease(room, labels, CEILING, 4)  # and z = -3
    n = min((a > 0).sum(), (b > 0).sum())  # as many matches on each
    a, b = (np.where(np.cumsum((x > 0).ravel()).reshape(GRID.shape) <= n, x, 0.0) for x in (a, b))
    ceiling = labels == CEILING
    fill, ok = level_rim_planes(a + b, a + b > 0, labels, GRID, *NONE, ceiling, UP)
    assert ok[ceiling].all()
    # control passed; now one crease's matches say the ceiling is twice as high there: which is it?
    two = (a + 2.0 * b).astype(np.float32)
    fill, ok = level_rim_planes(two, two > 0, labels, GRID, *NONE, ceiling, UP)
    assert not ok.any() and not fill.any()


def test_measurements_seen_through_the_plane_refuse_it_when_they_outnumber_its_crease():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    rim = _one_crease(room, labels, CEILING, WALL)
    ceiling = labels == CEILING
    inside = ceiling & (rim <= 0) & (room < 2.0)  # around the zenith, well inside the segment
    crease = int((rim > 0).sum())
    order = np.flatnonzero(inside.ravel())
    for count, stands in ((crease // 2, True), (2 * crease, False)):
        through = np.zeros(room.size, bool)
        through[order[np.linspace(0, len(order) - 1, count).astype(int)]] = True
        through = through.reshape(GRID.shape)
        depth = np.where(through, 10.0 * room, rim).astype(np.float32)  # the pairs agree on a wrong, tiny disparity
        fill, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP)
        assert ok[ceiling].all() == stands and (fill[through] > 0).all() == stands
        # one pair's unchecked matches are not counted
        _, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP, check_interior=False)
        assert ok[ceiling].all()


def test_segments_with_a_plane_or_texture_or_too_few_matches_are_left_alone():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth = _one_crease(room, labels, CEILING, WALL)
    ceiling = labels == CEILING
    earlier = np.where(ceiling, 7.0, 0.0).astype(np.float32)
    fill, ok = level_rim_planes(depth, depth > 0, labels, GRID, earlier, ceiling, PLAIN, UP)
    np.testing.assert_array_equal(fill, earlier)
    fill, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ~ceiling, UP)  # the ceiling is textured
    assert not ok.any() and not fill.any()
    few = (depth > 0) & (np.cumsum((depth > 0).ravel()).reshape(GRID.shape) <= 40)
    fill, ok = level_rim_planes(np.where(few, depth, 0.0), few, labels, GRID, *NONE, PLAIN, UP)
    assert not ok.any() and not fill.any()


def test_level_rim_planes_rejects_bad_inputs():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth = _one_crease(room, labels, CEILING, WALL)
    with pytest.raises(ValueError, match="grid"):
        level_rim_planes(depth[:-1], depth[:-1] > 0, labels[:-1], GRID, *NONE, PLAIN, UP)
    with pytest.raises(ValueError, match="rim"):
        level_rim_planes(depth, depth > 0, labels, GRID, *NONE, PLAIN, UP, rim=0)
    for up in (np.zeros(3), np.array([0.0, np.nan, 1.0]), np.ones(2)):
        with pytest.raises(ValueError, match="up"):
            level_rim_planes(depth, depth > 0, labels, GRID, *NONE, PLAIN, up)


def test_in_the_completion_a_plain_ceiling_seen_along_one_crease_is_filled_at_its_height():
    """A box room with textured walls and floor (their planes give the scene's up) and a plain ceiling whose pairs
    agree only along its crease with one wall, while one pair's matches near the zenith are 5-30 times too far
    (a plain ceiling's wrong disparities). With the rule the zenith is filled at the ceiling's height; without it
    the local fit carries the wrong matches there, so far that the fills are dropped."""
    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    a = np.radians(30.0)  # an upright camera (the pipeline takes ceilings to lie toward the image's up), turned
    turn = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, turn)
    rng = np.random.default_rng(2)
    base = np.array([[70, 70, 70], [150, 110, 60], [60, 150, 110], [110, 60, 150], [150, 150, 60], [60, 110, 150]])
    texture = rng.integers(-20, 21, size=GRID.shape + (1,))  # textured walls and floor, each its own colour
    ceiling = labels == CEILING
    image = np.clip(base[labels] + np.where(ceiling[..., None], 0, texture), 0, 255).astype(np.uint8)
    crease = _one_crease(room, labels, CEILING, WALL) > 0
    zenith = GRID.rays()[0] @ (turn.T @ np.array([0.0, -1.0, 0.0])) > np.cos(np.radians(45))
    fused = np.where(~ceiling & (rng.random(GRID.shape) < 0.5), room, 0.0)
    fused = np.where(crease, room, fused)
    wrong = ceiling & zenith & (rng.random(GRID.shape) < 0.5)
    scatter = np.exp(rng.uniform(np.log(5.0), np.log(30.0), GRID.shape))  # 5-30x: no plane of their own
    fused = np.where(wrong, scatter * room, fused).astype(np.float32)
    second = np.where(wrong, 0.0, fused * 1.002).astype(np.float32)  # the second pair does not see the zenith
    pairs = np.stack([fused, second])
    conf = np.where(fused > 0, 0.9, 0.0).astype(np.float32)
    rules = dict(edge_band=0, rim_front=0.0, footing_bound=0.0, skyline_extrusion=0.0)
    on, _, measured = complete_prediction(fused, conf, pairs, image, GRID, PipelineConfig(**rules))
    off, _, _ = complete_prediction(fused, conf, pairs, image, GRID, PipelineConfig(plane_level_rims=False, **rules))
    assert not measured[wrong].any() and measured[crease].mean() > 0.9
    reach = erp_angular_distance(measured) <= PipelineConfig().max_gap_deg  # beyond it nothing is filled
    hole = ceiling & zenith & ~measured & reach
    assert hole.sum() > 100 and (on[hole] > 0).all()
    assert np.abs(on[hole] / room[hole] - 1).max() < 0.02
    right = (off[hole] > 0) & (np.abs(off[hole] / room[hole] - 1) < 0.02)
    assert right.mean() < 0.1  # without it: unknown (the wrong matches' fills lie beyond all measured) or off
    np.testing.assert_array_equal(on[~ceiling], off[~ceiling])  # nothing else moves


def test_a_segment_against_the_sky_gets_no_level_plane():
    """A far facade's strip seen above a nearer roof: its rim's matches carry the roof's range and fit a level
    plane as well as a ceiling's crease would; the sky above it says it is no ceiling."""
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth = _one_crease(room, labels, CEILING, WALL)
    ceiling = labels == CEILING
    sky = labels == 4  # the wall z = -3 stands in for the sky behind the strip
    fill, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP, sky=sky)
    assert not ok.any() and not fill.any()
    fill, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP, sky=np.zeros(GRID.shape, bool))
    assert ok[ceiling].all()
    with pytest.raises(ValueError, match="sky"):
        level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP, sky=sky[:-1])


def test_with_the_images_up_only_ceilings_take_a_level_rim_plane():
    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    depth = _one_crease(room, labels, CEILING, WALL)
    ceiling = labels == CEILING
    _, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP, above=UP)
    assert ok[ceiling].all()
    fill, ok = level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP, above=-UP)  # a "floor"
    assert not ok.any() and not fill.any()
    with pytest.raises(ValueError, match="above"):
        level_rim_planes(depth, depth > 0, labels, GRID, *NONE, ceiling, UP, above=np.zeros(3))
