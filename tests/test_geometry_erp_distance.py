"""erp_angular_distance: the angle on the sphere to the nearest masked ERP pixel, across the poles and the seam."""

import numpy as np
import pytest

from mcpdepth.geometry.erp import ERP, erp_angular_distance


def _angle_to(grid: ERP, v: int, u: int) -> np.ndarray:
    """Exact great-circle angle (degrees) from every pixel of ``grid`` to pixel ``(v, u)``."""
    rays = grid.rays(np.float64)[0]
    return np.degrees(np.arccos(np.clip(rays @ rays[v, u], -1, 1)))


@pytest.mark.parametrize("v, u", [(3, 0), (100, 700), (255, 1023), (509, 400)])
def test_matches_the_great_circle_angle_to_one_pixel(v, u):
    grid = ERP(512, 1024)
    mask = np.zeros(grid.shape, bool)
    mask[v, u] = True
    got = erp_angular_distance(mask)
    exact = _angle_to(grid, v, u)
    assert got.shape == grid.shape and got.dtype == np.float32
    # the cells are 1.4 x 1.4 degrees at 128 cell rows: within one cell's diagonal
    assert np.abs(got - exact).max() < 2.1
    assert got[v, u] < 2.1


def test_across_the_pole_is_near_where_the_erp_distance_is_far():
    # a measurement 3.7 degrees from the zenith: the pixel opposite it in longitude is 7.4 degrees away on the
    # sphere, but 512 columns (180 degrees of ERP pixel distance) away in the image
    mask = np.zeros((512, 1024), bool)
    mask[10, 0] = True
    got = erp_angular_distance(mask)
    assert abs(got[10, 512] - 7.4) < 2.0
    assert abs(got[511, 0] - 176.3) < 2.0  # the nadir side: nearly the antipode


def test_columns_wrap_at_the_seam():
    mask = np.zeros((64, 128), bool)
    mask[32, 0] = True
    got = erp_angular_distance(mask, cell_rows=64)
    assert got[32, 127] == pytest.approx(got[32, 1], abs=1e-4)
    assert got[32, 127] < 3.0


def test_empty_mask_is_infinite_and_full_mask_is_zero():
    assert np.isinf(erp_angular_distance(np.zeros((32, 64), bool))).all()
    assert erp_angular_distance(np.ones((32, 64), bool)).max() < 1e-3


def test_odd_sizes_and_a_bad_shape():
    mask = np.zeros((130, 250), bool)
    mask[65, 10] = True
    got = erp_angular_distance(mask, cell_rows=32)
    assert got.shape == (130, 250)
    assert np.abs(got - _angle_to(ERP(130, 250), 65, 10)).max() < 2 * 180 / 32 * 1.5
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        erp_angular_distance(np.zeros((2, 3, 4), bool))
