"""Segment planes: a plane measured only along its rim is filled as that plane; segments whose measurements do
not fit one plane (outliers, two surfaces, too little data) are left alone; a plain segment measured on one
side takes its plane from its neighbours' edges; a plain segment's plane kept to its inliers' hull, or nearer
than all of them; labels and bad inputs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import rooms
from mcpdepth.fusion.planes import _ransac_plane, _within_hull
from mcpdepth.fusion.planes import (nearest_edge_pixel, neighbour_planes, occluded_rims, plain_segments,
                                    segment_edges, segment_image, segment_interior, segment_planes)
from mcpdepth.geometry.erp import ERP

GRID = ERP(128, 256)


def _plane_range(normal, distance: float) -> np.ndarray:
    return rooms.plane_range(GRID, normal, distance)


def _one_segment() -> np.ndarray:
    return np.zeros(GRID.shape, np.int32)


def _rim(width: int = 6) -> np.ndarray:
    """Measured pixels along the border of the lower half's centre block only (a wall's corners and edges)."""
    m = np.zeros(GRID.shape, bool)
    m[70:110, 60:200] = True
    m[70 + width:110 - width, 60 + width:200 - width] = False
    return m


def test_a_plane_measured_on_its_rim_is_filled_exactly_inside():
    floor = _plane_range([0, 1, 0], 1.5)
    rim = _rim() & (floor > 0)
    fill, accepted = segment_planes(np.where(rim, floor, 0.0), rim, _one_segment(), GRID)
    inside = np.zeros(GRID.shape, bool)
    inside[80:100, 70:190] = True
    assert accepted.all()
    rel = np.abs(fill[inside] / floor[inside] - 1)
    assert rel.max() < 1e-4, rel.max()
    # above the horizon the floor's plane is behind the camera: no range there
    assert (fill[floor == 0] == 0).all()


def test_outliers_below_the_inlier_fraction_are_ignored_above_it_the_segment_is_refused():
    floor = _plane_range([0, 1, 0], 1.5)
    rim = _rim() & (floor > 0)
    rng = np.random.default_rng(3)
    bad = rim & (rng.random(GRID.shape) < 0.3)
    noisy = np.where(bad, floor * rng.uniform(1.3, 3.0, GRID.shape), floor)
    fill, accepted = segment_planes(np.where(rim, noisy, 0.0), rim, _one_segment(), GRID)
    inside = np.zeros(GRID.shape, bool)
    inside[80:100, 70:190] = True
    assert accepted.all() and np.abs(fill[inside] / floor[inside] - 1).max() < 1e-4  # 30 % outliers: refit on inliers
    # control: with 50 % outliers fewer than min_inlier_fraction (0.6) fit the plane, and nothing is filled
    bad = rim & (rng.random(GRID.shape) < 0.5)
    noisy = np.where(bad, floor * rng.uniform(1.3, 3.0, GRID.shape), floor)
    fill, accepted = segment_planes(np.where(rim, noisy, 0.0), rim, _one_segment(), GRID)
    assert not accepted.any() and not fill.any()


def test_two_surfaces_in_one_segment_are_not_fitted_as_one_plane():
    floor, wall = _plane_range([0, 1, 0], 1.5), _plane_range([0, 0, 1], 2.0)
    rim = _rim() & (floor > 0)
    half = np.zeros(GRID.shape, bool)
    half[:, :130] = True  # the segment's left half measured on the floor, its right half on a wall
    depth = np.where(rim, np.where(half, floor, wall), 0.0)
    _, accepted = segment_planes(depth, rim & (depth > 0), _one_segment(), GRID)
    assert not accepted.any()
    # each half as its own segment: both accepted, each with its own plane
    labels = np.where(half, 0, 1).astype(np.int32)
    fill, accepted = segment_planes(depth, rim & (depth > 0), labels, GRID)
    assert accepted.all()
    assert abs(fill[90, 100] / floor[90, 100] - 1) < 1e-4 and abs(fill[90, 160] / wall[90, 160] - 1) < 1e-4


def test_too_little_data_leaves_a_segment_alone_and_rim_pixels_are_not_data():
    floor = _plane_range([0, 1, 0], 1.5)
    rim = _rim() & (floor > 0)
    # the same data cover under min_data_fraction of the segment: a plane from a corner would be extrapolated
    _, accepted = segment_planes(np.where(rim, floor, 0.0), rim, _one_segment(), GRID, min_data_fraction=0.2)
    assert not accepted.any()
    # data only within `margin` of another segment (a rim pixel's range may be its neighbour's): not used
    labels = np.zeros(GRID.shape, np.int32)
    labels[:, 128:] = 1
    near_edge = (floor > 0) & (np.abs(np.arange(GRID.width) - 128) <= 1)[None, :] & (np.arange(GRID.height) > 70)[:, None]
    _, accepted = segment_planes(np.where(near_edge, floor, 0.0), near_edge, labels, GRID, min_inliers=10)
    assert not accepted.any()


def test_segments_follow_colour_and_results_are_deterministic():
    image = np.zeros(GRID.shape + (3,), np.uint8)
    image[:, :128] = (200, 40, 40)
    image[:, 128:] = (40, 40, 200)
    labels = segment_image(image)
    assert labels.shape == GRID.shape and labels.dtype == np.int32
    assert len(np.unique(labels[:, 4:120])) == 1 and len(np.unique(labels[:, 136:252])) == 1
    assert labels[0, 60] != labels[0, 200]
    floor = _plane_range([0, 1, 0], 1.5)
    rim = _rim() & (floor > 0)
    a = segment_planes(np.where(rim, floor, 0.0), rim, _one_segment(), GRID)
    b = segment_planes(np.where(rim, floor, 0.0), rim, _one_segment(), GRID)
    np.testing.assert_array_equal(a[0], b[0])


def test_data_along_one_line_do_not_pick_a_plane():
    # a floor measured only in a thin strip along a straight line on it (x = 0.5 m), the matches 2 % noisy:
    # planes turned about the line fit the strip within the tolerance as well as the floor does
    floor = _plane_range([0, 1, 0], 1.5)
    rays = GRID.rays()[0]
    x_on_floor = np.where(floor > 0, rays[..., 0] * floor, np.inf)
    z_on_floor = np.where(floor > 0, rays[..., 2] * floor, 0.0)
    strip = (np.abs(x_on_floor - 0.5) < 0.12) & (z_on_floor > 0.3) & (z_on_floor < 6.0)
    labels = np.where((floor > 0) & (rays[..., 2] > 0), 1, 0).astype(np.int32)  # the floor ahead: one segment
    strip &= labels == 1
    assert strip.sum() >= 60
    noisy = floor * np.random.default_rng(7).uniform(0.98, 1.02, GRID.shape)
    depth = np.where(strip, noisy, 0.0).astype(np.float32)
    loose_kw = dict(min_inliers=20, min_data_fraction=0.0, margin=1)
    _, ok = segment_planes(depth, strip, labels, GRID, **loose_kw)
    assert not ok[labels == 1].any()
    # control: without the rival test a plane through the strip is kept, off by more than 5 % away from it
    fill, taken = segment_planes(depth, strip, labels, GRID, max_rival=0.0, **loose_kw)
    assert taken[labels == 1].all()
    away = (labels == 1) & (fill > 0) & (np.abs(x_on_floor - 0.5) > 1.0)
    assert np.abs(fill[away] / floor[away] - 1).max() > 0.05
    # the same floor measured all over (a grid of lines) picks its plane
    spread = (labels == 1) & (floor > 0) & ((np.arange(GRID.width)[None, :] % 6 == 0) | strip)
    fill, ok = segment_planes(np.where(spread, noisy, 0.0).astype(np.float32), spread, labels, GRID, **loose_kw)
    assert ok[labels == 1].all()
    assert np.median(np.abs(fill[labels == 1] / floor[labels == 1] - 1)) < 0.01


def test_ransac_recovers_an_exact_plane_and_refuses_rays_that_fix_none():
    # inverse range a . r of the plane n . X = d is exact for rays r on it: any 3 spread rays give a = n / d
    rng = np.random.default_rng(3)
    n, d = np.array([0.3, -0.8, 0.52]), 2.0
    n /= np.linalg.norm(n)
    rays = rng.normal(size=(500, 3))
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rays = rays[rays @ n > 0.2]  # the part of the sphere that sees the plane in front
    a = _ransac_plane(rays, rays @ (n / d), np.random.default_rng(0), hypotheses=20, max_samples=4000,
                      tolerance=0.01)
    np.testing.assert_allclose(a, n / d, rtol=1e-9, atol=1e-12)
    # rays all in one direction fix no plane: no sample is solvable
    same = np.repeat(rays[:1], 50, axis=0)
    assert _ransac_plane(same, same @ (n / d), np.random.default_rng(0), 20, 4000, 0.01) is None


def test_bad_inputs():
    with pytest.raises(ValueError, match="uint8"):
        segment_image(np.zeros((8, 16, 3), np.float32))
    with pytest.raises(ValueError, match="grid"):
        segment_planes(np.zeros((8, 16), np.float32), np.zeros((8, 16), bool), np.zeros((8, 16), np.int32), GRID)


def test_a_plane_is_trusted_only_over_the_ranges_its_inliers_span():
    """A segment that runs past its measured surface (the floor up to the horizon, measured only near the
    camera) takes the plane where it is within ``extent`` of the inliers' ranges, nothing farther."""
    floor = _plane_range([0, 1, 0], 1.5)
    rim = _rim() & (floor > 0)
    depth = np.where(rim, floor, 0.0)
    lo, hi = float(floor[rim].min()), float(floor[rim].max())
    free, _ = segment_planes(depth, rim, _one_segment(), GRID)
    fill, accepted = segment_planes(depth, rim, _one_segment(), GRID, extent=1.25)
    assert accepted.all()
    assert free.max() > 2 * hi                                          # without the bound: out to the horizon
    assert fill.max() <= 1.25 * hi * (1 + 1e-5) and fill[fill > 0].min() >= lo / 1.25 * (1 - 1e-5)
    inside = np.zeros(GRID.shape, bool)
    inside[80:100, 70:190] = True
    np.testing.assert_allclose(fill[inside], free[inside])                # within the span: the same plane
    near = (free > 0) & (free <= hi)
    assert (fill[near] == free[near]).all()


