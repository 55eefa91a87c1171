"""Pinhole filling of the fused range map: single unknown pixels take their neighbours' median, big holes stay."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mcpdepth.pipeline import drop_isolated_outliers, fill_small_holes


def test_pinholes_are_filled_with_the_neighbour_median_and_big_holes_stay():
    depth = np.tile(np.linspace(1.0, 2.0, 16, dtype=np.float32), (8, 1))
    conf = np.full_like(depth, 0.8)
    depth[3, 5] = 0.0  # a pinhole on a ramp: the median of its neighbours is the ramp value
    depth[4:7, 10:13] = 0.0  # a 3x3 hole: no pixel of it has 8 known neighbours
    out, c = fill_small_holes(depth, conf, min_neighbours=8)
    expected = np.linspace(1.0, 2.0, 16, dtype=np.float32)[5]
    assert out[3, 5] == pytest.approx(expected, rel=1e-6)
    assert c[3, 5] == pytest.approx(0.8)
    assert (out[4:7, 10:13] == 0).all()
    keep = depth > 0
    assert np.array_equal(out[keep], depth[keep]) and np.array_equal(c[keep], conf[keep])


def test_columns_wrap_and_rows_do_not():
    depth = np.full((4, 6), 3.0, np.float32)
    depth[1, 0] = 0.0  # its left neighbours are in the last column (ERP wraps)
    depth[0, 2] = 0.0  # top row: only 5 neighbours exist
    out, c = fill_small_holes(depth, np.ones_like(depth), min_neighbours=8)
    assert out[1, 0] == pytest.approx(3.0) and out[0, 2] == 0.0
    out_np, _ = fill_small_holes(depth, np.ones_like(depth), min_neighbours=8, periodic_columns=False)
    assert out_np[1, 0] == 0.0
    out5, c5 = fill_small_holes(depth, np.ones_like(depth), min_neighbours=5)
    assert out5[0, 2] == pytest.approx(3.0) and c5[0, 2] == pytest.approx(5 / 8)
    with pytest.raises(ValueError):
        fill_small_holes(depth, depth, min_neighbours=0)


def test_isolated_outliers_are_dropped_only_when_unsure():
    depth = np.full((9, 12), 2.0, np.float32)
    depth[4, 6] = 30.0  # a lone far match on a wall
    depth[2, 2] = 0.5  # a lone near one, but confident
    conf = np.full_like(depth, 0.3)
    conf[2, 2] = 0.9
    out, c = drop_isolated_outliers(depth, conf, ratio=2.0, max_confidence=0.5)
    assert out[4, 6] == 0.0 and c[4, 6] == 0.0
    assert out[2, 2] == pytest.approx(0.5)
    untouched = np.ones_like(depth, bool)
    untouched[4, 6] = False
    assert np.array_equal(out[untouched], depth[untouched])
    # a factor just inside the ratio stays
    depth[4, 6] = 3.9
    out, _ = drop_isolated_outliers(depth, conf, ratio=2.0)
    assert out[4, 6] == pytest.approx(3.9)


def test_isolated_outliers_ignore_holes_and_wrap_columns():
    depth = np.zeros((7, 10), np.float32)
    depth[3, 0], depth[3, 9], depth[2, 9], depth[4, 9] = 9.0, 1.0, 1.0, 1.0  # column 1 is empty
    conf = np.full_like(depth, 0.1)
    out, _ = drop_isolated_outliers(depth, conf)  # its only neighbours, across the seam in column 9, say 1 m
    assert out[3, 0] == 0.0
    out_np, _ = drop_isolated_outliers(depth, conf, periodic_columns=False)
    assert out_np[3, 0] == pytest.approx(9.0)  # without the wrap it has no neighbour to disagree with
    lone = np.zeros((5, 5), np.float32)
    lone[2, 2] = 7.0  # nothing known around it: nothing to disagree with
    out, _ = drop_isolated_outliers(lone, np.zeros_like(lone))
    assert out[2, 2] == pytest.approx(7.0)
    with pytest.raises(ValueError):
        drop_isolated_outliers(lone, lone, ratio=1.0)


def test_completion_keeps_measured_pixels_and_marks_the_rest_inferred():
    from mcpdepth.geometry.erp import ERP
    from mcpdepth.geometry.erp import erp_angular_distance
    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    grid = ERP(64, 128)
    down = grid.rays()[0][..., 1]
    truth = np.where(down > 0.3, 1.5 / np.maximum(down, 0.3), 0.0).astype(np.float32)  # the floor, 1.5 m below
    pairs = np.stack([truth, truth * 1.01, np.zeros_like(truth)])
    pairs[:, 48:54, 40:50] = 0.0  # a hole no pair saw
    pairs[1, 50:54, 0:6] = 0.0  # a patch only one pair saw, and wrongly
    pairs[0, 50:54, 0:6] = 3.5
    fused = np.where(pairs[0] > 0, pairs[0], 0.0).astype(np.float32)
    conf = np.where(fused > 0, 0.9, 0.0).astype(np.float32)
    # no edge band: at 64 rows the floor near its cut changes range by > 15 % in 2 px (a "jump"), see below;
    # no plane snap: measured pixels keep their range exactly (the snap moves them onto the floor's plane, below)
    config = PipelineConfig(edge_band=0, plane_snap=0.0)
    image = np.full(grid.shape + (3,), 100, np.uint8)
    snapped, _, snapped_measured = complete_prediction(fused, conf, pairs, image, grid,
                                                       dataclasses.replace(config, plane_snap=0.1,
                                                                           plane_snap_min_height=0))
    out, out_conf, measured = complete_prediction(fused, conf, pairs, image, grid, config)
    np.testing.assert_array_equal(snapped_measured, measured)
    assert np.abs(snapped[measured] / truth[measured] - 1).max() < 1e-3
    assert measured[truth > 0].mean() > 0.9 and not measured[truth == 0].any()
    assert not measured[50:54, 0:6].any() and not measured[48:54, 40:50].any()
    np.testing.assert_array_equal(out[measured], fused[measured])
    np.testing.assert_array_equal(out_conf[measured], conf[measured])
    # the hole and the lone wrong patch take the floor's range, with a capped confidence
    filled = ~measured & (truth > 0)
    assert np.abs(out[filled] / truth[filled] - 1).max() < 0.02
    assert (out_conf[filled] > 0).all() and out_conf[~measured].max() <= config.inferred_confidence
    # one pair: nothing to cross-check, so every match is measured; holes are filled only near matches
    solo = dataclasses.replace(config, single_pair_gap_deg=0.0)
    one, one_conf, one_measured = complete_prediction(fused, conf, pairs[:1], image, grid, solo)
    np.testing.assert_array_equal(one, fused)
    np.testing.assert_array_equal(one_measured, fused > 0)
    hole = np.zeros_like(truth, bool)
    hole[48:54, 40:50] = True  # 6 x 10 px of 2.8° each
    wide = dataclasses.replace(config, single_pair_gap_deg=15.0)
    near, near_conf, near_measured = complete_prediction(fused, conf, pairs[:1], image, grid, wide)
    np.testing.assert_array_equal(near_measured, fused > 0)
    np.testing.assert_array_equal(near[fused > 0], fused[fused > 0])
    assert (near[hole] > 0).all() and np.abs(near[hole] / truth[hole] - 1).max() < 0.02
    assert near_conf[hole].max() <= config.inferred_confidence
    angle = erp_angular_distance(fused > 0)
    assert not (near[angle > 15.0] > 0).any()  # nothing farther from every match than the gap is filled
    # the default 3° on a segment that is not plain (its matches could have been better): the rim only
    textured = dataclasses.replace(config, plane_plain_gradient=-1.0)
    rim, _, _ = complete_prediction(fused, conf, pairs[:1], image, grid, textured)
    reach = angle <= config.single_pair_gap_deg
    assert (rim[hole] > 0).any() and not (rim[hole & ~reach] > 0).any() and not (rim[~reach] > 0).any()
    # a plain segment (the painted floor): its plane fills the whole hole, and exactly
    painted, _, painted_measured = complete_prediction(fused, conf, pairs[:1], image, grid, config)
    np.testing.assert_array_equal(painted_measured, fused > 0)
    assert (painted[hole] > 0).all() and np.abs(painted[hole] / truth[hole] - 1).max() < 1e-3
    assert not (painted[angle > config.max_gap_deg] > 0).any()


def test_near_range_jump_flags_a_band_on_both_sides_of_a_step_and_wraps_the_seam():
    from mcpdepth.pipeline import near_range_jump

    depth = np.full((20, 60), 2.0, np.float32)
    depth[:, 30:] = 4.0                      # steps at column 30 and, across the seam, at column 0
    depth[:, 45:50] = 0.0                    # unknown pixels are never flagged, and do not make a jump
    band = near_range_jump(depth, 2, 1.15)
    cols = np.flatnonzero(band.all(axis=0))
    np.testing.assert_array_equal(cols, [0, 1, 28, 29, 30, 31, 58, 59])
    assert not band[:, ~np.isin(np.arange(60), cols)].any()
    assert not near_range_jump(depth, 2, 2.5).any()    # a 2x step is no jump at ratio 2.5
    assert not near_range_jump(np.zeros((5, 8), np.float32), 1, 1.1).any()


def test_completion_replaces_a_fattened_edge_with_the_surface_behind_it():
    """Both pairs put a box's range 2 px past its edge onto the wall (SGBM's windows straddle the edge, so the
    pairs agree): as measured pixels they keep it; within ``edge_band`` of the jump they are weak, and the
    completion, guided by the image, gives them the wall's range. Where it has nothing, a weak match stays."""
    from mcpdepth.geometry.erp import ERP
    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    grid = ERP(64, 128)
    truth = np.full(grid.shape, 3.0, np.float32)
    truth[20:44, 50:70] = 1.0                                     # a box in front of the wall
    image = np.full(grid.shape + (3,), 90, np.uint8)
    image[20:44, 50:70] = (200, 40, 40)
    fat = truth.copy()
    fat[20:44, 70:72] = 1.0                                       # the box's range leaks onto the wall
    pairs = np.stack([fat, fat * 1.005])
    conf = np.full(grid.shape, 0.9, np.float32)
    plain, _, measured = complete_prediction(fat, conf, pairs, image, grid,
                                             PipelineConfig(segment_planes=False, edge_band=0))
    assert measured[20:44, 70:72].all() and np.allclose(plain[20:44, 70:72], 1.0)
    config = PipelineConfig(segment_planes=False, edge_band=2, edge_min_height=0)  # a 64-row grid
    out, out_conf, measured = complete_prediction(fat, conf, pairs, image, grid, config)
    leak = np.zeros(grid.shape, bool)
    leak[22:42, 70:72] = True
    assert not measured[leak].any() and (out_conf[leak] <= config.inferred_confidence).all()
    assert np.abs(out[leak] / truth[leak] - 1).max() < 0.1       # the wall again, not the box
    inner = np.zeros(grid.shape, bool)
    inner[24:40, 54:66] = True
    assert measured[inner].all() and np.allclose(out[inner], fat[inner])  # away from the edge: untouched
    assert (out > 0).all()                                        # nothing left empty by the band


