"""Per-pixel precision of a pair's candidate ranges (fusion.precision)."""

import numpy as np
import pytest
import torch

from mcpdepth.fusion.precision import range_precision
from mcpdepth.geometry.erp import ERP
from mcpdepth.synth import builtin_rig


def test_reference_pair_perpendicular_point_has_baseline_over_range_squared():
    rig = builtin_rig("square")  # cam1 at the origin, cam2 one metre along +x, cameras unrotated
    pair = next(p for p in rig.pairs() if p.name == "cam1-cam2")
    grid = ERP(32, 64)
    ranges = torch.full((32, 64), 2.0, dtype=torch.float64)
    prec = range_precision(ranges[None], [pair], rig.reference_camera, grid)[0]
    rays, _ = grid.rays(np.float64)
    s = np.sqrt(1 - rays[..., 0] ** 2)  # sine of the angle to the baseline
    # rho = r s and d rho / d r = s: precision (B s / (r s)^2)^2 = (B / (r^2 s))^2
    np.testing.assert_allclose(prec.numpy(), (1.0 / (4.0 * s)) ** 2, rtol=1e-9)
    # the pixel looking straight ahead (perpendicular to the baseline) is near (B / r^2)^2 = 1/16
    assert prec[16, 32].item() == pytest.approx(1 / 16, rel=1e-2)


def test_precision_matches_a_numerical_derivative_for_a_pair_without_the_reference():
    rig = builtin_rig("square", rotate=True, seed=3)
    ref = rig.reference_camera
    pair = next(p for p in rig.pairs() if ref.name not in (p.left.name, p.right.name))
    grid = ERP(16, 32)
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.5, 20.0, (16, 32))
    prec = range_precision(torch.from_numpy(ranges)[None], [pair], ref, grid)[0].numpy()
    rays, _ = grid.rays(np.float64)
    ray = rays @ np.asarray(ref.rotation).T
    left, right = np.asarray(pair.left.position, np.float64), np.asarray(pair.right.position, np.float64)
    b = np.linalg.norm(right - left)
    a = (right - left) / b

    def rho(r):
        v = ray * r[..., None] + np.asarray(ref.position) - left
        return np.linalg.norm(v - (v @ a)[..., None] * a, axis=-1)

    h = 1e-6
    slope = (rho(ranges + h) - rho(ranges - h)) / (2 * h)
    np.testing.assert_allclose(prec, (b * np.abs(slope) / rho(ranges) ** 2) ** 2, rtol=1e-5)
    # nearer candidates are fixed more precisely along the same ray
    nearer = range_precision(torch.from_numpy(ranges / 2)[None], [pair], ref, grid)[0].numpy()
    assert (nearer > prec).mean() > 0.95


def test_no_candidate_gives_zero_and_dtype_is_kept():
    rig = builtin_rig("triangle")
    pair = rig.pairs()[0]
    ranges = torch.zeros(8, 16, dtype=torch.float32)
    ranges[2, 3] = 1.5
    prec = range_precision(ranges[None], [pair], rig.reference_camera, ERP(8, 16))
    assert prec.dtype == torch.float32 and prec.shape == (1, 8, 16)
    assert prec[0, 2, 3] > 0 and int((prec == 0).sum()) == 8 * 16 - 1
    with pytest.raises(ValueError, match="one map per pair"):
        range_precision(ranges[None], rig.pairs()[:2], rig.reference_camera, ERP(8, 16))