def test_a_plain_segments_plane_fills_its_inliers_hull_not_the_face_across_a_corner():
    """A building's two faces in one plain segment, matched on one: with ``hull_margin`` the plane stays on
    that face (and its grown hull); a textured segment's plane is not confined."""
    near_face, far_face = ([0, 0, 1], 4.0), ([1, 0, 0], 3.0)  # walls z = 4 and x = 3 meet at (3, 4)
    room, labels = rooms.room(GRID, [near_face, far_face])
    rays = GRID.rays()[0]
    corner_ray = np.array([3.0, 0.0, 4.0]) / 5.0
    segment = (rays @ corner_ray > 0.6) & (np.abs(rays[..., 1]) < 0.6)  # about 50 degrees around the corner
    labels = np.where(segment, 0, 1).astype(np.int32)
    on_data, across = segment & (room == rooms.plane_range(GRID, *near_face)), segment & (
        room == rooms.plane_range(GRID, *far_face))
    data = on_data & (np.random.default_rng(3).random(GRID.shape) < 0.3)
    depth = np.where(data, room, 0.0).astype(np.float32)
    kw = dict(margin=1, min_inliers=50, min_data_fraction=0.0)
    plain = np.ones(GRID.shape, bool)
    fill, ok = segment_planes(depth, data, labels, GRID, plain=plain, hull_margin=0.1, **kw)
    assert ok[segment].all()
    good = on_data & (fill > 0)
    assert good.sum() > 0.9 * on_data.sum() and np.abs(fill[good] / room[good] - 1).max() < 1e-4
    assert across.sum() > 200 and (fill[across] > 0).mean() < 0.2
    # controls: no hull, or a textured segment: the plane runs across the corner, behind the other face
    for wide in (segment_planes(depth, data, labels, GRID, plain=plain, **kw)[0],
                 segment_planes(depth, data, labels, GRID, plain=~plain, hull_margin=0.1, **kw)[0]):
        run = across & (wide > 0)
        assert run.sum() > 0.5 * across.sum() and np.median(wide[run] / room[run]) > 1.5


