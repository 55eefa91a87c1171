"""Pinhole filling of the fused range map: single unknown pixels take their neighbours' median, big holes stay."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.pipeline import fill_small_holes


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
