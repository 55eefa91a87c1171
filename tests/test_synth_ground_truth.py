"""Pair ground truth: disparity agrees with both cameras' ranges (geometry.stereo), occlusion masks, pinhole pairs."""

import cv2
import numpy as np
import pytest

from mcpdepth.geometry import Perspective
from mcpdepth.geometry.stereo import range_to_cassini_disparity, range_to_cylindrical_disparity
from mcpdepth.pairs import pair_projection
from mcpdepth.rig import make_rig
from mcpdepth.synth import (Material, cast, Plane, Scene, Sphere, builtin_rig, make_scene, pair_ground_truth,
                            render_pair, render_perspective_pair, render_range)
from mcpdepth.synth.ground_truth import view_camera

MAT = (Material("noise", np.full((3, 3), 0.5), 0.5),)


@pytest.mark.parametrize("kind", ["cylindrical", "cassini"])
def test_disparity_agrees_with_both_ranges(kind):
    rig = builtin_rig("square")
    scene = make_scene(21, "indoor", rig)
    pair = rig.pairs()[2]  # cam1 -> cam4, diagonal sqrt(2) m
    proj = pair_projection(96, kind)
    disp, valid = pair_ground_truth(scene, pair, proj)
    r_left = render_range(scene, view_camera("l", pair.left.position, pair.rotation), proj)
    formula = range_to_cylindrical_disparity if kind == "cylindrical" else range_to_cassini_disparity
    np.testing.assert_allclose(disp, formula(r_left.astype(np.float64), proj, pair.baseline), rtol=1e-4, atol=1e-4)
    assert disp.dtype == np.float32 and valid.dtype == bool and disp.shape == proj.shape
    assert 0.6 < valid.mean() < 1.0 and (disp[valid] > 0).all()
    # R's ray through (row, u - d) meets the surface at the range the triangle gives
    rays, _ = proj.rays()
    points = pair.left.position + r_left[..., None] * (rays @ pair.rotation.T)
    expected = np.linalg.norm(points - pair.right.position, axis=-1)[valid]
    rows, cols = np.nonzero(valid)
    ray_r, _ = proj.pixel_to_ray(cols - disp[valid].astype(np.float64), rows.astype(np.float64))
    seen = cast(scene.primitives, pair.right.position, ray_r @ pair.rotation.T).t
    rel = np.abs(seen - expected) / expected
    assert np.median(rel) < 1e-5 and (rel < 1e-3).mean() > 0.97


def test_occlusion_mask_matches_the_analytic_shadow():
    """A sphere between the cameras and a wall hides part of the wall from R only."""
    c, r = np.array([1.0, 0.0, 3.0]), 0.5
    scene = Scene(primitives=(Plane([0, 0, -1.0], -10.0), Sphere(c, r)), materials=MAT, max_range=100.0)
    rig = make_rig({"L": (0, 0, 0), "R": (1.0, 0, 0)})
    pair = rig.pairs()[0]
    proj = pair_projection(128, "cylindrical")
    disp, valid = pair_ground_truth(scene, pair, proj)
    r_left = render_range(scene, view_camera("l", pair.left.position, pair.rotation), proj)
    rays, _ = proj.rays()
    points = r_left[..., None] * (rays @ pair.rotation.T)
    on_wall = np.abs(points[..., 2] - 10.0) < 1e-3
    # the segment R -> P passes through the sphere?
    w = points - pair.right.position
    dist = np.linalg.norm(w, axis=-1)
    d = w / dist[..., None]
    oc = pair.right.position - c
    b = d @ oc
    disc = b * b - (oc @ oc - r * r)
    t_hit = -b - np.sqrt(np.maximum(disc, 0))
    shadow = on_wall & (disc > 0) & (t_hit > 0) & (t_hit < dist)
    assert shadow.sum() > 20  # the case is not empty
    assert not valid[shadow].any()
    lit = on_wall & ~shadow & (disc < -1e-3)  # away from the shadow's rim
    assert valid[lit].all()


def test_render_pair_is_consistent_with_pair_ground_truth():
    rig = builtin_rig("vertical")
    scene = make_scene(3, "outdoor", rig)
    pair = rig.pairs()[0]
    proj = pair_projection(64, "cassini")
    left, right, disp, valid, left_range = render_pair(scene, pair, proj)
    disp2, valid2 = pair_ground_truth(scene, pair, proj)
    np.testing.assert_allclose(disp, disp2, rtol=1e-6)
    np.testing.assert_array_equal(valid, valid2)
    assert left.shape == right.shape == (64, 32, 3) and left_range.dtype == np.float32
    assert not np.array_equal(left, right)
    _, v_sky = pair_ground_truth(scene, pair, proj, exclude_sky=True)
    assert v_sky.sum() < valid.sum()  # the sky is in the default mask and out of this one


def test_perspective_pair_disparity_is_f_b_over_z():
    rig = make_rig({"L": (0, 0, 0), "R": (0.4, 0, 0)})
    scene = make_scene(8, "indoor", rig)
    pair = rig.pairs()[0]
    proj = Perspective.from_fov(48, 64, 90.0)
    for theta in (0.0, 0.7):
        left, right, disp, valid = render_perspective_pair(scene, pair, proj, theta=theta)
        rays, _ = proj.rays()
        from mcpdepth.synth.perspective import view_rotation

        rng = render_range(scene, view_camera("l", pair.left.position, view_rotation(pair, theta)), proj)
        z = rng * rays[..., 2]
        np.testing.assert_allclose(disp, proj.fx * 0.4 / z, rtol=1e-4)
        assert left.shape == (48, 64, 3) and valid.mean() > 0.7


def test_sgbm_matches_a_rendered_cylindrical_pair():
    """The textures are rich enough for OpenCV's SGBM on a rectified cylindrical pair."""
    rig = builtin_rig("square")
    scene = make_scene(1, "indoor", rig)
    pair = rig.pairs()[0]
    proj = pair_projection(256, "cylindrical")
    left, right, disp, valid, _ = render_pair(scene, pair, proj)
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=48, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
                                 uniquenessRatio=5, mode=cv2.STEREO_SGBM_MODE_SGBM)
    est = sgbm.compute(left, right).astype(np.float32) / 16.0
    check = valid & (disp < 46) & (est > 0)
    check[:, :48] = False  # SGBM leaves the first numDisparities columns unmatched
    err = np.abs(est - disp)[check]
    assert check.sum() > 0.3 * valid[:, 48:].sum()
    assert np.median(err) < 1.0 and (err < 3).mean() > 0.8
