"""Hand-computed cases for the paper's disparity and depth metrics (numpy and torch agree)."""

import math

import numpy as np
import pytest
import torch

from mcpdepth.metrics import depth_metrics, disparity_metrics, format_metrics_table, mean_metrics


def test_disparity_metrics_hand_case():
    gt = np.array([10.0, 20.0, 100.0, 50.0, 0.0, np.inf, 300.0])
    pred = np.array([10.5, 22.0, 104.0, 56.0, 7.0, 1.0, 0.0])
    m = disparity_metrics(pred, gt, max_disparity=192)
    # evaluated: the first four (gt 0, inf and > 192 are out); errors 0.5, 2, 4, 6
    assert m["n"] == 4 and m["coverage"] == 1.0
    assert m["mae"] == pytest.approx(12.5 / 4)
    assert m["rmse"] == pytest.approx(math.sqrt((0.25 + 4 + 16 + 36) / 4))
    assert m["px1"] == pytest.approx(75.0) and m["px3"] == pytest.approx(50.0) and m["px5"] == pytest.approx(25.0)
    # D1: |e| >= 3 and |e| >= 0.05 gt: 4 vs 5.0 fails, 6 vs 2.5 passes
    assert m["d1"] == pytest.approx(25.0)


def test_disparity_metrics_mask_and_torch():
    gt = np.array([[1.0, 2.0], [3.0, 4.0]])
    pred = gt + np.array([[1.0, 0.0], [3.0, 0.0]])
    mask = np.array([[True, True], [False, True]])
    m = disparity_metrics(pred, gt, mask=mask)
    assert m["n"] == 3 and m["mae"] == pytest.approx(1 / 3) and m["px1"] == pytest.approx(100 / 3)
    mt = disparity_metrics(torch.from_numpy(pred).float(), torch.from_numpy(gt), mask=torch.from_numpy(mask))
    assert mt["mae"] == pytest.approx(m["mae"]) and mt["px1"] == pytest.approx(m["px1"])


def test_depth_metrics_hand_case():
    gt = np.array([1.0, 2.0, 4.0, 10.0, 50.0])
    pred = np.array([2.0, 2.0, 3.0, 0.0, 40.0])
    m = depth_metrics(pred, gt, max_depth=20)
    # evaluated: gt <= 20 -> 4 pixels; covered: pred > 0 -> 3 (1, 2, 4 with preds 2, 2, 3)
    assert m["coverage"] == pytest.approx(0.75) and m["n"] == 3
    assert m["mae"] == pytest.approx((1 + 0 + 1) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt(2 / 3))
    assert m["absrel"] == pytest.approx((1 + 0 + 0.25) / 3)
    assert m["sqrel"] == pytest.approx((1 / 1 + 0 + 1 / 4) / 3)
    assert m["sqrel_paper"] == pytest.approx((1 / 1 + 0 + 1 / 16) / 3)
    g = np.log([2.0, 1.0, 0.75])
    assert m["silog"] == pytest.approx(math.sqrt(np.mean(g ** 2) - np.mean(g) ** 2))
    # ratios 2, 1, 4/3: < 1.25 one of three; < 1.5625 two; < 1.953 two
    assert m["delta1"] == pytest.approx(100 / 3) and m["delta2"] == pytest.approx(200 / 3)
    assert m["delta3"] == pytest.approx(200 / 3)


def test_depth_metrics_perfect_and_scaled():
    gt = np.random.default_rng(0).uniform(0.5, 10, (8, 16))
    m = depth_metrics(gt.copy(), gt)
    assert m["mae"] == 0 and m["silog"] == pytest.approx(0, abs=1e-7) and m["delta1"] == 100 and m["coverage"] == 1
    m2 = depth_metrics(torch.from_numpy(gt * 1.1), torch.from_numpy(gt))
    # a global scale leaves SILog at 0 but not AbsRel
    assert m2["silog"] == pytest.approx(0, abs=1e-6) and m2["absrel"] == pytest.approx(0.1)


def test_depth_metrics_empty_and_shape_errors():
    m = depth_metrics(np.zeros(3), np.zeros(3))
    assert math.isnan(m["mae"]) and math.isnan(m["coverage"]) and m["n"] == 0
    with pytest.raises(ValueError):
        depth_metrics(np.zeros(3), np.zeros(4))


def test_mean_metrics_and_table():
    rows = [depth_metrics(np.array([1.0, 2.0]), np.array([1.0, 1.0])), depth_metrics(np.array([1.0]), np.array([1.0]))]
    mean = mean_metrics(rows)
    assert mean["mae"] == pytest.approx(0.25) and mean["n"] == 3
    text = format_metrics_table({"ours": mean, "baseline": rows[0]})
    lines = text.splitlines()
    assert len(lines) == 4 and "AbsRel" in lines[0] and "SqRel(paper)" in lines[0] and "D1%" not in lines[0]
    assert lines[2].startswith("ours") and "0.2500" in lines[2]
    disp = format_metrics_table({"stereo": disparity_metrics(np.array([1.0]), np.array([2.0]))})
    assert ">3px%" in disp and "D1%" in disp and "AbsRel" not in disp