def test_a_confined_plane_also_fills_nearer_than_all_its_inliers_within_extent():
    """A plain wall measured only high up (where it is far): its nearer middle lies outside the data's hull and
    is filled, down to ``extent`` below the nearest inlier; its farther sides beyond the hull are not."""
    wall = _plane_range([0, 0, 1], 2.0)
    rays = GRID.rays()[0]
    elevation = np.degrees(np.arcsin(-rays[..., 1]))
    azimuth = np.degrees(np.arctan2(rays[..., 0], rays[..., 2]))
    segment = (wall > 0) & (np.abs(azimuth) < 70) & (np.abs(elevation) < 70)
    labels = np.where(segment, 0, 1).astype(np.int32)
    data = segment & (elevation > 45) & (np.abs(azimuth) < 20)
    depth = np.where(data, wall, 0.0).astype(np.float32)
    r_min = float(wall[data].min())
    kw = dict(margin=1, min_inliers=20, min_data_fraction=0.0, plain=np.ones(GRID.shape, bool), extent=1.25)
    fill, ok = segment_planes(depth, data, labels, GRID, hull_margin=0.1, **kw)
    assert ok[segment].all()
    filled = segment & (fill > 0)
    assert np.abs(fill[filled] / wall[filled] - 1).max() < 1e-4
    nearer = segment & (wall < r_min) & (wall >= r_min / 1.25) & (elevation < 30)  # below the data, outside the hull
    assert nearer.sum() > 50 and (fill[nearer] > 0).all()
    assert not _within_hull(rays[data], rays[nearer], 0.1).any()  # the hull alone would leave them open
    assert not (fill[segment & (wall < 0.99 * r_min / 1.25)] > 0).any()
    sides = segment & (np.abs(azimuth) > 45) & (wall > r_min)
    assert sides.sum() > 50 and not (fill[sides] > 0).any()


