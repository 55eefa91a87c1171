"""Contradicted plane fills: a bump of measurements off the plane takes its inferred pixels off the plane, the plane's
own agreeing measurements keep them on it, the window wraps the 360° seam, too few contradictions change nothing, only nearer ones
count when asked;
and in the completion the merged surface is filled from its own measurements; bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.fusion.contradicted import contradicted_plane_fills
from mcpdepth.geometry.erp import ERP

H, W = 64, 128


def _floor_with_a_bump(column: int = 60):
    """A 2 m plane under the whole view, measured on every other pixel; a 16-column patch measured 1.4 m, nearer
    (another surface in the same segment), centred on ``column``; every other pixel inferred, taking the plane."""
    plane = np.full((H, W), 2.0, np.float32)
    depth = plane.copy()
    cols = (np.arange(W) - column + W // 2) % W - W // 2  # signed distance to the bump's centre, wrapped
    bump = (np.abs(cols) < 8)[None, :] & (np.arange(H) >= 20)[:, None] & (np.arange(H) < 44)[:, None]
    depth[bump] = 1.4
    measured = np.zeros((H, W), bool)
    measured[::2, ::2] = True
    return depth, measured, plane, bump, ~measured


def test_pixels_among_measurements_off_the_plane_are_taken_off_it():
    depth, measured, plane, bump, inferred = _floor_with_a_bump()
    off = contradicted_plane_fills(depth, measured, plane, inferred, radius=4)
    inner = np.zeros((H, W), bool)
    inner[24:40, 57:64] = True  # the bump (rows 20-43, columns 53-67) less the window's radius: all off-plane
    assert off[inner & inferred].all()
    assert not off[~bump].any()  # the plane's own measurements keep the rest on it
    assert not off[measured].any()  # only the pixels asked about


def test_the_window_wraps_around_the_seam():
    depth, measured, plane, bump, inferred = _floor_with_a_bump(column=0)
    off = contradicted_plane_fills(depth, measured, plane, inferred, radius=4)
    assert off[30, 1] and off[31, W - 1]  # both sides of the seam, inside the bump


def test_a_few_contradictions_are_not_enough():
    depth, measured, plane, _, inferred = _floor_with_a_bump()
    lone = np.zeros((H, W), bool)
    lone[30:34:2, 100:104:2] = True  # four off-plane measurements among no others
    depth2 = np.where(lone, 1.2, plane).astype(np.float32)
    off = contradicted_plane_fills(depth2, lone, plane, ~lone, radius=3, min_count=5)
    assert not off.any()
    assert contradicted_plane_fills(depth2, lone, plane, ~lone, radius=3, min_count=4).any()
    # pixels without a plane or a range are not judged; no pixel asked about gives nothing to do
    none = contradicted_plane_fills(depth, measured, np.zeros_like(plane), inferred, radius=4)
    assert not none.any()
    assert not contradicted_plane_fills(depth, measured, plane, np.zeros((H, W), bool), radius=4).any()


def test_in_the_completion_a_surface_merged_into_a_textured_segment_is_filled_from_its_own_measurements():
    """A textured floor segment whose texture also covers a box standing on it, 2 m away where the floor behind it
    is 4-9 m: the floor's plane wins the segment, the box's measurements disagree. With the check the box's
    unmeasured pixels keep the local fit at the box's range; without it they take the floor's plane behind it."""
    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    grid = ERP(H, W)
    rays = grid.rays(np.float64)[0]
    floor = np.where(rays[..., 1] > 0.05, 1.5 / np.clip(rays[..., 1], 1e-3, None), 0.0).astype(np.float32)
    rng = np.random.default_rng(0)
    image = np.full((H, W, 3), 90, np.uint8)
    image[floor > 0] = rng.integers(120, 140, size=((floor > 0).sum(), 3))  # one textured segment
    box = np.zeros((H, W), bool)
    box[35:41, 48:68] = True
    truth = np.where(box, 2.0, floor).astype(np.float32)
    fused = np.where((truth > 0) & (rng.random((H, W)) < 0.5), truth, 0.0).astype(np.float32)
    pairs = np.stack([fused, fused * 1.002])
    conf = np.where(fused > 0, 0.9, 0.0).astype(np.float32)
    rules = dict(edge_band=0, rim_front=0.0, plane_unmeasured=0.0, footing_bound=0.0, skyline_extrusion=0.0)
    on, _, measured = complete_prediction(fused, conf, pairs, image, grid, PipelineConfig(**rules))
    off, _, _ = complete_prediction(fused, conf, pairs, image, grid, PipelineConfig(plane_local_deg=0, **rules))
    hole = box & ~measured
    assert hole.sum() > 40 and (on[hole] > 0).all() and (off[hole] > 0).all()
    assert np.median(np.abs(on[hole] / 2.0 - 1)) < 0.05
    assert np.median(off[hole] / 2.0) > 1.5  # the floor's plane, behind the box
    # away from the box nothing moves
    near_box = np.zeros((H, W), bool)
    near_box[30:46, 40:76] = True
    np.testing.assert_array_equal(on[~near_box], off[~near_box])


def test_nearer_only_counts_measurements_in_front_of_the_plane():
    depth, measured, plane, bump, inferred = _floor_with_a_bump()
    near = contradicted_plane_fills(depth, measured, plane, inferred, radius=4, nearer_only=True)
    np.testing.assert_array_equal(near, contradicted_plane_fills(depth, measured, plane, inferred, radius=4))
    assert near[bump].mean() > 0.5
    # the same bump behind the plane (a plain surface's wrong, far matches): no contradiction
    far = np.where(bump, 2.0 / 0.7, depth).astype(np.float32)
    assert contradicted_plane_fills(far, measured, plane, inferred, radius=4)[bump].mean() > 0.5
    assert not contradicted_plane_fills(far, measured, plane, inferred, radius=4, nearer_only=True).any()


@pytest.mark.parametrize("kwargs", [dict(radius=0), dict(radius=3, tolerance=0.0), dict(radius=3, min_count=0)])
def test_bad_arguments(kwargs):
    depth, measured, plane, _, inferred = _floor_with_a_bump()
    with pytest.raises(ValueError, match="radius"):
        contradicted_plane_fills(depth, measured, plane, inferred, **kwargs)


def test_shapes_must_agree():
    depth, measured, plane, _, inferred = _floor_with_a_bump()
    with pytest.raises(ValueError, match="one \\(H, W\\) shape"):
        contradicted_plane_fills(depth, measured[:, :-1], plane, inferred, radius=3)
