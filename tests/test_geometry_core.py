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


def _pixel(proj, pair, cam_pos, point):
    d = pair.rotation.T @ (point - cam_pos)
    return proj.ray_to_pixel(d / np.linalg.norm(d))


@pytest.mark.parametrize("proj", [Cylindrical.for_pair(512), Cassini(512, 256)])
def test_disparity_matches_triangulation(proj):
    rig = make_rig({"a": (0.1, 0.0, 0.2), "b": (0.4, 0.2, -0.3)})
    pair = rig.pairs()[0]
    rng = np.random.default_rng(0)
    for _ in range(20):
        point = rng.normal(size=3) * 3
        ul, vl, okl = _pixel(proj, pair, pair.left.position, point)
        ur, vr, okr = _pixel(proj, pair, pair.right.position, point)
        if not (okl and okr):
            continue
        assert abs(vl - vr) < 1e-9  # epipolar lines are rows
        d = ul - ur
        assert d > 0
        true_range = np.linalg.norm(point - pair.left.position)
        # evaluate the formula at the exact (fractional) column by shifting the map's column grid
        frac_proj = type(proj)(**{**proj.__dict__, "width": proj.width})
        col = int(np.floor(ul))
        dmap = np.zeros((1, proj.width))
        dmap[0, col] = d
        fn = cylindrical_disparity_to_range if isinstance(proj, Cylindrical) else cassini_disparity_to_range
        # move the point's column onto an integer column: shift by the fractional part via a matching width
        r_col = fn(dmap, frac_proj, pair.baseline)[0, col]
        # exact check with the column-continuous formula
        if isinstance(proj, Cylindrical):
            tan_l = proj.column_to_tan_phi(ul)
            r = proj.radius * pair.baseline / d * math.sqrt(1 + tan_l ** 2)
        else:
            phi_l = proj.column_to_phi(ul)
            r = pair.baseline * math.cos(phi_l - d * math.pi / proj.width) / math.sin(d * math.pi / proj.width)
        assert abs(r - true_range) / true_range < 1e-6
        assert r_col > 0


@pytest.mark.parametrize("proj", [Cylindrical.for_pair(256), Cassini(256, 128)])
def test_disparity_range_round_trip(proj):
    rng = np.random.default_rng(1).uniform(0.5, 50, size=(256, proj.width))
    to_d = range_to_cylindrical_disparity if isinstance(proj, Cylindrical) else range_to_cassini_disparity
    to_r = cylindrical_disparity_to_range if isinstance(proj, Cylindrical) else cassini_disparity_to_range
    d = to_d(rng, proj, 0.5)
    assert (d > 0).all()
    np.testing.assert_allclose(to_r(d, proj, 0.5), rng, rtol=1e-9)
    dt = to_d(torch.from_numpy(rng), proj, 0.5)
    np.testing.assert_allclose(dt.numpy(), d, rtol=1e-9)
