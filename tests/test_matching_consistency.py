"""Photometric plausibility of a range map: true surfaces agree between views, wrong ones do not."""

from __future__ import annotations

import cv2
import numpy as np
from test_pipeline import render_sphere_room

from mcpdepth.geometry.erp import ERP
from mcpdepth.matching.consistency import reprojection_residual
from mcpdepth.rig import make_rig

H = 48


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


def _setup():
    rig = make_rig({"a": (0.0, 0.0, 0.0), "b": (0.6, 0.0, 0.0)})
    views = render_sphere_room(rig, H)
    return rig, views


def test_true_depth_is_consistent_and_wrong_depth_is_not():
    rig, views = _setup()
    a, b = rig.cameras
    grid = ERP(H, 2 * H)
    (img_a, depth_a), (img_b, _) = views["a"], views["b"]
    good = reprojection_residual(depth_a, grid, _gray(img_a), a, b, _gray(img_b))
    bad = reprojection_residual(0.5 * depth_a, grid, _gray(img_a), a, b, _gray(img_b))
    assert good.shape == depth_a.shape and good.dtype == np.float32
    assert np.isfinite(good).all()
    assert np.median(good) < 6.0
    assert np.median(bad) > 3 * np.median(good)


def test_no_depth_gives_nan_and_the_camera_itself_gives_zero():
    rig, views = _setup()
    a = rig.cameras[0]
    grid = ERP(H, 2 * H)
    img, depth = views["a"]
    d = depth.copy()
    d[:, :10] = 0.0
    res = reprojection_residual(d, grid, _gray(img), a, a, _gray(img))
    assert np.isnan(res[:, :10]).all()
    # the same camera at any depth samples its own pixel centers: no difference at all
    assert np.nanmax(res) < 1e-3


def test_residual_ignores_a_global_exposure_difference():
    """The same scene seen by a darker, lower-contrast camera: the residual stays that of the equal images."""
    from mcpdepth.geometry import ERP
    from mcpdepth.rig import make_rig

    rig = make_rig({"a": (0.0, 0.0, 0.0), "b": (0.05, 0.0, 0.0)})
    ref, cam = rig.cameras
    grid = ERP(32, 64)
    noise = np.random.default_rng(0).uniform(0, 1, grid.shape).astype(np.float32)
    g = cv2.GaussianBlur(noise, (0, 0), 2.0)
    g = 20 + 210 * (g - g.min()) / (g.max() - g.min())  # smooth: sub-pixel parallax changes little
    depth = np.full(grid.shape, 3.0, np.float32)
    same = reprojection_residual(depth, grid, g, ref, cam, g)
    darker = reprojection_residual(depth, grid, g, ref, cam, 0.6 * g + 10)
    assert np.nanmax(np.abs(darker - same)) < 1e-3
    other = reprojection_residual(depth, grid, g, ref, cam, g[::-1].copy())
    assert np.nanmean(other) > 5 * np.nanmean(same)


def test_correlation_term_keeps_shared_texture_and_drops_unshared_noise():
    import pytest

    from mcpdepth.matching.consistency import correlation_term

    rng = np.random.default_rng(2)
    h, w, d = 96, 160, 6
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + d)).astype(np.float32), (0, 0), 1.5)
    right = np.clip(tex[:, d:], 0, 255).astype(np.uint8)
    left = np.clip(tex[:, :w], 0, 255).astype(np.uint8)  # left(u) = right(u - d)
    disp = np.full((h, w), float(d), np.float32)
    disp[:, :20] = 0.0  # no match: term 0
    term = correlation_term(left, right, disp, 0.2)
    assert term.dtype == np.float32 and term.shape == (h, w)
    assert (term[:, :20] == 0).all()
    assert np.median(term[4:-4, 30:-8]) > 0.95
    plain_l = np.clip(128 + rng.normal(0, 2.5, (h, w)), 0, 255).astype(np.uint8)  # two cameras' own noise
    plain_r = np.clip(128 + rng.normal(0, 2.5, (h, w)), 0, 255).astype(np.uint8)
    assert np.median(correlation_term(plain_l, plain_r, np.full((h, w), 4.0, np.float32), 0.2)) < 0.1
    with pytest.raises(ValueError):
        correlation_term(left, right, disp, 1.0)
