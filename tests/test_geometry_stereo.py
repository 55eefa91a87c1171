"""Cylinder <-> Cassini disparity conversion against the analytic Cassini disparity; range <-> z-depth."""

import math

import numpy as np
import pytest
import torch

from mcpdepth.geometry import ERP, Cassini, Cylindrical
from mcpdepth.geometry.stereo import (cassini_disparity_to_range, cassini_to_cylindrical_disparity,
                                      cylindrical_disparity_to_range, cylindrical_to_cassini_disparity,
                                      range_to_zdepth, zdepth_to_range)

H = 128
BASELINE = 0.4


def rho_of_row(height: int) -> np.ndarray:
    """A tube around the baseline: the scene point at angle theta (row) lies at rho(theta) from the baseline line."""
    theta = (np.arange(height) + 0.5) * (2 * math.pi / height) - math.pi
    return 2.0 + np.sin(theta) + 0.3 * np.cos(3 * theta)


def analytic_cassini_disparity(cas: Cassini, rho: np.ndarray) -> np.ndarray:
    """``(phi_L - phi_R) W / π`` for a point at distance ``rho`` (per row) from the baseline seen at each column."""
    phi_l = cas.column_to_phi(np.arange(cas.width, dtype=np.float64))[None]
    tan_r = np.tan(phi_l) - BASELINE / rho[:, None]
    return (phi_l - np.arctan(tan_r)) * (cas.width / math.pi)


def test_cylindrical_to_cassini_matches_the_analytic_cassini_disparity():
    cyl, cas = Cylindrical.for_pair(H), Cassini(H, H // 2)
    rho = rho_of_row(H)
    d_cyl = np.repeat((cyl.radius * BASELINE / rho)[:, None], cyl.width, axis=1)  # d = R B / rho, same along a row
    d_cas = cylindrical_to_cassini_disparity(d_cyl, cyl, cas)
    phi = cas.column_to_phi(np.arange(cas.width, dtype=np.float64))
    u_cyl = cyl.tan_phi_to_column(np.tan(phi))
    in_fov = (u_cyl >= -0.5) & (u_cyl < cyl.width - 0.5)
    expected = analytic_cassini_disparity(cas, rho)
    np.testing.assert_allclose(d_cas[:, in_fov], expected[:, in_fov], rtol=1e-9)
    assert (d_cas[:, ~in_fov] == 0).all() and in_fov.sum() > 0.6 * cas.width
    # the Cassini range formula then gives the true range rho / cos(phi_L)
    r = cassini_disparity_to_range(d_cas, cas, BASELINE)
    np.testing.assert_allclose(r[:, in_fov], (rho[:, None] / np.cos(phi)[None])[:, in_fov], rtol=1e-9)
    # torch agrees
    d_t = cylindrical_to_cassini_disparity(torch.from_numpy(d_cyl), cyl, cas)
    np.testing.assert_allclose(d_t.numpy(), d_cas, rtol=1e-12)


def test_cassini_to_cylindrical_is_its_inverse():
    cyl, cas = Cylindrical.for_pair(H), Cassini(H, H // 2)
    rho = rho_of_row(H)
    d_cas = analytic_cassini_disparity(cas, rho)
    d_cyl = cassini_to_cylindrical_disparity(d_cas, cas, cyl)
    assert d_cyl.shape == (H, cyl.width)
    np.testing.assert_allclose(d_cyl, np.repeat((cyl.radius * BASELINE / rho)[:, None], cyl.width, 1), rtol=1e-9)
    np.testing.assert_allclose(cylindrical_disparity_to_range(d_cyl, cyl, BASELINE),
                               rho[:, None] * np.sqrt(1 + cyl.column_to_tan_phi(np.arange(cyl.width))[None] ** 2),
                               rtol=1e-9)
    back = cylindrical_to_cassini_disparity(d_cyl, cyl, cas)
    keep = back > 0
    np.testing.assert_allclose(back[keep], d_cas[keep], rtol=1e-9)
    d_t = cassini_to_cylindrical_disparity(torch.from_numpy(d_cas).float(), cas, cyl)
    assert d_t.dtype == torch.float32
    np.testing.assert_allclose(d_t.numpy(), d_cyl, rtol=1e-4)


def test_conversions_keep_invalid_as_zero_and_check_shapes():
    cyl, cas = Cylindrical.for_pair(H), Cassini(H, H // 2)
    d = np.full((H, cyl.width), 3.0)
    d[5, :] = 0
    d[6, :] = np.nan
    d[7, :] = -1
    out = cylindrical_to_cassini_disparity(d, cyl, cas)
    assert (out[5:8] == 0).all() and (out[8] > 0).any()
    # a Cassini disparity the right camera cannot have seen (phi_R < -90°) is invalid
    huge = np.full((H, cas.width), float(cas.width))
    assert (cassini_to_cylindrical_disparity(huge, cas, cyl) == 0).all()
    with pytest.raises(ValueError, match="columns"):
        cylindrical_to_cassini_disparity(np.ones((H, cyl.width + 1)), cyl, cas)
    with pytest.raises(ValueError, match="row counts"):
        cassini_to_cylindrical_disparity(np.ones((H + 2, cas.width)), cas, cyl)


def test_range_zdepth_round_trip():
    rays, _ = ERP(16, 32).rays()
    rng = np.random.default_rng(0).uniform(0.5, 10, size=(16, 32))
    z = range_to_zdepth(rng, rays)
    np.testing.assert_allclose(z, rng * rays[..., 2])
    back = zdepth_to_range(z, rays)
    front = rays[..., 2] > 1e-9
    np.testing.assert_allclose(back[front], rng[front], rtol=1e-9)
    assert (back[~front] == 0).all()
