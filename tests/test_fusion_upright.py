"""Upright planes: the scene's up direction from its planes in any camera orientation, level and vertical planes
for plain segments whose scattered data pick no free plane, or whose matches are all unmeasured, a prior where the
planes leave the up open, level planes filled to their pole, vertical ones nearer than their data within extent,
other fills kept to the data's hull, a level plane seen around its foot carried out to its farthest fill (not tilted
or vertical ones, not away from the foot, under a floor or against the sky), a plane its own creases contradict, a
segment of a level and a vertical surface split between their planes (two walls not), a vertical plane carried out
to its farthest fill where measurements do not contradict it, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

import rooms
from mcpdepth.fusion.planes import segment_planes
from mcpdepth.fusion.upright import plane_band, scene_up, unmeasured_upright_planes, upright_planes
from mcpdepth.geometry.erp import ERP
from mcpdepth.synth.rigs import random_rotation

GRID = ERP(128, 256)
ROTATION = random_rotation(np.random.default_rng(11))  # camera-to-room: the camera is mounted at a random angle


def _room(planes):
    return rooms.room(GRID, planes, ROTATION)


#: the box room and a box face turned 30 degrees (6)
ROOM = rooms.BOX_ROOM + [([np.sin(np.pi / 6), 0, np.cos(np.pi / 6)], 1.6)]
UP = ROTATION.T @ np.array([0.0, -1.0, 0.0])  # the room's up in the camera frame


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b)))))


def test_scene_up_is_the_rooms_vertical_in_any_camera_orientation():
    room, labels = _room(ROOM)
    up = scene_up(room, np.ones(GRID.shape, bool), labels, GRID)
    assert up.shape == (3,) and abs(np.linalg.norm(up) - 1) < 1e-9
    assert _angle_deg(up, UP) < 0.1
    # the walls alone (no level plane): the largest is taken as level, a box axis, not a tilted direction
    walls = labels >= 2
    wall_up = scene_up(np.where(walls, room, 0.0), walls, labels, GRID)
    assert min(_angle_deg(wall_up, ROTATION.T @ axis) for axis in np.eye(3)) < 0.1
    # planes 1-2 degrees off level or vertical (estimated ones) still give up within a degree
    rng = np.random.default_rng(4)
    tilted = [(np.asarray(n, float) + rng.normal(0, 0.02, 3), d) for n, d in ROOM]
    t_room, t_labels = _room(tilted)
    assert _angle_deg(scene_up(t_room, np.ones(GRID.shape, bool), t_labels, GRID), UP) < 1.0


def test_a_prior_picks_the_floors_axis_where_two_walls_have_more_level_area():
    # an upright camera in a room whose ceiling took no plane: the near walls at z = 1.6 and -2 span more solid
    # angle (4.6 sr) than the floor (3.2 sr), so by area alone they pass for level
    planes = [([0, -1, 0], 1.2), ([0, 1, 0], 1.5), ([-1, 0, 0], 4.0), ([1, 0, 0], 4.0), ([0, 0, -1], 1.6),
              ([0, 0, 1], 2.0)]
    room, labels = rooms.room(GRID, planes)
    accepted = labels >= 1
    z, y = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    assert _angle_deg(scene_up(room, accepted, labels, GRID), z) < 0.1
    # the camera's image up as a prior: the floor's axis has 0.69 of the walls' level area and is taken
    assert _angle_deg(scene_up(room, accepted, labels, GRID, prior=np.array([0.0, -1.0, 0.0])), y) < 0.1
    # a prior no proposal lies within prior_deg of (30 degrees off), or one whose direction has too little
    # level area (prior_share 0.9), changes nothing
    tilted = np.array([0.0, -np.cos(np.pi / 6), np.sin(np.pi / 6)])
    assert _angle_deg(scene_up(room, accepted, labels, GRID, prior=tilted), z) < 0.1
    assert _angle_deg(scene_up(room, accepted, labels, GRID, prior=-y, prior_share=0.9), z) < 0.1


def test_a_level_plane_fills_its_segment_up_to_the_pole_nearer_than_its_inliers():
    room, labels = _room(ROOM[:6])
    ceiling = labels == 0  # 1.2 m above the camera; matched only where it is 2 m away or more (its creases)
    data = ceiling & (room > 2.0) & (np.random.default_rng(6).random(GRID.shape) < 0.3)
    depth = np.where(data, room, 0.0).astype(np.float32)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    kw = dict(margin=1, extent=1.25)
    fill, ok = upright_planes(depth, data, labels, GRID, *none, np.ones(GRID.shape, bool), UP, **kw)
    pole = ceiling & (room < 1.6)  # nearer than 2 / 1.25 m: beyond its inliers' extent, inside their hull
    filled = ceiling & (fill > 0)
    assert ok[ceiling].all() and (fill[pole] > 0).all() and filled.sum() > 0.999 * ceiling.sum()
    assert np.abs(fill[filled] / room[filled] - 1).max() < 1e-4
    # control: held to its inliers' extent like a vertical plane, the pole stays open
    held, _ = upright_planes(depth, data, labels, GRID, *none, np.ones(GRID.shape, bool), UP, level_whole=False,
                             **kw)
    assert pole.sum() > 100 and not (held[pole] > 0).any()


def test_a_vertical_plane_fills_nearer_than_its_inliers_within_extent():
    room, labels, wall = _wall_segment()
    rays = GRID.rays()[0]
    height = ROTATION.T @ np.array([0.0, -1.0, 0.0])  # the room's up in the camera frame
    elevation = np.degrees(np.arcsin(np.clip(rays @ height, -1, 1)))
    data = wall & (elevation > 12) & (np.random.default_rng(8).random(GRID.shape) < 0.5)  # matched high up only
    depth = np.where(data, room, 0.0).astype(np.float32)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    fill, ok = upright_planes(depth, data, labels, GRID, *none, np.ones(GRID.shape, bool), UP, margin=1,
                              extent=1.25)
    assert ok[wall].all()
    filled = wall & (fill > 0)
    assert np.abs(fill[filled] / room[filled] - 1).max() < 1e-3
    r_min = float(room[data].min())
    nearer = wall & (room < r_min) & (room >= r_min / 1.25) & (elevation < 5)  # below the data's hull
    assert nearer.sum() > 50 and (fill[nearer] > 0).mean() > 0.99
    assert not (fill[wall & (room < 0.99 * r_min / 1.25)] > 0).any()  # a vertical plane keeps to its extent


def test_scene_up_is_none_when_the_planes_share_no_direction():
    room, labels = _room(ROOM)
    assert scene_up(room, np.zeros(GRID.shape, bool), labels, GRID) is None  # no planes at all
    # three planes 45-70 degrees apart, none level or vertical about another's normal
    skew = [([1, 0.9, 0.2], 1.5), ([-0.3, 1, 1], 1.5), ([-1, -0.2, -0.6], 1.5)]
    s_room, s_labels = _room(skew)
    assert scene_up(s_room, np.ones(GRID.shape, bool), s_labels, GRID) is None


def _wall_segment():
    """The room's wall at z = -3 (label 4 of :data:`ROOM` without the box) as the one plain segment of interest."""
    room, labels = _room(ROOM[:6])
    return room, labels, labels == 4


