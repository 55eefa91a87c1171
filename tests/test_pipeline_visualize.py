"""Colorized maps and the summary figure: shapes, unknown pixels black, monotone scales, a real PNG."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.io.images import read_image
from mcpdepth.visualize import (colorize, colorize_confidence, colorize_depth, colorize_disparity, colorize_error,
                                summary_figure)


def test_unknown_pixels_are_black_and_dtype_is_uint8():
    d = np.array([[0.0, 1.0, np.nan, 5.0]], np.float32)
    for rgb in (colorize_depth(d), colorize_disparity(d), colorize_confidence(np.array([[np.nan, 0.5, 1.0, 0.0]]))):
        assert rgb.shape == (1, 4, 3) and rgb.dtype == np.uint8
    assert (colorize_depth(d)[0, [0, 2]] == 0).all()
    assert (colorize_disparity(d)[0, [0, 2]] == 0).all()
    assert (colorize_depth(d)[0, [1, 3]] > 0).any()


def test_confidence_is_a_monotone_gray_ramp():
    c = colorize_confidence(np.linspace(0, 1, 11)[None])
    gray = c[0, :, 0].astype(int)
    assert (np.diff(gray) > 0).all() and gray[0] == 0 and gray[-1] == 255
    assert (c[..., 0] == c[..., 1]).all()


def test_depth_near_and_far_get_different_colors_and_clipping():
    rgb = colorize_depth(np.array([[1.0, 2.0, 4.0, 100.0]]), max_depth=4.0, min_depth=1.0)
    assert not np.array_equal(rgb[0, 0], rgb[0, 2])
    assert np.array_equal(rgb[0, 2], rgb[0, 3])  # beyond max_depth: clipped to the far color
    flat = colorize_depth(np.full((2, 2), 3.0))  # one range only: still colored, not black
    assert (flat > 0).any()


def test_colorize_valid_mask_and_error_scale():
    v = np.array([[0.0, 0.5, 1.0]])
    assert (colorize(v, 0, 1, valid=np.array([[True, False, True]]))[0, 1] == 0).all()
    e = colorize_error(np.array([[0.0, 0.05, 0.2]]), vmax=0.1)
    assert np.array_equal(e[0, 2], colorize_error(np.array([[0.1]]), vmax=0.1)[0, 0])


def test_summary_figure_is_a_png_with_all_panels(tmp_path):
    rng = np.random.default_rng(0)
    inputs = [(n, rng.integers(0, 255, (16, 32, 3), dtype=np.uint8)) for n in ("a", "b", "c")]
    pairs = [(f"p{i}", rng.uniform(0, 5, (32, 16)).astype(np.float32), rng.uniform(0, 1, (32, 16)).astype(np.float32))
             for i in range(3)]
    depth = rng.uniform(1, 5, (16, 32)).astype(np.float32)
    path = summary_figure(tmp_path / "s.png", inputs, pairs, depth, gt=depth * 1.05, title="t")
    img = read_image(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.std() > 5
    assert [p.name for p in tmp_path.iterdir()] == ["s.png"]  # written atomically, no temporary left


def test_render_points_shows_the_nearest_point_where_it_projects():
    from mcpdepth.visualize import render_points

    pts = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 4.0], [1.0, 0.0, 2.0]])
    cols = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    img = render_points(pts, cols, eye=(0, 0, 0), target=(0, 0, 1), size=(9, 11), fov_deg=90, radius=0)
    assert tuple(img[4, 5]) == (255, 0, 0)  # the nearer of the two on the axis hides the other
    # x = 1 at z = 2 lands f/2 = 2.75 px right of the centre (f = 5.5 px for 90° over 11 px)
    assert tuple(img[4, 8]) == (0, 0, 255)
    assert (img.reshape(-1, 3).any(1)).sum() == 2
    with pytest.raises(ValueError, match="parallel"):
        render_points(pts, cols, eye=(0, 0, 0), target=(0, -1, 0))
