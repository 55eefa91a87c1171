"""Training-free fusion: hand cases of the robust rule, then the 4-camera square end to end."""

import numpy as np
import pytest
import torch

from mcpdepth.fusion import fuse_classical, splat_pair
from mcpdepth.geometry import ERP
from test_fusion_scene import Room, pair_gt, reference_range, square_rig


def _px(values, confs):
    """One pixel, N candidates -> tensors (1, N, 1, 1)."""
    r = torch.tensor(values, dtype=torch.float64).reshape(1, -1, 1, 1)
    return r, torch.tensor(confs, dtype=torch.float64).reshape(1, -1, 1, 1)


def _fuse(values, confs, **kw):
    r, c = fuse_classical(*_px(values, confs), **kw)
    return float(r), float(c)


def test_single_candidate_and_empty():
    assert _fuse([3.0, 0.0], [0.8, 0.0]) == pytest.approx((3.0, 0.8))
    assert _fuse([0.0, 0.0], [0.0, 0.0]) == (0.0, 0.0)
    assert _fuse([float("nan"), 2.0], [1.0, 0.5]) == pytest.approx((2.0, 0.5))


def test_weighted_median_of_the_agreeing_candidates():
    # three agree around 10 (weights 0.5, 0.9, 0.6), one far outlier
    r, c = _fuse([10.0, 10.2, 10.4, 30.0], [0.5, 0.9, 0.6, 0.7])
    # sorted 10.0 (0.5), 10.2 (0.9), 10.4 (0.6): half of 2.0 is reached at 10.2
    assert r == pytest.approx(10.2)
    # the farther outlier is consistent with occlusion: it does not lower the confidence
    assert c == pytest.approx(1 - 0.5 * 0.1 * 0.4)


def test_nearest_supported_surface_wins_over_a_majority_behind_it():
    # one confident pair sees the occluder at 2 m; three see the wall behind it at 6 m
    r, c = _fuse([2.0, 6.0, 6.1, 5.9], [1.0, 0.9, 0.9, 0.9])
    assert r == pytest.approx(2.0) and c == pytest.approx(1.0)


def test_weak_near_outlier_is_outvoted_and_lowers_confidence():
    r, c = _fuse([1.0, 6.0, 6.1], [0.3, 0.9, 0.8])
    assert r == pytest.approx(6.0, rel=0.02)
    support = 1.7
    assert c == pytest.approx(support / (support + 0.3) * (1 - 0.1 * 0.2))


def test_no_supported_candidate_falls_back_to_the_best_supported():
    # supports: 2 m 0.3, the two at 6 m 0.8 each; none reaches 1.0, so the best supported surface wins
    r, c = _fuse([2.0, 6.0, 6.1], [0.3, 0.4, 0.4])
    assert r == pytest.approx(6.0)  # weighted median of 6.0 (0.4), 6.1 (0.4): half of 0.8 is reached at 6.0
    assert c == pytest.approx(0.8 / (0.8 + 0.3) * (1 - 0.6 * 0.6))  # the nearer 2 m candidate disagrees


def test_median_ties_take_the_nearer_candidate():
    r, c = _fuse([5.2, 5.0], [0.5, 0.5])
    assert r == pytest.approx(5.0) and c == pytest.approx(1 - 0.5 * 0.5)


def test_agreement_tolerance_is_inclusive_and_relative_to_the_smaller_range():
    # 10.5 is 5 % above 10.0: it agrees and raises the confidence; 10.6 does not (farther: no penalty either)
    assert _fuse([10.0, 10.5], [0.6, 0.6], rel_tolerance=0.05, min_support=0.5) == pytest.approx((10.0, 0.84))
    assert _fuse([10.0, 10.6], [0.6, 0.6], rel_tolerance=0.05, min_support=0.5) == pytest.approx((10.0, 0.6))


def test_outliers_on_both_sides_are_rejected_and_counted_as_the_rule_says():
    # a weak near candidate (0.5 m, 0.05) and a confident far one (12 m): the supported 4 m surface wins
    r, c = _fuse([4.0, 4.1, 12.0, 0.5], [0.9, 0.8, 0.9, 0.05])
    assert r == pytest.approx(4.0)  # half of 1.7 is reached at 4.0
    assert c == pytest.approx(1.7 / (1.7 + 0.05) * (1 - 0.1 * 0.2))  # only the nearer one lowers it


