"""Temporal filter: noise of a static scene averages down, a moving object is kept, unknown stays unknown."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.temporal import TemporalFilter


def _noisy(rng, truth, sigma=0.02):
    return (truth * (1 + sigma * rng.standard_normal(truth.shape))).astype(np.float32)


def test_a_static_scene_averages_its_noise_down():
    rng = np.random.default_rng(0)
    truth = np.full((64, 64), 2.0, np.float32)
    conf = np.full(truth.shape, 0.5, np.float32)
    f = TemporalFilter(frames=4, rel_tolerance=0.2)
    for _ in range(6):
        d = _noisy(rng, truth)
        out, c = f.update(d, conf)
    raw, filtered = float(np.std(d / truth - 1)), float(np.std(out / truth - 1))
    # four equally confident frames: the noise std falls by about sqrt(4) = 2
    assert 1.7 < raw / filtered < 2.3, (raw, filtered)
    np.testing.assert_allclose(c, 1 - 0.5 ** 4, rtol=1e-6)  # four agreeing frames of confidence 0.5


def test_a_moving_object_keeps_the_current_range():
    truth = np.full((16, 16), 3.0, np.float32)
    conf = np.full(truth.shape, 0.9, np.float32)
    f = TemporalFilter(frames=5)
    for _ in range(4):
        f.update(truth, conf)
    moved = truth.copy()
    moved[4:8, 4:8] = 1.0  # an object arrives
    out, c = f.update(moved, conf)
    np.testing.assert_array_equal(out[4:8, 4:8], 1.0)
    np.testing.assert_allclose(c[4:8, 4:8], 0.9, rtol=1e-6)  # only the current frame supports it
    np.testing.assert_allclose(out[0, 0], 3.0)


def test_unknown_stays_unknown_and_sizes_must_match():
    f = TemporalFilter(frames=3)
    f.update(np.full((4, 4), 2.0, np.float32), np.ones((4, 4), np.float32))
    d = np.full((4, 4), 2.0, np.float32)
    d[0, 0] = 0.0
    out, c = f.update(d, np.ones((4, 4), np.float32))
    assert out[0, 0] == 0 and c[0, 0] == 0
    with pytest.raises(ValueError, match="size changed"):
        f.update(np.ones((5, 5), np.float32), np.ones((5, 5), np.float32))
    with pytest.raises(ValueError):
        TemporalFilter(frames=0)


def test_one_frame_is_no_filter():
    rng = np.random.default_rng(1)
    f = TemporalFilter(frames=1)
    for _ in range(3):
        d = _noisy(rng, np.full((8, 8), 2.0, np.float32))
        c = rng.uniform(0.1, 0.9, d.shape).astype(np.float32)
        out, oc = f.update(d, c)
        np.testing.assert_allclose(out, d, rtol=1e-6)
        np.testing.assert_allclose(oc, c, rtol=1e-6)