def test_a_plain_wall_with_scattered_matches_takes_its_vertical_plane():
    room, labels, wall = _wall_segment()
    rng = np.random.default_rng(2)
    # 250 matches spread over the wall, log-uniform within 6 % of the truth, and a quarter of them 20-50 % off
    ys, xs = np.nonzero(wall)
    pick = rng.choice(len(ys), 250, replace=False)
    data = np.zeros(GRID.shape, bool)
    data[ys[pick], xs[pick]] = True
    noise = np.exp(rng.uniform(-0.06, 0.06, GRID.shape)) * np.where(rng.random(GRID.shape) < 0.25,
                                                                      rng.uniform(1.2, 1.5, GRID.shape), 1.0)
    depth = np.where(data, room * noise, 0.0).astype(np.float32)
    plain = np.ones(GRID.shape, bool)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    kw = dict(min_inliers=60, margin=1)
    # a free plane: rivals tilted about the data score as well, or too few fit; nothing is filled
    _, free_ok = segment_planes(depth, data, labels, GRID, min_data_fraction=0.0, **kw)
    assert not free_ok[wall].any()
    fill, ok = upright_planes(depth, data, labels, GRID, *none, plain, UP, **kw)
    assert ok[wall].all() and not ok[~wall].any()
    filled = wall & (fill > 0)
    assert filled.sum() > 0.8 * wall.sum()
    rel = np.abs(fill[filled] / room[filled] - 1)
    assert np.median(rel) < 0.012 and rel.max() < 0.025, (np.median(rel), rel.max())
    # control: about a wrong up (30 degrees off) no level or vertical plane fits it
    tilt = ROTATION.T @ np.array([0.0, -np.cos(np.pi / 6), np.sin(np.pi / 6)])
    _, tilt_ok = upright_planes(depth, data, labels, GRID, *none, plain, tilt, **kw)
    assert not tilt_ok[wall].any()


