"""Analytic cases for the core projections and the pair disparity formulas (spec: conventions.md)."""

import math

import numpy as np
import pytest
import torch

from mcpdepth.geometry import ERP, Cassini, Cylindrical
from mcpdepth.geometry.stereo import (cassini_disparity_to_range, cylindrical_disparity_to_range,
                                      range_to_cassini_disparity, range_to_cylindrical_disparity)
from mcpdepth.rig import make_rig


def test_erp_analytic_directions():
    e = ERP(4, 8)
    # column u: lon = (u+0.5)/8*2pi - pi. Fractional coordinates for exact directions.
    ray, ok = e.pixel_to_ray(np.array([3.5, 5.5, 1.5, -0.5]), np.array([1.5, 1.5, 1.5, 1.5]))
    np.testing.assert_allclose(ray, [[0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-12)
    assert ok.all()
    top, _ = e.pixel_to_ray(np.array(3.5), np.array(-0.5))  # top edge looks up (-y)
    np.testing.assert_allclose(top, [0, -1, 0], atol=1e-12)


def test_erp_round_trip_torch_and_numpy_agree():
    e = ERP(32, 64)
    u, v = e.pixel_grid()
    rays, _ = e.pixel_to_ray(u, v)
    u2, v2, ok = e.ray_to_pixel(rays)
    assert ok.all() and np.abs(u2 - u).max() < 1e-9 and np.abs(v2 - v).max() < 1e-9
    rt, _ = e.pixel_to_ray(torch.from_numpy(u), torch.from_numpy(v))
    np.testing.assert_allclose(rt.numpy(), rays, atol=1e-12)


def test_cylinder_defaults_and_fov():
    c = Cylindrical.for_pair(1024)
    assert c.width == 512 and math.isclose(c.radius, 1024 / (2 * math.pi))
    assert math.isclose(c.fov_deg, math.degrees(2 * math.atan(math.pi / 2)), rel_tol=1e-12)
    # the optical axis of the middle row (theta=0) is +z
    ray, _ = c.pixel_to_ray(np.array(255.5), np.array(511.5))
    np.testing.assert_allclose(ray, [0, 0, 1], atol=1e-12)


def _triangulate(c_l, d_l, c_r, d_r) -> np.ndarray:
    """Midpoint of the shortest segment between the rays ``c_l + s d_l`` and ``c_r + t d_r``."""
    a = np.stack([d_l, -d_r], axis=1)
    s, t = np.linalg.lstsq(a, c_r - c_l, rcond=None)[0]
    return 0.5 * ((c_l + s * d_l) + (c_r + t * d_r))


@pytest.mark.parametrize("proj", [Cylindrical.for_pair(512), Cassini(512, 256)], ids=["cylindrical", "cassini"])
def test_disparity_matches_triangulation(proj):
    """A point on an L pixel center: its R column gives d, and the library's range of d is the true range."""
    rig = make_rig({"a": (0.1, 0.0, 0.2), "b": (0.4, 0.2, -0.3)})
    pair = rig.pairs()[0]
    to_range = cylindrical_disparity_to_range if isinstance(proj, Cylindrical) else cassini_disparity_to_range
    gen = np.random.default_rng(0)
    cols = gen.integers(proj.width // 8, proj.width - proj.width // 8, size=25)
    rows = gen.integers(0, proj.height, size=25)
    ranges = gen.uniform(0.5, 30.0, size=25)
    checked = 0
    for u0, v0, r_true in zip(cols, rows, ranges):
        ray_l, _ = proj.pixel_to_ray(np.float64(u0), np.float64(v0))  # pair frame
        point = pair.left.position + pair.rotation @ (r_true * ray_l)  # rig frame
        d_r = pair.rotation.T @ (point - pair.right.position)
        u_r, v_r, ok = proj.ray_to_pixel(d_r / np.linalg.norm(d_r))
        if not ok:
            continue  # R sees it outside the cylinder's FoV
        assert abs(v_r - v0) < 1e-9  # epipolar lines are rows
        d = u0 - u_r
        assert d > 0
        dmap = np.zeros((1, proj.width))
        dmap[0, u0] = d
        r_lib = to_range(dmap, proj, pair.baseline)[0, u0]
        assert abs(r_lib - r_true) / r_true < 1e-6
        # and the same point triangulated from the two pixels' rays
        ray_r, _ = proj.pixel_to_ray(np.float64(u_r), np.float64(v_r))
        tri = _triangulate(pair.left.position, pair.rotation @ ray_l, pair.right.position, pair.rotation @ ray_r)
        assert abs(np.linalg.norm(tri - pair.left.position) - r_lib) / r_true < 1e-6
        checked += 1
    assert checked >= 15


@pytest.mark.parametrize("proj", [Cylindrical.for_pair(256), Cassini(256, 128)], ids=["cylindrical", "cassini"])
def test_disparity_range_round_trip(proj):
    rng = np.random.default_rng(1).uniform(0.5, 50, size=(256, proj.width))
    to_d = range_to_cylindrical_disparity if isinstance(proj, Cylindrical) else range_to_cassini_disparity
    to_r = cylindrical_disparity_to_range if isinstance(proj, Cylindrical) else cassini_disparity_to_range
    d = to_d(rng, proj, 0.5)
    assert (d > 0).all()
    np.testing.assert_allclose(to_r(d, proj, 0.5), rng, rtol=1e-9)
    dt = to_d(torch.from_numpy(rng), proj, 0.5)
    np.testing.assert_allclose(dt.numpy(), d, rtol=1e-9)
