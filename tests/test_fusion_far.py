"""Far evidence: matches beyond a pair's range, moved into the reference grid by direction, and the colour
segments they dominate, which the completion leaves unknown (a sky is not filled at the skyline's range)."""

import numpy as np
import pytest

from mcpdepth.fusion.far import far_segments, splat_directions
from mcpdepth.geometry import ERP
from mcpdepth.pairs import pair_projection
from test_fusion_scene import square_rig


@pytest.mark.parametrize("index", [0, 4])
def test_a_pair_pixel_lands_where_the_reference_looks_along_the_same_direction(index):
    rig = square_rig()
    ref, pair = rig.reference_camera, rig.pairs()[index]
    proj = pair_projection(96)
    grid = ERP(48, 96)
    mask = np.zeros(proj.shape, bool)
    v, u = 30, 20
    mask[v, u] = True
    got = splat_directions(mask, pair, proj, ref, grid)
    # the same direction by hand: pair frame -> rig -> reference camera frame -> ERP pixel
    ray, _ = proj.pixel_to_ray(np.array([float(u)]), np.array([float(v)]))
    world = np.asarray(pair.rotation) @ np.asarray(ray, np.float64)[0]
    local = np.asarray(ref.rotation).T @ world
    gu, gv, _ = grid.ray_to_pixel(local[None])
    cu, cv = int(np.rint(gu[0])) % 96, int(np.rint(gv[0]))
    assert got[cv, cu]
    rows, cols = np.nonzero(got)
    assert got.sum() <= 9 and np.abs(rows - cv).max() <= 1
    assert np.abs((cols - cu + 48) % 96 - 48).max() <= 1  # its 3x3 neighbourhood, columns wrapping


def test_an_empty_mask_marks_nothing_and_a_wrong_shape_is_refused():
    rig = square_rig()
    proj, grid = pair_projection(96), ERP(48, 96)
    assert not splat_directions(np.zeros(proj.shape, bool), rig.pairs()[0], proj, rig.reference_camera, grid).any()
    with pytest.raises(ValueError, match="pair image"):
        splat_directions(np.zeros((5, 5), bool), rig.pairs()[0], proj, rig.reference_camera, grid)


def test_a_segment_is_far_when_its_far_pixels_outnumber_its_inner_measurements():
    labels = np.zeros((40, 80), np.int32)
    labels[20:] = 1                      # segment 0: the sky above; segment 1: a wall below
    far = np.zeros(labels.shape, np.float32)
    far[5:8, 10:30] = 160.0              # clouds matched beyond a 160 m reach
    far[5:8, 30:40] = 100.0              # ... and beyond another pair's 100 m
    measured = np.zeros(labels.shape, bool)
    measured[17:20, :] = True            # the skyline's fattening: on the sky's rim, within the margin
    measured[25:35, 5:60] = True         # the wall is measured
    far[30:31, 40:45] = 160.0            # a few stray far matches on the wall, under its measurements
    out = far_segments(far, measured, labels)
    assert out.dtype == np.float32 and out.shape == labels.shape
    np.testing.assert_allclose(out[labels == 0], (60 * 160.0 + 30 * 100.0) / 90)  # the mean of its far bounds
    assert (out[labels == 1] == 0).all()
    # the same sky with measurements inside it (a surface, not the sky) is not far
    inside = measured.copy()
    inside[8:14, 10:70] = True
    assert not far_segments(far, inside, labels).any()
    # too few far pixels: no decision
    few = np.zeros(labels.shape, np.float32)
    few[5, 10:15] = 160.0
    assert not far_segments(few, measured, labels).any()
    with pytest.raises(ValueError, match="must agree"):
        far_segments(far[:10], measured, labels)