def test_nearest_edge_pixel_is_the_segments_own_boundary_and_wraps_the_seam():
    labels = np.zeros(GRID.shape, np.int32)
    labels[:, 100:110] = 1
    labels[:, :4] = 2
    w = GRID.width
    nearest = nearest_edge_pixel(labels, reach=8).reshape(GRID.shape)
    assert nearest[50, 95] == 50 * w + 99        # segment 0's own pixel beside segment 1
    assert nearest[50, 103] == 50 * w + 100      # inside segment 1: its left boundary (3 px) before its right (6 px)
    assert nearest[50, w - 3] == 50 * w + w - 1  # across the seam: column 0 is segment 2's
    assert nearest[50, 99] == 50 * w + 99        # an edge pixel is its own nearest
    # no edges at all: every pixel is its own
    np.testing.assert_array_equal(nearest_edge_pixel(np.zeros(GRID.shape, np.int32), 8), np.arange(GRID.height * w))


def _edge_biased_wall(width: int = 6):
    """A plain wall block (segment 1, rows 70-109, columns 90-169; the wall faces the block's centre, 3 m
    away) measured only along its rim, where each measured pixel carries the wall's range at the nearest
    point of the block's edge (a window matcher's edge disparity): the edge is farther than the pixels
    inside it."""
    wall = _plane_range(GRID.rays()[0][90, 130], 3.0)
    labels = np.zeros(GRID.shape, np.int32)
    labels[70:110, 90:170] = 1
    rim = (labels == 1) & ~np.pad(np.ones((40 - 2 * width, 80 - 2 * width), bool), ((70 + width, 18 + width),
                                                                                  (90 + width, 86 + width)))
    depth = np.zeros(GRID.shape, np.float32)
    for r, c in zip(*np.nonzero(rim)):
        # the block's edge rows and columns, nearest first (ties: any of them; they share that range)
        d = {(70, c): r - 70, (109, c): 109 - r, (r, 90): c - 90, (r, 169): 169 - c}
        depth[r, c] = wall[min(d, key=d.get)]
    return wall, labels, rim, depth


def test_a_plain_segments_rim_is_refit_on_its_edge_rays():
    wall, labels, rim, depth = _edge_biased_wall()
    inside = np.zeros(GRID.shape, bool)
    inside[80:100, 100:160] = True
    own, accepted = segment_planes(depth, rim, labels, GRID, min_inliers=50)
    fixed, accepted_fixed = segment_planes(depth, rim, labels, GRID, min_inliers=50, edge_rim=8)
    assert accepted[labels == 1].all() and accepted_fixed[labels == 1].all()
    biased = np.median(own[inside] / wall[inside]) - 1
    assert biased > 0.01, biased                  # on the pixels' own rays the plane lies behind the wall
    rel = np.abs(fixed[inside] / wall[inside] - 1)
    assert rel.max() < 1e-3, rel.max()             # on the edge's rays it is the wall
    # a textured segment: its matches are its own, and with `plain` its refit is left as it was
    image = np.full(GRID.shape + (3,), 90, np.uint8)
    image[labels == 1] = np.random.default_rng(0).integers(0, 255, ((labels == 1).sum(), 3), dtype=np.uint8)
    textured = plain_segments(image, labels)
    assert textured[labels == 0].all() and not textured[labels == 1].any()
    kept, _ = segment_planes(depth, rim, labels, GRID, min_inliers=50, edge_rim=8, plain=textured)
    np.testing.assert_array_equal(kept, own)