def test_a_plane_fills_only_the_hull_of_its_inliers_not_the_face_across_a_corner():
    room, labels = _room(ROOM[:6])
    # two walls meeting in a corner as one segment (same paint, within 60 degrees of the corner), measured on one
    corner_ray = ROTATION.T @ np.array([2.5, 0.0, 2.0]) / np.hypot(2.5, 2.0)  # walls x = 2.5 (3) and z = 2 (5)
    corner = ((labels == 5) | (labels == 3)) & (GRID.rays()[0] @ corner_ray > 0.5)
    segment = np.where(corner, 9, labels).astype(np.int32)
    rng = np.random.default_rng(5)
    data = corner & (labels == 5) & (rng.random(GRID.shape) < 0.3)
    depth = np.where(data, room, 0.0).astype(np.float32)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    fill, ok = upright_planes(depth, data, segment, GRID, *none, np.ones(GRID.shape, bool), UP, margin=1)
    assert ok[corner].all()
    data_wall, other_wall = corner & (labels == 5), corner & (labels == 3)
    on_data_wall = data_wall & (fill > 0)
    assert on_data_wall.sum() > 0.9 * data_wall.sum()
    assert np.abs(fill[on_data_wall] / room[on_data_wall] - 1).max() < 1e-3
    # the other wall, beyond the grown hull of the data, is left to the local fits
    assert (fill[other_wall] > 0).mean() < 0.2
    # control: without the hull mask the plane runs on across the corner, and is wrong there
    wide, _ = upright_planes(depth, data, segment, GRID, *none, np.ones(GRID.shape, bool), UP, margin=1,
                             hull_margin=None)
    across = other_wall & (wide > 0)
    assert across.sum() > 0.25 * other_wall.sum() and np.median(np.abs(wide[across] / room[across] - 1)) > 0.1


def test_segments_with_a_plane_or_texture_or_too_little_data_are_left_alone():
    room, labels, wall = _wall_segment()
    data = wall & (np.random.default_rng(1).random(GRID.shape) < 0.3)
    depth = np.where(data, room, 0.0).astype(np.float32)
    earlier = np.where(wall, 7.0, 0.0).astype(np.float32)
    fill, ok = upright_planes(depth, data, labels, GRID, earlier, wall, np.ones(GRID.shape, bool), UP)
    np.testing.assert_array_equal(fill, earlier)
    np.testing.assert_array_equal(ok, wall)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    fill, ok = upright_planes(depth, data, labels, GRID, *none, ~wall, UP)  # the wall is textured
    assert not ok[wall].any() and not fill[wall].any()
    few = data & (np.cumsum(data.ravel()).reshape(GRID.shape) <= 40)
    fill, ok = upright_planes(np.where(few, depth, 0.0), few, labels, GRID, *none, np.ones(GRID.shape, bool), UP)
    assert not ok.any() and not fill.any()