def test_the_completion_leaves_a_far_segment_and_the_far_pixels_unknown():
    """A wall below a plain sky: the pairs measured the wall, one pair left weak wrong matches in the sky
    (40 m), and both matched a few clouds at zero disparity. The completion fills the sky from the weak
    matches; with the far evidence it leaves it unknown."""
    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    grid = ERP(64, 128)
    truth = np.zeros(grid.shape, np.float32)
    truth[32:] = 5.0
    image = np.full(grid.shape + (3,), 60, np.uint8)
    image[:32] = (150, 190, 240)                                   # the sky
    weak = np.zeros(grid.shape, bool)
    weak[4:30:3, ::5] = True                                       # scattered weak matches in the sky
    fused = np.where(weak, 40.0, truth).astype(np.float32)
    pairs = np.stack([fused, truth * 1.005])
    conf = np.where(weak, 0.1, np.where(fused > 0, 0.9, 0.0)).astype(np.float32)
    # the sky's 40 m fills lie 8x beyond the wall, the farthest measurement: fill_extent alone leaves them unknown
    default, _, _ = complete_prediction(fused, conf, pairs, image, grid, PipelineConfig(segment_planes=False,
                                                                                        edge_band=0))
    assert (default[:29] == 0).all() and (default[32:] > 0).all()
    config = PipelineConfig(segment_planes=False, edge_band=0, fill_extent=0.0)  # here: what the far evidence does
    plain, _, _ = complete_prediction(fused, conf, pairs, image, grid, config)
    assert (plain[:32] > 0).mean() > 0.3                           # without the evidence the sky is filled
    far = np.zeros(grid.shape, np.float32)
    far[8:12, 20:50] = 100.0                                       # beyond a 100 m reach
    out, out_conf, measured = complete_prediction(fused, conf, pairs, image, grid, config, far=far)
    # the sky's segment is left unknown (the 3 rows the segmentation's pre-smoothing blurs across the skyline
    # are segments of their own, without far evidence)
    assert (out[:29] == 0).all() and (out_conf[:29] == 0).all()
    np.testing.assert_array_equal(out[measured], fused[measured])  # the wall is untouched
    assert (out[32:] > 0).all()
    # a bound nearer than the fills (a coarse pair's 30 m reach) contradicts none of them, but the rig cannot
    # resolve a surface there either: they go too, and the wall stays
    near, _, _ = complete_prediction(fused, conf, pairs, image, grid, config, far=np.where(far > 0, 30.0, 0.0))
    assert (near[:29] == 0).all() and (plain[:29] > 0).any()
    np.testing.assert_array_equal(near[32:], out[32:])


def test_far_votes_count_only_from_pairs_whose_baselines_cross():
    """Two parallel pairs of a square alias a repeated texture alike (a checkered floor matched at zero
    disparity in both): their agreement is no evidence; a crossing pair's is."""
    from mcpdepth.pipeline import _crossed_votes

    rig = square_rig()
    pairs = rig.pairs()
    axes = [p.right.position - p.left.position for p in pairs]
    parallel = [(i, j) for i in range(len(pairs)) for j in range(i + 1, len(pairs))
                if abs(np.dot(axes[i], axes[j])) > 0.99 * np.linalg.norm(axes[i]) * np.linalg.norm(axes[j])]
    assert parallel, "a square rig has parallel pairs"
    i, j = parallel[0]
    k = next(n for n in range(len(pairs)) if n not in (i, j)
             and abs(np.dot(axes[i], axes[n])) < 0.9 * np.linalg.norm(axes[i]) * np.linalg.norm(axes[n]))
    shape = (8, 16)
    votes = [np.zeros(shape, bool) for _ in pairs]
    votes[i][2, 3] = votes[j][2, 3] = True   # only the two parallel pairs
    votes[i][5, 9] = votes[k][5, 9] = True   # a parallel-free couple
    got = _crossed_votes(votes, pairs, 30.0)
    assert not got[2, 3] and got[5, 9] and got.sum() == 1
    assert not _crossed_votes(votes[:1], pairs[:1], 30.0).any()