def test_plain_segments_tell_painted_walls_from_texture_under_noise_and_jpeg():
    rng = np.random.default_rng(1)
    labels = np.zeros(GRID.shape, np.int32)
    labels[:, 128:] = 1
    ramp = np.linspace(60, 120, GRID.width // 2)[None, :, None]          # a painted wall's slow shading
    image = np.concatenate([np.broadcast_to(ramp, (GRID.height, GRID.width // 2, 3)),
                            rng.uniform(40, 200, (GRID.height, GRID.width // 2, 3))], axis=1)
    image = np.clip(image + rng.normal(0, 2.5, image.shape), 0, 255).astype(np.uint8)  # capture mode's noise
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])
    image = cv2.imdecode(jpeg, cv2.IMREAD_UNCHANGED)
    plain = plain_segments(image, labels)
    assert plain[:, :128].all() and not plain[:, 128:].any()
    assert not plain_segments(image, labels, max_gradient=0.0).any()  # nothing is perfectly flat under noise
    with pytest.raises(ValueError, match="same size"):
        plain_segments(image, labels[:, :10])


def _occluded_wall(measure_all: bool = False):
    """A plain wall (segment 1) 6 m away with a near board (segment 2, 2.5 m) in front of it. The wall is
    measured along its top and left rims at its own range, and in a 6 px strip beside the board at the
    board's range (a window matcher's fattening); the board inside, at its own range."""
    wall = _plane_range(GRID.rays()[0][64, 128], 6.0)
    labels = np.zeros(GRID.shape, np.int32)
    labels[30:101, 80:181] = 1
    labels[40:91, 140:171] = 2
    depth = np.zeros(GRID.shape, np.float32)
    measured = np.zeros(GRID.shape, bool)
    own = np.zeros(GRID.shape, bool)
    own[30:40, 80:181] = own[30:101, 80:90] = True
    own &= labels == 1
    if measure_all:
        own = labels == 1
    depth[own], measured[own] = wall[own], True
    strip = np.zeros(GRID.shape, bool)
    strip[40:91, 134:140] = True
    depth[strip], measured[strip] = 2.5, True
    board = labels == 2
    depth[board], measured[board] = 2.5, True
    return depth, measured, labels, strip, own


def test_a_plain_walls_rim_at_the_range_of_the_board_in_front_is_found():
    depth, measured, labels, strip, own = _occluded_wall()
    found = occluded_rims(depth, measured, labels, GRID)
    assert found[strip].all()
    assert not found[own].any() and not found[labels == 2].any()  # the wall's own rims, the board itself
    assert found.sum() == strip.sum()


def test_rims_beside_a_far_segment_or_on_a_mostly_measured_segment_are_kept():
    depth, measured, labels, strip, own = _occluded_wall()
    sky = np.where(labels == 2, 1000.0, 0.0).astype(np.float32)  # the "board" sees far: its rim is not its own
    assert not occluded_rims(depth, measured, labels, GRID, sky).any()
    depth, measured, labels, strip, own = _occluded_wall(measure_all=True)  # a textured wall: its matches are its own
    assert not occluded_rims(depth, measured, labels, GRID).any()


def test_occluded_rims_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="grid"):
        occluded_rims(np.zeros((8, 16), np.float32), np.zeros((8, 16), bool), np.zeros((8, 16), np.int32), GRID)


def _box_room():
    """A box room around the camera (rig frame, y down): ceiling 1.2 m up, floor 1.5 m down, walls at x = -2 / +2.5
    and z = -3 / +2. Returns its range and labels (0 ceiling, 1 floor, 2-5 walls: every segment is one plane)."""
    return rooms.room(GRID, rooms.BOX_ROOM)


def _wall_planes(room, labels, walls=(2, 3, 4, 5)):
    """The walls' planes as segment_planes gives them (range at their pixels, accepted)."""
    keep = np.isin(labels, walls)
    return np.where(keep, room, 0.0).astype(np.float32), keep


def test_a_ceiling_measured_on_one_side_takes_its_plane_from_the_walls_it_meets():
    room, labels = _box_room()
    plane, accepted = _wall_planes(room, labels)
    # the ceiling measured over a patch by one wall only: too little and too one-sided for a plane of its own
    ceiling = labels == 0
    patch = ceiling & (np.arange(GRID.width)[None, :] < 8) & (np.arange(GRID.height)[:, None] > 20)
    patch &= segment_interior(labels, 3)
    assert 50 <= patch.sum() < 200
    depth = np.where(patch, room, 0.0).astype(np.float32)
    plain = np.ones(GRID.shape, bool)
    alone, alone_ok = segment_planes(depth, patch, labels, GRID)
    assert not alone_ok[ceiling].any()                   # below segment_planes' data floor
    fill, ok = neighbour_planes(depth, patch, labels, GRID, plane, accepted, plain)
    assert ok[ceiling].all()
    rel = np.abs(fill[ceiling] / room[ceiling] - 1)
    assert rel.max() < 5e-3, rel.max()  # the walls' planes are read between pixels 1.4 degrees apart
    np.testing.assert_array_equal(fill[~ceiling], plane[~ceiling])   # the walls' planes are as they were
    assert not ok[labels == 1].any()                     # the floor has no data of its own: left alone
    # a segment that is not plain, or whose own data lie 30 % behind every neighbour's edge, is left alone
    textured, t_ok = neighbour_planes(depth, patch, labels, GRID, plane, accepted, ~ceiling)
    assert not t_ok[ceiling].any() and (textured[ceiling] == 0).all()
    _, far_ok = neighbour_planes(depth * 1.3, patch, labels, GRID, plane, accepted, plain)
    assert not far_ok[ceiling].any()
    # own data scattered by up to 12 % (a plain surface's matches): fewer than 60 % lie within 5 % of the plane,
    # more within 10 % (own_tolerance), so they support it; the plane is the walls'
    scatter = depth * np.random.default_rng(5).uniform(0.88, 1.12, GRID.shape).astype(np.float32)
    noisy, noisy_ok = neighbour_planes(scatter, patch, labels, GRID, plane, accepted, plain)
    assert noisy_ok[ceiling].all() and np.abs(noisy[ceiling] / room[ceiling] - 1).max() < 1e-2
    _, strict_ok = neighbour_planes(scatter, patch, labels, GRID, plane, accepted, plain, own_tolerance=0.05)
    assert not strict_ok[ceiling].any()


def test_a_neighbour_plane_its_own_creases_contradict_is_refused():
    """The walls' planes 0.72x too near, the ceiling's interior patch with them, but its matches along its
    creases (its rim) at the truth: the plane the walls give it is not the ceiling's."""
    room, labels = _box_room()
    plane, accepted = _wall_planes(room, labels)
    wrong = np.where(accepted, 0.72 * plane, 0.0).astype(np.float32)
    ceiling = labels == 0
    patch = ceiling & (np.arange(GRID.width)[None, :] < 8) & (np.arange(GRID.height)[:, None] > 20)
    patch &= segment_interior(labels, 3)
    rim = ceiling & ~segment_interior(labels, 3) & (np.arange(GRID.width)[None, :] % 2 == 0)
    edge_range = room.ravel()[nearest_edge_pixel(labels, 3)].reshape(GRID.shape)
    depth = np.where(patch, 0.72 * room, np.where(rim, edge_range, 0.0)).astype(np.float32)
    measured = depth > 0
    plain = np.ones(GRID.shape, bool)
    assert rim.sum() >= 50
    _, ok = neighbour_planes(depth, measured, labels, GRID, wrong, accepted, plain)
    assert not ok[ceiling].any()
    # control: without the check it takes the walls' wrong plane
    fill, ok = neighbour_planes(depth, measured, labels, GRID, wrong, accepted, plain, min_rim_fit=0.0)
    assert ok[ceiling].all() and np.median(fill[ceiling] / room[ceiling]) < 0.75


def test_support_along_one_edge_does_not_fix_a_plane():
    room, labels = _box_room()
    ceiling = labels == 0
    # one wall with a plane, the ceiling measured in a strip along that wall's edge: the plane could turn about it
    wall = 4
    plane, accepted = _wall_planes(room, labels, walls=(wall,))
    near_wall = cv2.dilate((labels == wall).astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    strip = ceiling & near_wall & segment_interior(labels, 3)
    assert strip.sum() >= 50
    depth = np.where(strip, room, 0.0).astype(np.float32)
    _, ok = neighbour_planes(depth, strip, labels, GRID, plane, accepted, np.ones(GRID.shape, bool))
    assert not ok[ceiling].any()
    # without the hull rule, RANSAC's rival test alone refuses it: planes turned about the edge score as well
    _, rival_ok = neighbour_planes(depth, strip, labels, GRID, plane, accepted, np.ones(GRID.shape, bool),
                                   min_hull_share=0.0)
    assert not rival_ok[ceiling].any()
    # control: without either rule it is taken, and turned about the edge by more than 1 % across the room
    loose, loose_ok = neighbour_planes(depth, strip, labels, GRID, plane, accepted, np.ones(GRID.shape, bool),
                                       min_hull_share=0.0, max_rival=0.0)
    assert loose_ok[ceiling].all() and np.abs(loose[ceiling] / room[ceiling] - 1).max() > 0.01
    # with every wall's edge the same strip is enough
    plane, accepted = _wall_planes(room, labels)
    fill, ok = neighbour_planes(depth, strip, labels, GRID, plane, accepted, np.ones(GRID.shape, bool))
    assert ok[ceiling].all() and np.abs(fill[ceiling] / room[ceiling] - 1).max() < 5e-3


def test_segment_edges_pair_neighbours_both_ways_across_the_seam():
    labels = np.zeros((4, 6), np.int32)
    labels[:, 0] = 1
    edges = segment_edges(labels)
    flat = labels.ravel()
    assert (flat[edges[:, 0]] != flat[edges[:, 1]]).all()
    # column 0 meets column 1 and, across the seam, column 5: 4 rows x 2 sides, both orders
    assert len(edges) == 16
    assert {(int(p) % 6, int(q) % 6) for p, q in edges} == {(0, 1), (1, 0), (0, 5), (5, 0)}


def test_neighbour_planes_rejects_mismatched_shapes():
    room, labels = _box_room()
    plane, accepted = _wall_planes(room, labels)
    with pytest.raises(ValueError, match="grid"):
        neighbour_planes(room[:-1], labels[:-1] >= 0, labels[:-1], GRID, plane, accepted, accepted)


def test_a_segments_plane_does_not_depend_on_the_segments_before_it():
    """RANSAC's draws are seeded per segment: the floor's plane (segment 1) comes out bit for bit the same whether
    or not segment 0 (a wall, before it in the pass) has data, though both are noisy and have outliers."""
    floor, wall = _plane_range([0, 1, 0], 1.5), _plane_range([0, 0, 1], 3.0)
    labels = np.where(floor > 0, 1, 0).astype(np.int32)
    rng = np.random.default_rng(7)
    noise = np.exp(rng.normal(0, 0.03, GRID.shape)) * np.where(rng.random(GRID.shape) < 0.2, 1.5, 1.0)
    data = rng.random(GRID.shape) < 0.2
    depth = np.where(data, np.where(labels == 1, floor, wall) * noise, 0.0).astype(np.float32)
    wall_part = (labels == 0) & (wall > 0)
    depth = np.where((labels == 0) & ~wall_part, 0.0, depth).astype(np.float32)
    both, ok_both = segment_planes(depth, depth > 0, labels, GRID, min_inlier_fraction=0.5)
    alone_depth = np.where(labels == 1, depth, 0.0).astype(np.float32)
    alone, ok_alone = segment_planes(alone_depth, alone_depth > 0, labels, GRID, min_inlier_fraction=0.5)
    assert ok_both[labels == 0].all() and not ok_alone[labels == 0].any()  # the wall took a plane in one run only
    assert ok_both[labels == 1].all()
    np.testing.assert_array_equal(both[labels == 1], alone[labels == 1])
    assert np.median(np.abs(both[labels == 1] / floor[labels == 1] - 1)) < 0.02