def test_a_wall_measured_on_one_small_patch_gets_a_band_of_planes_not_a_plane():
    room, labels, wall = _wall_segment()
    ys, xs = np.nonzero(wall)
    # a 7 x 9 px patch (about 10 x 13 degrees) at one end of a wall 65 degrees wide, its matches within 4 %
    rows, cols = np.arange(GRID.height)[:, None], np.arange(GRID.width)[None, :]
    strip = wall & (np.abs(cols - (xs.min() + 5)) <= 3) & (np.abs(rows - int(np.median(ys))) <= 4)
    noise = np.exp(np.random.default_rng(3).uniform(-0.04, 0.04, GRID.shape))
    depth = np.where(strip, room * noise, 0.0).astype(np.float32)
    plain = np.ones(GRID.shape, bool)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    kw = dict(min_inliers=30, margin=1)
    band = np.zeros((2,) + GRID.shape, np.float32)
    fill, ok = upright_planes(depth, strip, labels, GRID, *none, plain, UP, band=band, **kw)
    # vertical planes turned about the patch fit it alike: no plane, a band over the wall that holds the truth
    assert not ok[wall].any() and not fill.any()
    banded = band[0] > 0
    assert banded[wall].mean() > 0.5 and not banded[~wall].any()
    assert (band[1][banded] >= band[0][banded]).all()
    inside = (room[banded] >= band[0][banded] * 0.999) & (room[banded] <= band[1][banded] * 1.001)
    assert inside.mean() > 0.9, inside.mean()
    assert np.median(band[1][banded] / band[0][banded]) > 1.1  # the data leave the plane open
    # without a band array the planes are the same and nothing else changes; a fit no rival reaches writes none
    fill2, ok2 = upright_planes(depth, strip, labels, GRID, *none, plain, UP, **kw)
    np.testing.assert_array_equal(fill2, fill)
    np.testing.assert_array_equal(ok2, ok)
    strict = np.zeros_like(band)
    upright_planes(depth, strip, labels, GRID, *none, plain, UP, band=strict, band_fit=1.01, **kw)
    assert not strict.any()


def test_a_plain_wall_whose_matches_are_unmeasured_takes_the_plane_under_their_outliers():
    """A plain wall matched over a third of its pixels with none of them measured (its pairs did not agree): 45 %
    of the matches within 3 % of the truth, the rest 0.5-2x off. The pass over measured data has nothing; the
    pass over all matches finds the wall's plane, unless the extrusion of measured matches covers the segment."""
    room, labels, wall = _wall_segment()
    rng = np.random.default_rng(12)
    matched = wall & (rng.random(GRID.shape) < 0.35)
    good = rng.random(GRID.shape) < 0.45
    noise = np.where(good, np.exp(rng.uniform(-0.03, 0.03, GRID.shape)), np.exp(rng.uniform(-0.7, 0.7, GRID.shape)))
    depth = np.where(matched, room * noise, 0.0).astype(np.float32)
    plain = np.ones(GRID.shape, bool)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    measured = np.zeros(GRID.shape, bool)
    fill, ok = upright_planes(depth, measured, labels, GRID, *none, plain, UP)
    assert not ok.any() and not fill.any()
    # control: as if measured, at the share of inliers measured data need (0.6), no plane either
    _, strict_ok = upright_planes(depth, matched, labels, GRID, *none, plain, UP)
    assert not strict_ok[wall].any()
    fill, ok = unmeasured_upright_planes(depth, labels, GRID, *none, plain, UP)
    assert ok[wall].all() and not ok[~wall].any()
    filled = wall & (fill > 0)
    assert filled.sum() > 0.8 * wall.sum()
    rel = np.abs(fill[filled] / room[filled] - 1)
    assert np.median(rel) < 0.01 and rel.max() < 0.03, (np.median(rel), rel.max())
    # the vertical extrusion of measured matches fills 60 % of the segment: left to it (up to max_covered)
    covered = wall & (np.cumsum(wall, axis=1) <= 0.6 * wall.sum(1, keepdims=True))
    _, skipped = unmeasured_upright_planes(depth, labels, GRID, *none, plain, UP, covered=covered)
    assert not skipped.any()
    _, allowed = unmeasured_upright_planes(depth, labels, GRID, *none, plain, UP, covered=covered, max_covered=0.7)
    assert allowed[wall].all()
    # a segment that has a plane, or is textured, keeps what it has
    earlier = np.where(wall, 7.0, 0.0).astype(np.float32)
    kept, kept_ok = unmeasured_upright_planes(depth, labels, GRID, earlier, wall, plain, UP)
    np.testing.assert_array_equal(kept, earlier)
    _, textured_ok = unmeasured_upright_planes(depth, labels, GRID, *none, ~wall, UP)
    assert not textured_ok[wall].any()
    with pytest.raises(ValueError, match="max_covered"):
        unmeasured_upright_planes(depth, labels, GRID, *none, plain, UP, max_covered=1.5)
    with pytest.raises(ValueError, match="covered"):
        unmeasured_upright_planes(depth, labels, GRID, *none, plain, UP, covered=wall[:-1])