def test_pixels_are_fused_independently():
    # the hand cases above side by side in one (1, 4, 1, 4) call give their single-pixel answers
    cases = [([2.0, 6.0, 6.1, 0.0], [0.3, 0.4, 0.4, 0.0]), ([5.2, 5.0, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0]),
             ([4.0, 4.1, 12.0, 0.5], [0.9, 0.8, 0.9, 0.05]), ([0.0] * 4, [0.0] * 4)]
    r = torch.tensor([v for v, _ in cases], dtype=torch.float64).T.reshape(1, 4, 1, 4)
    c = torch.tensor([w for _, w in cases], dtype=torch.float64).T.reshape(1, 4, 1, 4)
    fr, fc = fuse_classical(r, c)
    for k, (v, w) in enumerate(cases):
        assert (float(fr[0, 0, k]), float(fc[0, 0, k])) == pytest.approx(_fuse(v, w))
    assert fr[0, 0, 3] == 0 and fc[0, 0, 3] == 0


def _fused_square(room, height):
    rig = square_rig()
    ref = rig.reference_camera
    grid = ERP(height, 2 * height)
    rs, cs = [], []
    for pair in rig.pairs():
        proj, disp, _ = pair_gt(room, pair, 2 * height)
        d = torch.as_tensor(disp, dtype=torch.float32)[None]
        r, c = splat_pair(d, torch.ones_like(d), pair, proj, ref, grid)
        rs.append(r), cs.append(c)
    fused, conf = fuse_classical(torch.stack(rs, 1), torch.stack(cs, 1))
    return fused[0].numpy(), conf[0].numpy(), reference_range(room, ref, grid), grid


def test_four_camera_square_covers_the_sphere():
    room = Room(spheres=(((0.5, 0.3, 1.5), 0.4), ((-1.0, -0.3, -1.2), 0.3)))
    fused, conf, gt, grid = _fused_square(room, 48)
    solid = np.cos(np.pi / 2 - (np.arange(grid.height) + 0.5) * np.pi / grid.height)[:, None] * np.ones(grid.width)
    hit = fused > 0
    assert (solid * hit).sum() / solid.sum() >= 0.99
    rel = np.abs(fused[hit] - gt[hit]) / gt[hit]
    assert np.median(rel) < 0.01 and np.mean(rel < 0.05) > 0.98
    assert conf[hit].min() >= 0 and conf.max() <= 1 and np.median(conf[hit]) > 0.9


def test_occluder_in_front_of_one_camera_fused():
    room = Room(spheres=(((1.45, 0.0, 0.2), 0.25),))
    fused, _, gt, _ = _fused_square(room, 64)
    ball = gt < reference_range(Room(), square_rig().reference_camera, ERP(64, 128)) - 0.1
    rel = (fused[ball] - gt[ball]) / gt[ball]
    assert ball.sum() > 20 and (fused[ball] > 0).all()
    assert np.mean(rel > 0.05) < 0.05 and np.median(np.abs(rel)) < 0.01  # the farther wall does not win


def test_synthetic_scene_through_the_stage():
    from mcpdepth import synth  # the project's own module: missing is a failure, not a skip
    from mcpdepth.pairs import pair_projection

    scene, rig = synth.make_scene(0, "indoor"), synth.builtin_rig("square")
    ref, h = rig.reference_camera, 48
    gt = synth.render_rig(scene, rig, h)[ref.name][1]
    proj = pair_projection(2 * h)
    rs, cs = [], []
    for pair in rig.pairs():
        disp, valid = synth.pair_ground_truth(scene, pair, proj)
        d = torch.as_tensor(np.where(valid, disp, 0), dtype=torch.float32)[None]
        r, c = splat_pair(d, torch.as_tensor(valid, dtype=torch.float32)[None], pair, proj, ref, ERP(h, 2 * h))
        rs.append(r), cs.append(c)
    fused = fuse_classical(torch.stack(rs, 1), torch.stack(cs, 1))[0][0].numpy()
    ok = np.isfinite(gt) & (gt > 0)
    hit = ok & (fused > 0)
    rel = np.abs(fused[hit] - gt[hit]) / gt[hit]
    assert hit.sum() >= 0.97 * ok.sum() and np.median(rel) < 0.01


def test_precision_weighs_the_median_only():
    r = torch.tensor([10.0, 10.3, 10.1]).reshape(1, 3, 1, 1)
    c = torch.tensor([0.9, 0.9, 0.2]).reshape(1, 3, 1, 1)
    r0, c0 = fuse_classical(r, c)
    # equal precision: sorted 10.0 (0.9), 10.1 (0.2), 10.3 (0.9); half of 2.0 is reached at 10.1
    assert r0.item() == pytest.approx(10.1)
    # the second map (e.g. three times the baseline) is nine times as precise: its candidate wins the median
    r1, c1 = fuse_classical(r, c, precision=torch.tensor([1.0, 9.0, 4.0]))
    assert r1.item() == pytest.approx(10.3)
    assert c1.item() == pytest.approx(c0.item())
    per_pixel = torch.tensor([1.0, 9.0, 4.0]).reshape(1, 3, 1, 1)
    assert fuse_classical(r, c, precision=per_pixel)[0].item() == pytest.approx(10.3)
