"""Vertical extrusions: a plain wall or a box corner measured only along its top is carried down its columns, in
any camera orientation and about either sign of up; level surfaces, segments whose columns disagree, azimuths
far from any match, textured segments and pixels outside ``where`` get nothing; matches beside a side edge are
not data; bad inputs, and the pipeline's bounds on the extrusion."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import rooms
from mcpdepth.fusion.extrusion import vertical_extrusions
from mcpdepth.geometry.erp import ERP
from mcpdepth.synth.rigs import random_rotation

GRID = ERP(128, 256)
ROTATION = random_rotation(np.random.default_rng(11))  # camera-to-room: the camera is mounted at a random angle
UP = ROTATION.T @ np.array([0.0, -1.0, 0.0])  # the room's up in the camera frame (room frame: y down)


def _elevation_deg() -> np.ndarray:
    return np.degrees(np.arcsin(np.clip(GRID.rays()[0] @ UP, -1, 1)))


def _azimuth_deg(normal_room) -> np.ndarray:
    """Each pixel's azimuth about up (degrees), 0 along the room-frame horizontal direction ``normal_room``."""
    rays = GRID.rays()[0]
    forward = ROTATION.T @ np.asarray(normal_room, float)
    right = np.cross(UP, forward)
    return np.degrees(np.arctan2(rays @ right, rays @ forward))


def _box_room():
    """The box room seen by the tilted camera: ``(range, labels)``, labels 0 ceiling, 1 floor, 2-5 walls."""
    return rooms.room(GRID, rooms.BOX_ROOM, ROTATION)