def test_plane_band_clamps_the_fit_into_the_band_and_leaves_the_rest():
    fit = np.array([[1.0, 2.0, 5.0, 0.0, 3.0]], np.float32)
    band = np.array([[[1.5, 1.5, 1.5, 1.5, 0.0]], [[4.0, 4.0, 4.0, 4.0, 0.0]]], np.float32)
    np.testing.assert_array_equal(plane_band(fit, band), [[1.5, 2.0, 4.0, 0.0, 3.0]])
    with pytest.raises(ValueError, match="band"):
        plane_band(fit, band[:1])


def test_upright_rejects_bad_inputs():
    room, labels, wall = _wall_segment()
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    with pytest.raises(ValueError, match="grid"):
        upright_planes(room[:-1], wall[:-1], labels[:-1], GRID, *none, wall, UP)
    with pytest.raises(ValueError, match="up"):
        upright_planes(room, wall, labels, GRID, *none, wall, np.zeros(3))
    with pytest.raises(ValueError, match="grid"):
        scene_up(room[:-1], wall[:-1], labels[:-1], GRID)
    with pytest.raises(ValueError, match="prior"):
        scene_up(room, np.ones(GRID.shape, bool), labels, GRID, prior=np.zeros(3))


def _ceiling_filled_on_one_side(room, labels):
    """The ceiling (label 0) with its plane filled only toward the wall x = +2.5 (room frame), as a pass leaves
    a ceiling matched along that crease: its inliers' hull does not reach the far side."""
    rays = GRID.rays()[0] @ ROTATION.T  # in the room frame
    ceiling = labels == 0
    part = ceiling & (rays[..., 0] > 0.3 * np.linalg.norm(rays[..., [0, 2]], axis=-1))
    return np.where(part, room, 0.0).astype(np.float32), ceiling


def test_a_level_plane_seen_around_its_foot_reaches_out_to_its_farthest_fill():
    from mcpdepth.fusion.upright import level_plane_reach

    room, labels = _room(rooms.BOX_ROOM)
    plane, ceiling = _ceiling_filled_on_one_side(room, labels)
    farthest = plane[plane > 0].max()
    out = level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling)
    np.testing.assert_array_equal(out[plane > 0], plane[plane > 0])  # what was filled stays
    new = (out > 0) & (plane <= 0)
    assert new.sum() > 0.2 * ceiling.sum() and not new[~ceiling].any()
    assert np.abs(out[new] / room[new] - 1).max() < 1e-3
    np.testing.assert_array_equal(new, ceiling & (plane <= 0) & (room <= farthest * (1 + 1e-5)))
    # the up direction's sign and length do not matter
    np.testing.assert_allclose(level_plane_reach(plane, ceiling, labels, GRID, -2.0 * UP, ceiling), out, rtol=1e-6)