def test_the_edge_band_is_off_on_coarse_grids_and_weak_pixels_still_anchor_the_fills():
    """At 64 rows (under ``edge_min_height``) the band does nothing; with it forced on, the fills next to weak
    pixels are kept as without it (the gap test counts weak pixels as anchors)."""
    from mcpdepth.geometry.erp import ERP
    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    grid = ERP(64, 128)
    truth = np.full(grid.shape, 3.0, np.float32)
    truth[20:44, 50:70] = 1.0
    image = np.full(grid.shape + (3,), 90, np.uint8)
    image[20:44, 50:70] = (200, 40, 40)
    pairs = np.stack([truth, truth * 1.005])
    conf = np.full(grid.shape, 0.9, np.float32)
    off, _, m_off = complete_prediction(truth, conf, pairs, image, grid, PipelineConfig(segment_planes=False, edge_band=0))
    coarse, _, m_coarse = complete_prediction(truth, conf, pairs, image, grid, PipelineConfig(segment_planes=False))
    np.testing.assert_array_equal(coarse, off)
    np.testing.assert_array_equal(m_coarse, m_off)
    forced, _, m_forced = complete_prediction(truth, conf, pairs, image, grid,
                                              PipelineConfig(segment_planes=False, edge_min_height=0))
    assert (m_off & ~m_forced).any() and (forced > 0).all()