def _top_band(segment: np.ndarray, labels: np.ndarray, px: int = 4) -> np.ndarray:
    """The segment's pixels within ``px`` of the ceiling (label 0): a wall's matches along its top crease."""
    ceiling = cv2.dilate((labels == 0).astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0
    return segment & ceiling


def test_a_wall_measured_only_along_its_top_is_filled_down_to_the_floor():
    room, labels = _box_room()
    wall = labels == 4
    data = _top_band(wall, labels)
    depth = np.where(data, room, 0.0).astype(np.float32)
    where = wall & ~data
    out = vertical_extrusions(depth, data, labels, GRID, where, wall, UP, margin=0)
    assert out.shape == GRID.shape and out.dtype == np.float32
    filled = where & (out > 0)
    assert filled.sum() > 0.9 * where.sum()
    rel = np.abs(out[filled] / room[filled] - 1)
    # exact up to the azimuth bins' size: each bin holds its data's median distance at its centre
    assert np.median(rel) < 0.005 and rel.max() < 0.03, (np.median(rel), rel.max())
    assert not out[~where].any()
    # down the whole column, to more than 20 degrees below the lowest match
    el = _elevation_deg()
    assert (filled & (el < el[data].min() - 20)).sum() > 0.2 * filled.sum()
    # up's sign is arbitrary
    np.testing.assert_allclose(vertical_extrusions(depth, data, labels, GRID, where, wall, -UP, margin=0), out,
                               rtol=1e-6)


def test_two_faces_of_a_corner_in_one_segment_each_keep_their_own_distance():
    room, labels = _box_room()
    corner = (labels == 3) | (labels == 5)  # the walls x = 2.5 and z = 2 meet in a vertical edge
    segment = np.where(corner, 9, labels).astype(np.int32)
    data = _top_band(corner, labels)
    depth = np.where(data, room, 0.0).astype(np.float32)
    where = corner & ~data
    out = vertical_extrusions(depth, data, segment, GRID, where, corner, UP, margin=0)
    for face in (3, 5):
        on = where & (labels == face) & (out > 0)
        assert on.sum() > 0.8 * (where & (labels == face)).sum()
        rel = np.abs(out[on] / room[on] - 1)
        assert np.median(rel) < 0.005 and np.percentile(rel, 95) < 0.03, (face, np.median(rel))


def test_level_surfaces_and_inconsistent_columns_are_not_extruded():
    room, labels = _box_room()
    everything = np.ones(GRID.shape, bool)
    # a floor measured along its edges: it lies below the horizon only
    floor = labels == 1
    rng = np.random.default_rng(3)
    data = floor & (rng.random(GRID.shape) < 0.2)
    depth = np.where(data, room, 0.0).astype(np.float32)
    assert not vertical_extrusions(depth, data, labels, GRID, floor & ~data, everything, UP, margin=0).any()
    # a wall whose matches in each column scatter by 0.5-2x: the columns do not hold one distance
    wall = labels == 4
    data = wall & (rng.random(GRID.shape) < 0.3)
    noisy = room * np.exp(rng.uniform(-0.7, 0.7, GRID.shape))
    depth = np.where(data, noisy, 0.0).astype(np.float32)
    assert not vertical_extrusions(depth, data, labels, GRID, wall & ~data, everything, UP, margin=0).any()
    # control: the same matches at their true range are extruded
    depth = np.where(data, room, 0.0).astype(np.float32)
    assert vertical_extrusions(depth, data, labels, GRID, wall & ~data, everything, UP, margin=0).any()


def test_azimuths_far_from_any_match_textured_segments_and_sparse_segments_get_nothing():
    room, labels = _box_room()
    wall = labels == 4
    el = _elevation_deg()
    # matches along the top, in two columns 40 degrees apart about up
    az = _azimuth_deg([0.0, 0.0, -1.0])  # 0 toward the wall's foot
    data = _top_band(wall, labels) & ((np.abs(az + 20) < 3) | (np.abs(az - 20) < 3))
    depth = np.where(data, room, 0.0).astype(np.float32)
    kw = dict(margin=0, min_data=10)
    out = vertical_extrusions(depth, data, labels, GRID, wall & ~data, wall, UP, **kw)
    between = wall & (np.abs(az) < 10) & (el < el[data].min())
    assert between.any() and not out[between].any()
    near = wall & ~data & (np.abs(az - 20) < 1.5)
    assert (out[near] > 0).mean() > 0.9
    # with a gap limit of 45 degrees the vertical plane through both columns fills between them: exact on a wall
    wide = vertical_extrusions(depth, data, labels, GRID, wall & ~data, wall, UP, max_gap_deg=45, **kw)
    on = between & (wide > 0)
    assert on.sum() > 0.9 * between.sum() and np.abs(wide[on] / room[on] - 1).max() < 0.03
    # a textured segment (not plain) and a segment with fewer than min_data matches are left alone
    top = _top_band(wall, labels)
    depth = np.where(top, room, 0.0).astype(np.float32)
    assert not vertical_extrusions(depth, top, labels, GRID, wall & ~top, ~wall, UP, margin=0).any()
    assert not vertical_extrusions(depth, top, labels, GRID, wall & ~top, wall, UP, margin=0,
                                   min_data=int(top.sum()) + 1).any()


def test_lateral_rim_matches_are_not_data():
    room, labels = _box_room()
    wall = labels == 4
    data = _top_band(wall, labels)
    # the wall's matches within 5 degrees of its side edges carry a nearer neighbour's range (a window matcher's
    # foreground fattening)
    az = _azimuth_deg([0.0, 0.0, -1.0])
    side = data & ((az < az[wall].min() + 5) | (az > az[wall].max() - 5))
    depth = np.where(data, np.where(side, 0.6 * room, room), 0.0).astype(np.float32)
    plain = wall
    with_rim = vertical_extrusions(depth, data, labels, GRID, wall & ~data, plain, UP, margin=0)
    without = vertical_extrusions(depth, data, labels, GRID, wall & ~data, plain, UP, margin=0, lateral_rim_deg=10.0)
    columns = wall & ~data & ((az < az[wall].min() + 4) | (az > az[wall].max() - 4))  # below the side matches
    assert side.any() and np.median(np.abs(with_rim[columns] / room[columns] - 1)) > 0.3
    # without them those columns are left to the other fills, and the rest of the wall is as before
    assert (np.abs(without[columns & (without > 0)] / room[columns & (without > 0)] - 1) < 0.05).all()
    rest = wall & ~data & ~columns
    assert (without[rest] > 0).mean() > 0.7 and np.abs(without[rest & (without > 0)] /
                                                        room[rest & (without > 0)] - 1).max() < 0.05


def test_extrusion_rejects_bad_inputs():
    room, labels = _box_room()
    ok = np.ones(GRID.shape, bool)
    with pytest.raises(ValueError, match="grid"):
        vertical_extrusions(room[:-1], ok[:-1], labels[:-1], GRID, ok[:-1], ok[:-1], UP)
    with pytest.raises(ValueError, match="up"):
        vertical_extrusions(room, ok, labels, GRID, ok, ok, np.zeros(3))
    with pytest.raises(ValueError, match="bin_deg"):
        vertical_extrusions(room, ok, labels, GRID, ok, ok, UP, bin_deg=0.0)
    with pytest.raises(ValueError, match="max_gap_deg < 180"):  # opposite azimuths fix no plane between them
        vertical_extrusions(room, ok, labels, GRID, ok, ok, UP, max_gap_deg=180.0)
    with pytest.raises(ValueError, match="where and plain"):
        vertical_extrusions(room, ok, labels, GRID, ok[:-1], ok, UP)


def test_the_pipeline_takes_the_extrusion_factors_as_factors():
    import dataclasses

    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    grid = ERP(32, 64)
    depth = np.full(grid.shape, 2.0, np.float32)
    pairs = np.stack([depth, depth])
    image = np.full(grid.shape + (3,), 100, np.uint8)
    for bad in (dict(plain_extrusion=0.5), dict(extrusion_near=0.9)):  # refused by the config itself
        with pytest.raises(ValueError, match="factors"):
            dataclasses.replace(PipelineConfig(edge_band=0), **bad)
    # off: any near factor is accepted
    off = dataclasses.replace(PipelineConfig(edge_band=0), plain_extrusion=0.0, extrusion_near=0.5)
    out, _, _ = complete_prediction(depth, np.ones_like(depth), pairs, image, grid, off)
    np.testing.assert_array_equal(out, depth)
