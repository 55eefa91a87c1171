"""Pair rectification: rotated cameras seeing a scene rectify into row-aligned pair images with the
analytic disparity (a tube around the baseline has constant cylindrical disparity R B / rho)."""

import math

import numpy as np
import pytest
import torch

from mcpdepth.geometry import ERP, Cassini, Cylindrical
from mcpdepth.pairs import pair_projection, rectification_map, rectify, rectify_pair
from mcpdepth.rig import make_rig

RHO = 1.0  # the tube's radius around the baseline line, m


def rig_with_rotated_cameras():
    def rot(axis, a):
        axis = np.asarray(axis, float) / np.linalg.norm(axis)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k

    return make_rig({"L": (0.2, -0.1, 0.3), "R": (0.55, 0.05, 0.05)},
                    rotations={"L": rot((0.2, 1, 0.1), 0.5), "R": rot((1, 0.3, -0.2), -0.4)})


def texture(s, theta):
    return 0.5 + 0.3 * np.sin(1.5 * s) + 0.15 * np.cos(theta)


def render_tube(camera, pair, erp: ERP) -> np.ndarray:
    """ERP image of ``camera`` looking at the textured tube of radius RHO around the pair's baseline."""
    rays, _ = erp.rays()
    d = rays @ pair.camera_to_pair(camera).T  # pair-frame directions
    origin = pair.rotation.T @ (camera.position - pair.left.position)  # (0, 0, 0) or (B, 0, 0)
    t = RHO / np.maximum(np.hypot(d[..., 1], d[..., 2]), 1e-9)
    s = origin[0] + t * d[..., 0]
    return texture(s, np.arctan2(d[..., 1], d[..., 2])).astype(np.float32)


def test_tube_rectifies_to_constant_cylindrical_disparity():
    rig = rig_with_rotated_cameras()
    pair = rig.pairs()[0]
    erp = ERP(96, 192)
    cyl = pair_projection(192)
    left, right = rectify_pair(render_tube(pair.left, pair, erp), render_tube(pair.right, pair, erp), pair, cyl)
    d = cyl.radius * pair.baseline / RHO
    # L's pair image holds the texture at s = RHO tan(phi), theta of the row
    u, v = cyl.pixel_grid()
    theta = (v + 0.5) * 2 * math.pi / cyl.height - math.pi
    tan_phi = cyl.column_to_tan_phi(u)
    np.testing.assert_allclose(left, texture(RHO * tan_phi, theta), atol=3e-3)
    # a point at column u in L is at u - d in R, on the same row
    cols = np.arange(cyl.width, dtype=np.float64)
    shifted = np.stack([np.interp(cols - d, cols, row) for row in right])
    keep = (cols - d >= 0)[None].repeat(cyl.height, 0)
    assert np.abs(shifted - left)[keep].max() < 4e-3
    # with the wrong disparity the images do not match
    wrong = np.stack([np.interp(cols - d - 3, cols, row) for row in right])
    assert np.abs(wrong - left)[keep & (cols - d - 3 >= 0)[None]].mean() > 5 * np.abs(shifted - left)[keep].mean()


def test_scene_at_infinity_rectifies_to_identical_images():
    """Far away, both cameras see the same world directions: zero disparity in Cassini and cylinder alike."""
    rig = rig_with_rotated_cameras()
    pair = rig.pairs()[0]
    erp = ERP(48, 96)
    rays, _ = erp.rays()

    def sky(camera):
        w = rays @ camera.rotation.T  # world directions
        return (0.5 + 0.3 * w[..., 0] - 0.2 * w[..., 1] * w[..., 2]).astype(np.float32)

    for kind in ("cylindrical", "cassini"):
        dst = pair_projection(96, kind)
        a, b = rectify_pair(sky(pair.left), sky(pair.right), pair, dst)
        assert np.abs(a - b).max() < 5e-3


def test_pair_projection_defaults():
    cyl = pair_projection(1024)
    assert isinstance(cyl, Cylindrical) and cyl.shape == (1024, 512)
    assert math.isclose(cyl.fov_deg, math.degrees(2 * math.atan(math.pi / 2)))
    assert pair_projection(1024, "cassini") == Cassini(1024, 512)
    narrow = pair_projection(1024, fov_deg=90)
    assert narrow.width == round(2 * 1024 / (2 * math.pi)) and math.isclose(narrow.radius, 1024 / (2 * math.pi))
    with pytest.raises(ValueError):
        pair_projection(1024, "fisheye")
    with pytest.raises(ValueError):
        pair_projection(1024, fov_deg=180)


def test_rectification_maps_are_cached_and_torch_matches_numpy():
    rig = rig_with_rotated_cameras()
    pair = rig.pairs()[0]
    cyl = pair_projection(64)
    m = rectification_map(pair.left, (32, 64), pair, cyl)
    assert rectification_map(pair.left, (32, 64), pair, cyl) is m
    assert rectification_map(pair.right, (32, 64), pair, cyl) is not m
    img = np.random.default_rng(0).uniform(size=(32, 64, 3)).astype(np.float32)
    a = rectify(img, pair.left, pair, cyl, mode="nearest")
    b = rectify(torch.from_numpy(img).permute(2, 0, 1)[None], pair.left, pair, cyl, mode="nearest")
    assert b.shape == (1, 3, 64, 32)
    agree = (a == b[0].permute(1, 2, 0).numpy()).all(-1)
    assert agree.mean() > 0.98  # all but exact rounding ties