def _old_erp_gap(measured: np.ndarray) -> np.ndarray:
    """The earlier gap measure: ERP pixel distance in degrees of latitude, columns wrapping."""
    import cv2

    h, w = measured.shape
    m = np.concatenate([measured[:, -w // 2:], measured, measured[:, :w // 2]], axis=1)
    return cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5)[:, w // 2:w // 2 + w] * (180.0 / h)


def test_the_gap_limit_is_an_angle_on_the_sphere_so_a_ceiling_is_filled_across_the_zenith():
    """A ceiling measured only on one side of the zenith: the pixels just across the pole are a few degrees
    from the measurements on the sphere but half the image width away in the ERP. The gap limit measures the
    angle, so they are filled (with the ceiling's range); pixels far from every measurement still are not."""
    from mcpdepth.geometry.erp import ERP
    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    grid = ERP(64, 128)
    up = -grid.rays()[0][..., 1]
    truth = np.where(up > 0.2, 2.5 / np.maximum(up, 0.2), 0.0).astype(np.float32)  # a ceiling 2.5 m up
    seen = np.zeros(grid.shape, bool)
    seen[0:12, 0:40] = True                                     # measured around longitudes -180..-67 degrees
    fused = np.where(seen, truth, 0.0).astype(np.float32)
    pairs = np.stack([fused, fused * 1.005])
    conf = np.where(seen, 0.9, 0.0).astype(np.float32)
    image = np.full(grid.shape + (3,), 120, np.uint8)
    config = PipelineConfig(segment_planes=False, edge_band=0, max_gap_deg=20.0)
    out, _, measured = complete_prediction(fused, conf, pairs, image, grid, config)
    across = np.zeros(grid.shape, bool)
    across[0:3, 96:104] = True           # within 8.5 degrees of the zenith, 24-32 columns (34-45 degrees) away
    assert not measured[across].any()
    assert (_old_erp_gap(measured)[across] > config.max_gap_deg).all()  # what the ERP pixel distance said
    assert (out[across] > 0).all() and np.abs(out[across] / truth[across] - 1).max() < 0.05
    far = np.zeros(grid.shape, bool)
    far[22:26, 10:30] = True                                     # 28-39 degrees below the measured rows
    assert (out[far] == 0).all()
    # it is the gap limit that leaves them empty (they lie 1.9-2.7x farther than any measurement, so the
    # fill_extent limit is off for this control)
    wide, _, _ = complete_prediction(fused, conf, pairs, image, grid, PipelineConfig(segment_planes=False, edge_band=0,
                                                                                     max_gap_deg=90.0, fill_extent=0.0))
    assert (wide[far] > 0).all()


def test_a_plain_walls_strip_at_the_range_of_the_board_in_front_is_given_the_walls_range():
    """The wall of ``test_fusion_planes._occluded_wall``, matched by two agreeing pairs: its strip at the
    board's range is measured without ``rim_front`` and keeps that range; with it, the strip is inferred, from
    the wall's own rims (its segment's plane). The strip's last pixels beside the board fall into the thin
    segments the segmentation cuts along the edge, and stay measured."""
    from mcpdepth.pipeline import PipelineConfig, complete_prediction
    from test_fusion_planes import GRID, _occluded_wall, _plane_range  # a sibling module (tests/ is on the path)

    depth, _, labels, strip, _ = _occluded_wall()
    wall = _plane_range(GRID.rays()[0][64, 128], 6.0)
    image = np.full(GRID.shape + (3,), 200, np.uint8)
    image[labels == 1] = (120, 120, 120)
    image[labels == 2] = (40, 90, 40)
    pairs = np.stack([depth, depth * 1.005])
    conf = np.where(depth > 0, 0.9, 0.0).astype(np.float32)
    inner = strip & (np.arange(GRID.width) < 138)[None, :]  # the strip's 4 columns away from the board
    inner[40:45] = inner[86:91] = False  # its ends touch the wall's top rim and the board's corner
    # the wall's rims are measured exactly on their own rays, not at their edge's range as SGBM measures a
    # plain wall: the plane's edge refit (plane_edge_rim) would move them, so it is off here
    exact = PipelineConfig(plane_edge_rim=0)
    kept, _, measured = complete_prediction(depth, conf, pairs, image, GRID, dataclasses.replace(exact, rim_front=0.0))
    assert measured[inner].all() and np.allclose(kept[inner], 2.5)
    out, out_conf, measured = complete_prediction(depth, conf, pairs, image, GRID, exact)
    assert not measured[inner].any() and (out_conf[inner] <= PipelineConfig().inferred_confidence).all()
    assert np.abs(out[inner] / wall[inner] - 1).max() < 0.05


def test_measured_pixels_near_their_segments_plane_take_its_range_and_the_rest_keep_theirs():
    """A plain wall block 3 m away measured everywhere with ±2 % noise (two agreeing pairs), a patch of it measured
    at 0.6x (something in front) and a strip at 0.8x (a plain surface's wrong guesses): with ``plane_snap`` the
    wall's measured pixels take the plane through them, within 0.5 % of the truth, and so does the strip, inside the
    plain segment's wider ``plane_snap_plain``; the patch keeps its range, as does every pixel with the snap off
    or on a grid coarser than ``plane_snap_min_height``. (The segmentation cuts thin segments along the block's
    edge, too small for a plane of their own: only the block's main segment is checked.) A one-pair rig's matches
    snap as well, on a segment that is not plain too, whose plane fills nothing there, with the narrower
    tolerance: the strip keeps its range."""
    from mcpdepth.pipeline import PipelineConfig, complete_prediction, segment_image
    from test_fusion_planes import GRID, _plane_range  # a sibling module (tests/ is on the path)

    wall = _plane_range(GRID.rays()[0][90, 130], 3.0)
    block = np.zeros(GRID.shape, bool)
    block[70:110, 90:170] = True
    noise = np.random.default_rng(0).uniform(-0.02, 0.02, GRID.shape)
    depth = np.where(block, wall * (1 + noise), 0.0).astype(np.float32)
    patch = np.zeros(GRID.shape, bool)
    patch[80:92, 100:112] = True
    strip = np.zeros(GRID.shape, bool)
    strip[96:100, 120:160] = True
    depth[patch] = 0.6 * wall[patch]
    depth[strip] = 0.8 * wall[strip]
    image = np.full(GRID.shape + (3,), 200, np.uint8)
    image[block] = (120, 120, 120)
    pairs = np.stack([depth, depth * 1.001])
    conf = np.where(depth > 0, 0.9, 0.0).astype(np.float32)
    base = PipelineConfig(edge_band=0, plane_edge_rim=0, plane_snap_min_height=0)
    for config in (dataclasses.replace(base, plane_snap=0.0), dataclasses.replace(base, plane_snap_min_height=129)):
        off, _, measured = complete_prediction(depth, conf, pairs, image, GRID, config)  # off, or a coarse grid
        assert measured[block].all()
        np.testing.assert_array_equal(off[block], depth[block])
    out, _, measured = complete_prediction(depth, conf, pairs, image, GRID, base)
    assert measured[block].all()
    labels = segment_image(image)
    main = labels == labels[90, 130]
    on_wall = main & ~patch & ~strip
    assert on_wall.sum() > 0.7 * block.sum() and (main & strip).sum() > 0.8 * strip.sum()
    assert np.abs(out[on_wall] / wall[on_wall] - 1).max() < 0.005
    assert np.abs(depth[on_wall] / wall[on_wall] - 1).mean() > 0.008  # the noise the snap took away
    assert np.abs(out[main & strip] / wall[main & strip] - 1).max() < 0.005
    np.testing.assert_array_equal(out[patch], depth[patch])
    # one pair: a segment that is not plain takes no fill from its plane, but its matches still snap to it
    textured = dataclasses.replace(base, plane_plain_gradient=-1.0, single_pair_gap_deg=3.0)
    one, _, one_measured = complete_prediction(depth, conf, pairs[:1], image, GRID, textured)
    np.testing.assert_array_equal(one_measured, depth > 0)
    assert np.abs(one[on_wall] / wall[on_wall] - 1).max() < 0.005
    np.testing.assert_array_equal(one[patch | strip], depth[patch | strip])


def _painted_box_room():
    """The box room of ``tests/rooms.py`` seen by ``test_fusion_upright``'s tilted camera: ``(range, labels, image)``,
    each surface painted one plain colour."""
    import rooms
    from test_fusion_upright import GRID, ROTATION

    room, labels = rooms.room(GRID, rooms.BOX_ROOM, ROTATION)
    image = np.zeros(GRID.shape + (3,), np.uint8)
    for i, colour in enumerate([(200, 200, 200), (90, 60, 40), (150, 40, 40), (40, 150, 40), (40, 40, 150),
                                (150, 150, 40)]):
        image[labels == i] = colour
    return room, labels, image


def test_a_plain_wall_matched_by_one_pair_only_takes_its_plane_from_those_matches():
    """A box room seen by a tilted rig: every surface matched alike by two pairs (measured), but for one plain wall
    that only one pair matched, over 40 % of its pixels, 70 % of them within 3 % and the rest 0.5-2x off in blocks. With
    ``plane_unmeasured`` the wall takes its vertical plane through those matches; without it, the local fits. (The
    box's wall meets measured planes on all four edges, which ``plane_neighbours`` and ``plane_rims`` would use:
    they are off, as where its edges are hidden or cut across.)"""
    from mcpdepth.pipeline import PipelineConfig, complete_prediction
    from test_fusion_upright import GRID

    room, labels, image = _painted_box_room()
    wall = labels == 4
    rng = np.random.default_rng(7)
    inner = ~wall & (rng.random(GRID.shape) < 0.5)  # the other surfaces, matched by both pairs
    matched = wall & (rng.random(GRID.shape) < 0.4)
    # the wrong ones in 8 x 8 px blocks of one wrong range each, as a window matcher errs on a plain surface
    blocks = np.kron(rng.uniform(-0.7, 0.7, (GRID.height // 8, GRID.width // 8)), np.ones((8, 8)))
    wrong = np.kron(rng.random((GRID.height // 8, GRID.width // 8)) < 0.3, np.ones((8, 8), bool))
    noise = np.exp(np.where(wrong, blocks, rng.uniform(-0.03, 0.03, GRID.shape)))
    fused = np.where(inner, room, np.where(matched, room * noise, 0.0)).astype(np.float32)
    pairs = np.stack([fused, np.where(inner, room, 0.0)]).astype(np.float32)
    conf = np.where(fused > 0, 0.9, 0.0).astype(np.float32)
    config = PipelineConfig(plane_edge_rim=0, plane_neighbours=False, plane_rims=False)
    out, out_conf, measured = complete_prediction(fused, conf, pairs, image, GRID, config)
    assert not measured[wall].any() and measured[inner].all()
    on = wall & (out > 0)
    assert on.sum() > 0.9 * wall.sum()
    rel = np.abs(out[on] / room[on] - 1)
    assert np.median(rel) < 0.005 and (rel < 0.01).mean() > 0.6, (np.median(rel), (rel < 0.01).mean())
    assert (out_conf[on] <= config.inferred_confidence).all()
    off, _, _ = complete_prediction(fused, conf, pairs, image, GRID, dataclasses.replace(config, plane_unmeasured=0.0))
    off_rel = np.abs(off[wall & (off > 0)] / room[wall & (off > 0)] - 1)
    assert np.median(off_rel) > 0.02 and (off_rel < 0.01).mean() < 0.4, (np.median(off_rel), (off_rel < 0.01).mean())


def test_fills_beyond_the_farthest_measurement_are_left_unknown():
    """A wall block 3-4 m away, measured by two agreeing pairs but for a 10 x 10 px patch of another colour that one pair
    alone matched at 30 m (a stray match): the local fit follows the stray match there, 10x farther than anything measured. With
    ``fill_extent`` 1.5 those pixels are left unknown, and nothing else changes; with 0 they are filled."""
    from mcpdepth.pipeline import PipelineConfig, complete_prediction
    from test_fusion_planes import GRID, _plane_range  # a sibling module (tests/ is on the path)

    wall = _plane_range(GRID.rays()[0][64, 128], 3.0)
    patch = np.zeros(GRID.shape, bool)
    patch[60:70, 120:130] = True
    block = np.zeros(GRID.shape, bool)
    block[40:90, 90:170] = True
    agreed = block & ~patch
    farthest = float(wall[agreed].max())
    fused = np.where(agreed, wall, np.where(patch, 30.0, 0.0)).astype(np.float32)
    pairs = np.stack([fused, np.where(agreed, wall, 0.0)]).astype(np.float32)
    conf = np.where(fused > 0, 0.9, 0.0).astype(np.float32)
    image = np.full(GRID.shape + (3,), 120, np.uint8)
    image[patch] = (40, 90, 160)  # an object of its own colour: the image-guided fit keeps to its own match
    base = PipelineConfig(segment_planes=False, edge_band=0)
    kept, _, measured = complete_prediction(fused, conf, pairs, image, GRID, dataclasses.replace(base, fill_extent=0.0))
    assert not measured[patch].any() and measured[agreed].all()
    stray = patch & (kept > 1.5 * farthest)
    assert stray.sum() > 20  # the local fit took in the stray match
    out, out_conf, _ = complete_prediction(fused, conf, pairs, image, GRID, base)
    assert not out[stray].any() and not out_conf[stray].any()
    np.testing.assert_array_equal(out[~stray], kept[~stray])
    assert (out[~measured] <= 1.5 * farthest).all()


def test_a_plain_wall_matched_too_far_is_held_at_the_floor_it_stands_on():
    """A box room seen by a tilted rig: the floor and the other surfaces matched alike by two pairs (measured), one
    plain wall matched by one pair only, over 40 % of its pixels, all 1.5x too far (a plain wall's matches carry the
    range of what lies beyond its edges). Its fills follow those matches out to 1.5x; with ``footing_bound`` they are
    held at the floor's distance along the wall's foot. (Neighbour and rim planes are
    off, as in the test above, so that the wall's measured edges do not fix it first.)"""
    from mcpdepth.pipeline import PipelineConfig, complete_prediction
    from test_fusion_upright import GRID

    room, labels, image = _painted_box_room()
    wall = labels == 4
    rng = np.random.default_rng(3)
    inner = ~wall & (rng.random(GRID.shape) < 0.5)
    matched = wall & (rng.random(GRID.shape) < 0.4)
    fused = np.where(inner, room, np.where(matched, 1.5 * room, 0.0)).astype(np.float32)
    pairs = np.stack([fused, np.where(inner, room, 0.0)]).astype(np.float32)
    conf = np.where(fused > 0, 0.9, 0.0).astype(np.float32)
    config = PipelineConfig(plane_edge_rim=0, plane_neighbours=False, plane_rims=False)
    assert config.footing_bound > 0  # on by default
    out, _, measured = complete_prediction(fused, conf, pairs, image, GRID, config)
    assert not measured[wall].any() and measured[inner].all()
    on = wall & (out > 0)
    assert on.sum() > 0.9 * wall.sum()
    ratio = out[on] / room[on]
    # at 128 rows the foot is known to a row or two (1.4 degrees each, the segments' blend between wall and floor);
    # the blend's ring around the wall is a segment of its own, not plain, and keeps its fit
    assert np.median(ratio) < 1.12 and np.percentile(ratio, 75) < 1.2, (np.median(ratio), np.percentile(ratio, 75))
    assert ratio.min() > 0.95  # a bound, not a guess: not nearer than the wall
    off, _, _ = complete_prediction(fused, conf, pairs, image, GRID, dataclasses.replace(config, footing_bound=0.0))
    moved = ~wall & (out != off)  # elsewhere only a few inferred pixels move, and only a little nearer
    assert moved.sum() < 0.001 * moved.size and not (moved & measured).any()
    assert (out[moved] <= off[moved]).all() and (out[moved] > 0.97 * off[moved]).all()
    assert np.median(off[wall & (off > 0)] / room[wall & (off > 0)]) > 1.3
