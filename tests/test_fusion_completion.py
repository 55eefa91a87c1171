"""Completion of a range map: planes are filled exactly (the floor to the horizon, across the seam), edges of
the guide stop a fill, a fit within segments stops at their edges where the image has none, lone outliers leave
the data, cross-checking counts agreeing pairs, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.fusion.completion import (complete_range, complete_within_segments, cross_checked, pairs_covering,
                                       seen_by_another_camera)
from mcpdepth.geometry.erp import ERP

GRID = ERP(64, 128)


def _plane_range(normal, distance: float) -> np.ndarray:
    """Range of the plane ``n . X = d`` along every ray of GRID (0 where the ray does not reach it)."""
    rays = GRID.rays()[0]
    n = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    cos = rays @ n
    return np.where(cos > 1e-3, distance / np.where(cos > 1e-3, cos, 1.0), 0.0).astype(np.float32)


def _floor_and_wall():
    """The floor 1.5 m below (y down in the camera frame) and a wall 3 m ahead (+z), the nearer of the two."""
    floor, wall = _plane_range([0, 1, 0], 1.5), _plane_range([0, 0, 1], 3.0)
    both = np.where((floor > 0) & ((wall <= 0) | (floor < wall)), floor, wall)
    return both, floor, wall


def _gray(value: int) -> np.ndarray:
    return np.full(GRID.shape, value, np.uint8)


def test_a_hole_in_a_plane_is_filled_as_the_plane():
    floor = _plane_range([0, 1, 0], 1.5)
    known = floor > 0
    hole = np.zeros(GRID.shape, bool)
    hole[44:56, 30:70] = True  # toward the horizon range grows fast: a smoother of range would sag
    depth = np.where(hole, 0.0, floor).astype(np.float32)
    fit, support = complete_range(depth, known.astype(np.float32), _gray(128), GRID)
    rel = np.abs(fit[hole & known] - floor[hole & known]) / floor[hole & known]
    assert rel.max() < 0.01, rel.max()
    assert (support[hole & known] > 0).all()


def test_the_seam_is_filled_like_the_middle():
    floor = _plane_range([0, 1, 0], 1.5)
    errs = []
    for cols in (np.r_[120:128, 0:8], np.r_[56:72]):
        hole = np.zeros(GRID.shape, bool)
        hole[44:56][:, cols] = True
        depth = np.where(hole, 0.0, floor).astype(np.float32)
        fit, _ = complete_range(depth, (depth > 0).astype(np.float32), _gray(128), GRID)
        m = hole & (floor > 0)
        errs.append(float((np.abs(fit[m] - floor[m]) / floor[m]).max()))
    assert errs[0] < 0.01 and errs[1] < 0.01, errs


def test_a_colour_edge_keeps_the_fill_on_its_own_surface():
    both, floor, wall = _floor_and_wall()
    on_wall = (both == wall) & (wall > 0)
    guide = np.where(on_wall, 200, 60).astype(np.uint8)  # the wall painted lighter than the floor
    hole = np.zeros(GRID.shape, bool)
    hole[34:46, 52:76] = True  # across the floor-wall line, in front
    depth = np.where(hole | (both <= 0), 0.0, both).astype(np.float32)
    weight = (depth > 0).astype(np.float32)
    m = hole & (both > 0)
    err = {}
    for name, g in (("edges", guide), ("flat", _gray(128))):
        fit, _ = complete_range(depth, weight, g, GRID)
        err[name] = float(np.median(np.abs(fit[m] - both[m]) / both[m]))
    assert err["edges"] < 0.02 and err["edges"] < 0.5 * err["flat"], err


def test_a_fit_within_segments_takes_no_range_across_an_edge_the_image_lacks():
    both, floor, wall = _floor_and_wall()
    on_wall = (both == wall) & (wall > 0)
    labels = on_wall.astype(np.int32)  # the wall and the floor as two segments, in one colour in the image
    # the wall's middle within 4.5 m (the floor line, not the grazing rays above), where the floor's data leak in
    hole = on_wall & (np.abs(np.arange(GRID.width) - 64)[None, :] < 12) & (wall < 4.5)
    depth = np.where(hole | (both <= 0), 0.0, both).astype(np.float32)
    weight = (depth > 0).astype(np.float32)
    own = complete_within_segments(depth, weight, labels, GRID)
    flat, _ = complete_range(depth, weight, _gray(128), GRID)
    err_own = float(np.median(np.abs(own[hole] - wall[hole]) / wall[hole]))
    err_flat = float(np.median(np.abs(flat[hole] - wall[hole]) / wall[hole]))
    assert (own[hole] > 0).all() and err_own < 0.02 and err_own < 0.5 * err_flat, (err_own, err_flat)
    # a segment with no data of its own gets nothing, though its neighbour has data right beside it
    bare = np.where(on_wall, 0.0, depth).astype(np.float32)
    assert not complete_within_segments(bare, (bare > 0).astype(np.float32), labels, GRID)[on_wall].any()


def test_a_fit_within_segments_is_a_plane_at_half_size():
    floor = _plane_range([0, 1, 0], 1.5)
    hole = np.zeros(GRID.shape, bool)
    hole[40:52, 30:70] = True
    depth = np.where(hole, 0.0, floor).astype(np.float32)
    own = complete_within_segments(depth, (depth > 0).astype(np.float32), np.zeros(GRID.shape, np.int32), GRID)
    m = hole & (floor > 0)
    rel = np.abs(own[m] - floor[m]) / floor[m]
    # each 2 x 2 block's plane is read on each of its pixels' own rays: a plane stays a plane (0.1 % here)
    assert (own[m] > 0).all() and np.median(rel) < 0.005 and rel.max() < 0.01, (np.median(rel), rel.max())


def test_a_fit_within_segments_rejects_bad_inputs():
    ones = np.ones(GRID.shape, np.float32)
    with pytest.raises(ValueError, match="grid"):
        complete_within_segments(ones[:-2], ones[:-2], np.zeros((62, 128), np.int32), GRID)
    with pytest.raises(ValueError, match="scale"):
        complete_within_segments(ones, ones, np.zeros(GRID.shape, np.int32), GRID, scale=3)


def test_lone_outliers_leave_the_data():
    floor = _plane_range([0, 1, 0], 1.5)
    depth = floor.copy()
    rng = np.random.default_rng(0)
    rows, cols = np.nonzero(floor > 0)
    pick = rng.choice(len(rows), len(rows) // 50, replace=False)
    depth[rows[pick], cols[pick]] *= 3.0  # 2 % of the pixels three times too far
    ok = floor > 0
    good = np.ones(len(rows), bool)
    good[pick] = False
    fits = {}
    for it in (0, 1):
        fit, _ = complete_range(depth, ok.astype(np.float32), _gray(128), GRID, iterations=it)
        fits[it] = float(np.median(np.abs(fit[rows[good], cols[good]] - floor[rows[good], cols[good]])
                                   / floor[rows[good], cols[good]]))
    assert fits[1] < 0.005 and fits[1] < 0.5 * fits[0], fits


def test_nothing_known_gives_nothing():
    fit, support = complete_range(np.zeros(GRID.shape, np.float32), np.zeros(GRID.shape, np.float32), _gray(0), GRID)
    assert (fit == 0).all() and (support == 0).all()


def test_cross_checked_counts_pairs_within_the_tolerance():
    fused = np.array([[2.0, 2.0, 0.0]], np.float32)
    ranges = np.array([[[2.0, 2.3, 2.0]], [[2.19, 0.0, 2.0]], [[1.81, 2.19, 0.0]]], np.float32)
    np.testing.assert_array_equal(cross_checked(ranges, fused, rel_tolerance=0.1), [[3, 1, 0]])


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(depth=np.zeros((8, 16), np.float32)), ValueError, "grid"),
    (dict(image=np.zeros(GRID.shape, np.float32)), TypeError, "uint8"),
    (dict(smoothness=0.0), ValueError, "smoothness"),
])
def test_bad_inputs(kwargs, error, match):
    args = dict(depth=np.ones(GRID.shape, np.float32), weight=np.ones(GRID.shape, np.float32), image=_gray(1), grid=GRID)
    args.update(kwargs)
    with pytest.raises(error, match=match):
        complete_range(**args)


def test_cross_checked_shape_error():
    with pytest.raises(ValueError, match="N, H, W"):
        cross_checked(np.ones((4, 4)), np.ones((4, 4)))


def _direction_pixels(direction, degrees: float) -> np.ndarray:
    rays = GRID.rays()[0]
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    return rays @ d > np.cos(np.radians(degrees))


def _pixel(direction) -> tuple[int, int]:
    u, v, _ = GRID.ray_to_pixel(np.asarray(direction, np.float64))
    return min(int(np.rint(v)), GRID.height - 1), int(np.rint(u)) % GRID.width


def test_a_near_object_hides_the_wall_behind_it_from_the_other_camera():
    from mcpdepth.rig import make_rig

    rig = make_rig({"a": (0, 0, 0), "b": (1.0, 0, 0)})
    depth = np.full(GRID.shape, 3.0, np.float32)  # a room of radius 3 m around the reference
    depth[_direction_pixels([0.6, 0, 0.8], 10)] = 1.0  # an object 1 m away, between the wall ahead and b
    seen = seen_by_another_camera(depth, GRID, rig.reference_camera, [rig.camera("b").position])
    assert not seen[_pixel([0, 0, 1])]  # the wall ahead: b's view of it passes through the object
    assert seen[_pixel([0, 0, -1])] and seen[_pixel([0, -1, 0])]  # behind and below: nothing in between
    assert seen[_pixel([0.6, 0, 0.8])]  # the object itself
    # with no object, b sees the whole room
    assert seen_by_another_camera(np.full(GRID.shape, 3.0, np.float32), GRID, rig.reference_camera,
                                  [rig.camera("b").position]).all()


def test_a_pair_resolves_nothing_along_its_baseline_and_nothing_too_far():
    from mcpdepth.rig import make_rig

    rig = make_rig({"a": (0, 0, 0), "b": (0.3, 0, 0)})
    pairs = rig.pairs()
    shapes = {c.name: GRID.shape for c in rig.cameras}  # 360° cameras: only the pair geometry can refuse

    def covered(depth):
        return pairs_covering(depth, GRID, rig.reference_camera, pairs, shapes, pair_height=1024, min_disparity=1.0) > 0

    ok = covered(np.full(GRID.shape, 3.0, np.float32))
    assert ok[_pixel([0, 0, 1])] and ok[_pixel([0, 1, 0])]  # 3 m off the baseline: 16 px of disparity
    assert not ok[_pixel([1, 0, 0])] and not ok[_pixel([-1, 0, 0])]  # on the baseline's line
    assert not covered(np.full(GRID.shape, 100.0, np.float32)).any()  # R B / rho = 0.5 px < 1