def test_level_plane_reach_leaves_tilted_planes_segments_away_from_the_foot_and_the_sky():
    from mcpdepth.fusion.upright import level_plane_reach

    room, labels = _room(rooms.BOX_ROOM)
    plane, ceiling = _ceiling_filled_on_one_side(room, labels)
    # not segments it may not extend (textured ones)
    np.testing.assert_array_equal(level_plane_reach(plane, ceiling, labels, GRID, UP, ~ceiling), plane)
    # a tilted "ceiling" (the up 20 degrees off) is no level plane
    tilt = ROTATION.T @ np.array([0.0, -np.cos(np.radians(20)), np.sin(np.radians(20))])
    np.testing.assert_array_equal(level_plane_reach(plane, ceiling, labels, GRID, tilt, ceiling), plane)
    # a wall's vertical plane, its top crease level: not level
    wall = labels == 3
    half = np.where(wall & (np.arange(GRID.width)[None] % 2 == 0), room, 0.0).astype(np.float32)
    np.testing.assert_array_equal(level_plane_reach(half, wall, labels, GRID, UP, wall), half)
    # a segment that does not reach its plane's foot: the ceiling without its zenith cap
    zenith = GRID.rays()[0] @ UP > np.cos(np.radians(30))
    cut = np.where(zenith & ceiling, 99, labels).astype(np.int32)
    capless = np.where(zenith, 0.0, plane).astype(np.float32)
    np.testing.assert_array_equal(level_plane_reach(capless, cut == 0, cut, GRID, UP, cut == 0), capless)
    # only ceilings where the image's up is given: a floor's plane would take what stands on it
    np.testing.assert_array_equal(level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling, above=-UP), plane)
    assert (level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling, above=UP) > plane).any()
    # against the sky
    sky = labels == 4
    np.testing.assert_array_equal(level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling, sky=sky), plane)
    with pytest.raises(ValueError, match="sky"):
        level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling, sky=sky[:-1])
    with pytest.raises(ValueError, match="up"):
        level_plane_reach(plane, ceiling, labels, GRID, np.zeros(3), ceiling)
    with pytest.raises(ValueError, match="above"):
        level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling, above=np.ones(2))
    with pytest.raises(ValueError, match="grid"):
        level_plane_reach(plane[:-1], ceiling[:-1], labels[:-1], GRID, UP, ceiling[:-1])


def test_level_plane_reach_keeps_off_where_the_matches_lie_in_front_of_the_plane():
    """A curved ceiling leaves its plane: where the segment's matches lie nearer than the plane the reach stops;
    where they lie behind it (a plain ceiling's wrong, far matches) it goes on."""
    from mcpdepth.fusion.upright import level_plane_reach

    room, labels = _room(rooms.BOX_ROOM)
    plane, ceiling = _ceiling_filled_on_one_side(room, labels)
    free = level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling)
    new = (free > 0) & (plane <= 0)
    sparse = ceiling & (np.add.outer(np.arange(GRID.height), np.arange(GRID.width)) % 3 == 0)
    behind = np.where(sparse, 5.0 * room, 0.0).astype(np.float32)
    np.testing.assert_array_equal(level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling, data=behind), free)
    nearer = np.where(sparse & new, 0.7 * room, behind).astype(np.float32)
    kept = level_plane_reach(plane, ceiling, labels, GRID, UP, ceiling, data=nearer)
    np.testing.assert_array_equal(kept[plane > 0], plane[plane > 0])
    assert ((kept > 0) & new).sum() < 0.2 * new.sum()


def test_a_plane_its_own_creases_contradict_is_not_the_segments():
    """A plain ceiling whose interior matches all lie 1.25x too far (a level plane 1.5 m up instead of 1.2 m),
    while along its creases, within 3 px of its edge, it is matched at the truth: the interior's plane is refused.
    Without the check the ceiling takes it."""
    from mcpdepth.fusion.planes import segment_interior

    room, labels = _room(ROOM[:6])
    ceiling = labels == 0
    rng = np.random.default_rng(12)
    data = ceiling & (rng.random(GRID.shape) < 0.3)
    rim = ceiling & ~segment_interior(labels, 3)
    depth = np.where(data, np.where(rim, room, 1.25 * room), 0.0).astype(np.float32)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    plain = np.ones(GRID.shape, bool)
    assert (data & rim).sum() >= 50 and (data & ~rim).sum() >= 100
    off, off_ok = upright_planes(depth, data, labels, GRID, *none, plain, UP, min_rim_fit=0.0)
    assert off_ok[ceiling].all()
    filled = ceiling & (off > 0)
    np.testing.assert_allclose(off[filled] / room[filled], 1.25, rtol=1e-3)
    fill, ok = upright_planes(depth, data, labels, GRID, *none, plain, UP)
    assert not ok[ceiling].any() and not (fill[ceiling] > 0).any()
    # with the creases at the interior's plane as well, the plane stands
    agreeing = np.where(data, 1.25 * room, 0.0).astype(np.float32)
    _, ok = upright_planes(agreeing, data, labels, GRID, *none, plain, UP)
    assert ok[ceiling].all()


def _merged_matches(segment, seed=3):
    """Matches over a third of ``segment``'s pixels, 80 % of them within 3 % of the truth and the rest 0.5-2x off,
    none measured: a plain surface the pairs did not agree on."""
    room, _ = _room(ROOM[:6])
    rng = np.random.default_rng(seed)
    matched = segment & (rng.random(GRID.shape) < 0.35)
    good = rng.random(GRID.shape) < 0.8
    noise = np.where(good, np.exp(rng.uniform(-0.03, 0.03, GRID.shape)), np.exp(rng.uniform(-0.7, 0.7, GRID.shape)))
    return np.where(matched, room * noise, 0.0).astype(np.float32)


def test_a_segment_of_a_level_and_a_vertical_surface_takes_both_planes():
    """A plain floor and the plain wall it meets in one colour segment (a table top before a wall of the same
    grey): the matches the floor's plane leaves hold the wall's plane, and each pixel takes the plane of the nearer
    matches. Without the split the floor's plane fills a sixth of the wall, 1.24x far, and nothing the rest."""
    room, labels = _room(ROOM[:6])
    wall = labels == 4
    floor = (labels == 1) & ((GRID.rays()[0] @ ROTATION.T)[..., 2] < -0.2)  # the floor's part before that wall
    segment = wall | floor
    merged = np.where(segment, 0, 1 + labels).astype(np.int32)
    depth = _merged_matches(segment)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    plain = np.ones(GRID.shape, bool)
    one, one_ok = unmeasured_upright_planes(depth, merged, GRID, *none, plain, UP, split_share=0.0)
    assert one_ok[segment].all()
    on_wall = wall & (one > 0)
    assert on_wall.sum() < 0.3 * wall.sum() and np.median(one[on_wall] / room[on_wall]) > 1.15
    two, two_ok = unmeasured_upright_planes(depth, merged, GRID, *none, plain, UP, split_share=0.5)
    assert two_ok[segment].all() and not two_ok[~segment].any()
    for part in (wall, floor):
        filled = part & (two > 0)
        assert filled.sum() > 0.9 * part.sum()
        rel = np.abs(two[filled] / room[filled] - 1)
        assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.05, (np.median(rel), np.percentile(rel, 95))
    # a share higher than the wall's matches hold: no split
    high, _ = unmeasured_upright_planes(depth, merged, GRID, *none, plain, UP, split_share=1.5)
    np.testing.assert_array_equal(high, one)
    with pytest.raises(ValueError, match="split_share"):
        unmeasured_upright_planes(depth, merged, GRID, *none, plain, UP, split_share=-0.1)


def test_two_walls_in_one_segment_are_not_split():
    """Two plain walls meeting at a corner (a vertical plane's leftover data hold another vertical one): no split,
    the same fill with it as without. A second vertical plane through scattered matches is as often a chord as a
    wall (docs/results.md section as)."""
    room, labels = _room(ROOM[:6])
    segment = (labels == 2) | (labels == 5)  # the second wall's matches: 0.39x as many on its plane as the first's
    merged = np.where(segment, 0, 1 + labels).astype(np.int32)
    depth = _merged_matches(segment, seed=5)
    none = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    plain = np.ones(GRID.shape, bool)
    one, one_ok = unmeasured_upright_planes(depth, merged, GRID, *none, plain, UP, split_share=0.0)
    two, two_ok = unmeasured_upright_planes(depth, merged, GRID, *none, plain, UP, split_share=0.3)
    assert one_ok[segment].all()
    np.testing.assert_array_equal(two, one)
    np.testing.assert_array_equal(two_ok, one_ok)


def test_a_vertical_plane_reaches_over_its_segment_out_to_its_farthest_fill():
    """A wall's plane filled on a band of it (ranges between the 30th and 70th percentile: an inliers' hull) is
    carried over the rest of the wall nearer than the band's farthest pixel; farther pixels, a level plane's segment
    and a segment against the sky are left as they are."""
    from mcpdepth.fusion.upright import vertical_plane_reach

    room, labels = _room(ROOM[:6])
    wall, floor = labels == 4, labels == 1
    low, high = np.percentile(room[wall], [30, 70])
    band = wall & (room >= low) & (room <= high)
    floor_band = floor & (room <= np.percentile(room[floor], 50))
    plane = np.where(band | floor_band, room, 0.0).astype(np.float32)
    accepted = wall | floor
    plain = np.ones(GRID.shape, bool)
    nothing = np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, bool)
    out = vertical_plane_reach(plane, accepted, labels, GRID, UP, plain, *nothing)
    reached = wall & (room <= high * (1 - 1e-4))
    assert (out[reached] > 0).all()
    np.testing.assert_allclose(out[reached], room[reached], rtol=1e-4)
    beyond = wall & (room > high * 1.001)
    assert beyond.sum() > 100 and not (out[beyond] > 0).any()
    np.testing.assert_array_equal(out[~wall], plane[~wall])  # the floor's level plane is not carried
    # the up direction's sign and length do not matter
    np.testing.assert_array_equal(vertical_plane_reach(plane, accepted, labels, GRID, -3.0 * UP, plain, *nothing), out)
    # a textured segment, or one against the sky, keeps its plane where it was
    np.testing.assert_array_equal(vertical_plane_reach(plane, accepted, labels, GRID, UP, ~wall, *nothing), plane)
    sky = labels == 0  # the ceiling as the sky: the wall's top edge against it
    np.testing.assert_array_equal(vertical_plane_reach(plane, accepted, labels, GRID, UP, plain, *nothing, sky=sky),
                                  plane)
    with pytest.raises(ValueError, match="measured"):
        vertical_plane_reach(plane, accepted, labels, GRID, UP, plain, nothing[0], nothing[1][:-1])


def test_measured_pixels_off_a_vertical_plane_stop_its_reach_and_unchecked_ones_do_not():
    """Past its band the wall is measured 30 % behind its plane (another face the colour merged with it): the
    plane is not carried there. The same ranges as one pair's unchecked matches (not measured) do not stop it."""
    from mcpdepth.fusion.upright import vertical_plane_reach

    room, labels = _room(ROOM[:6])
    wall = labels == 4
    high = np.percentile(room[wall], 70)
    band = wall & (room >= np.percentile(room[wall], 30)) & (room <= high)
    plane = np.where(band, room, 0.0).astype(np.float32)
    plain = np.ones(GRID.shape, bool)
    near = wall & (room < np.percentile(room[wall], 30))  # the part the reach would fill
    sparse = near & (np.random.default_rng(4).random(GRID.shape) < 0.2)
    depth = np.where(sparse, 1.3 * room, 0.0).astype(np.float32)
    stopped = vertical_plane_reach(plane, wall, labels, GRID, UP, plain, depth, sparse)
    assert (stopped[near] > 0).mean() < 0.1
    unchecked = vertical_plane_reach(plane, wall, labels, GRID, UP, plain, depth, np.zeros(GRID.shape, bool))
    assert (unchecked[near] > 0).all()


def test_nearer_first_wraps_at_the_seam():
    """A pixel in the last column lies one pixel from a first-plane datum in column 0, across the seam."""
    from mcpdepth.fusion.upright import _nearer_first

    h, w = 16, 64
    flat = lambda r, c: np.array([r * w + c])  # noqa: E731
    query = np.array([5 * w + (w - 1), 5 * w + w // 2 - 2])
    near = _nearer_first((h, w), query, flat(5, 0), flat(5, w // 2 + 4))
    np.testing.assert_array_equal(near, [True, False])
