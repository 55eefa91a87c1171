"""Equidistant and OpenCV (Kannala-Brandt) fisheye projections: analytic cases, round trips, OpenCV parity, rig fields."""

import math

import cv2
import numpy as np
import pytest
import torch

from mcpdepth.cameras import camera_projection
from mcpdepth.errors import InputError
from mcpdepth.geometry.fisheye import Equidistant, KannalaBrandt
from mcpdepth.rig import rig_from_json

K4 = (0.04, -0.012, 0.003, -0.0004)


def _kb(**kw):
    base = dict(height=300, width=400, fx=110.0, fy=112.0, cx=201.3, cy=148.7, k=K4, fov_deg=200.0)
    return KannalaBrandt(**{**base, **kw})


def _random_rays(n, max_angle, seed=0):
    rng = np.random.default_rng(seed)
    theta = np.arccos(1 - rng.uniform(0, 1, n) * (1 - math.cos(max_angle)))
    psi = rng.uniform(-math.pi, math.pi, n)
    return np.stack([np.sin(theta) * np.cos(psi), np.sin(theta) * np.sin(psi), np.cos(theta)], -1)


def test_equidistant_analytic():
    e = Equidistant(height=200, width=200, fx=50.0, fy=50.0, cx=99.5, cy=99.5, fov_deg=190.0)
    rays = np.array([[0, 0, 1.0], [1, 0, 0], [0, -1, 0], [math.sin(0.3), 0, math.cos(0.3)]])
    u, v, ok = e.ray_to_pixel(rays)
    np.testing.assert_allclose(u, [99.5, 99.5 + 50 * math.pi / 2, 99.5, 99.5 + 50 * 0.3], atol=1e-12)
    np.testing.assert_allclose(v, [99.5, 99.5, 99.5 - 50 * math.pi / 2, 99.5], atol=1e-12)
    assert ok.all()
    # 95° off axis (behind the image plane) is inside a 190° lens, 96° is not
    behind = np.array([[math.sin(math.radians(a)), 0, math.cos(math.radians(a))] for a in (94.9, 95.1)])
    assert e.ray_to_pixel(behind)[2].tolist() == [True, False]


def test_kannala_brandt_analytic_radius():
    kb = _kb()
    theta = 0.7
    td = theta * (1 + K4[0] * theta**2 + K4[1] * theta**4 + K4[2] * theta**6 + K4[3] * theta**8)
    u, v, ok = kb.ray_to_pixel(np.array([0.0, math.sin(theta), math.cos(theta)]))
    assert ok and abs(u - kb.cx) < 1e-12 and abs(v - (kb.cy + kb.fy * td)) < 1e-12
    ray, ok = kb.pixel_to_ray(np.array(kb.cx), np.array(kb.cy + kb.fy * td))
    np.testing.assert_allclose(ray, [0, math.sin(theta), math.cos(theta)], atol=1e-12)


@pytest.mark.parametrize("alpha", [0.0, 0.01])
def test_matches_opencv_fisheye(alpha):
    kb = _kb(alpha=alpha)
    rays = _random_rays(500, math.radians(80))
    u, v, ok = kb.ray_to_pixel(rays)
    K = np.array([[kb.fx, kb.fx * alpha, kb.cx], [0, kb.fy, kb.cy], [0, 0, 1]])
    ref, _ = cv2.fisheye.projectPoints(rays[None], np.zeros(3), np.zeros(3), K, np.array(K4), alpha=alpha)
    inside = ok
    assert inside.mean() > 0.5
    np.testing.assert_allclose(np.stack([u, v], -1)[inside], ref[0][inside], atol=1e-6)
    if alpha == 0:  # cv2.fisheye.undistortPoints ignores the skew, so it inverts projectPoints only without it
        und = cv2.fisheye.undistortPoints(ref.astype(np.float64), K, np.array(K4))[0]
        ray, _ = kb.pixel_to_ray(ref[0][:, 0], ref[0][:, 1])
        np.testing.assert_allclose(ray[:, :2] / ray[:, 2:], und, atol=1e-6)


@pytest.mark.parametrize("proj", [_kb(), Equidistant(height=240, width=320, fx=60.0, fy=60.5, cx=160.2, cy=119.1,
                                                     fov_deg=220.0)])
def test_round_trips_numpy_and_torch(proj):
    u, v = proj.pixel_grid()
    rays, ok = proj.pixel_to_ray(u, v)
    assert 0.3 < ok.mean() < 1.0  # the FoV circle cuts the image
    u2, v2, ok2 = proj.ray_to_pixel(rays)
    assert ok2[ok].all()
    assert np.abs(u2 - u)[ok].max() < 1e-9 and np.abs(v2 - v)[ok].max() < 1e-9
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
    r = _random_rays(2000, proj.max_theta * 0.999, seed=1)
    pu, pv, pok = proj.ray_to_pixel(r)
    back, bok = proj.pixel_to_ray(pu, pv)
    assert (bok == pok).all()
    assert np.abs(back - r)[pok].max() < 1e-9
    rt, okt = proj.pixel_to_ray(torch.from_numpy(u), torch.from_numpy(v))
    np.testing.assert_allclose(rt.numpy(), rays, atol=1e-12)
    assert (okt.numpy() == ok).all()
    ut, vt, _ = proj.ray_to_pixel(torch.from_numpy(r).float())
    np.testing.assert_allclose(ut.numpy(), pu, atol=2e-3)


def test_fov_mask_and_monotonic_cut():
    kb = _kb(fov_deg=180.0)
    assert math.isclose(kb.max_theta, math.pi / 2)
    edge = np.array([[math.sin(a), 0, math.cos(a)] for a in (math.radians(89.9), math.radians(90.1))])
    assert kb.ray_to_pixel(edge)[2].tolist() == [True, False]
    # a strongly negative k1 makes theta_d fold back: the valid cone stops at the fold
    fold = _kb(k=(-0.25, 0.0, 0.0, 0.0), fov_deg=300.0)
    assert abs(fold.max_theta - math.sqrt(1 / 0.75)) < 2e-3
    r, ok = fold.pixel_to_ray(np.array([fold.cx + fold.fx * 2.0]), np.array([fold.cy]))
    assert not ok[0]


def test_scaled_matches_resized_pixel_centers():
    kb = _kb()
    small = kb.scaled(75, 100)
    rays = _random_rays(300, math.radians(95), seed=3)
    u, v, _ = kb.ray_to_pixel(rays)
    us, vs, _ = small.ray_to_pixel(rays)
    np.testing.assert_allclose(us, (u + 0.5) / 4 - 0.5, atol=1e-9)
    np.testing.assert_allclose(vs, (v + 0.5) / 4 - 0.5, atol=1e-9)


def _cam(**fields):
    base = {"name": "f", "model": "opencv_fisheye", "fx": 100.0, "fy": 100.0, "cx": 199.5, "cy": 149.5,
            "k": list(K4), "fov_deg": 200, "image_size": [400, 300], "position": [0, 0, 0],
            "rotation": np.eye(3).tolist()}
    base.update(fields)
    return {k: v for k, v in base.items() if v is not None}


def _rig(**fields):
    other = {"name": "e", "model": "erp", "position": [0.3, 0, 0], "rotation": np.eye(3).tolist()}
    return rig_from_json({"cameras": [_cam(**fields), other]}, "rig.json")


def test_rig_fields_build_the_projection_and_rescale():
    cam = _rig().camera("f")
    full = camera_projection(cam, 300, 400)
    assert isinstance(full, KannalaBrandt) and full.k == K4 and full.fx == 100.0
    half = camera_projection(cam, 150, 200)
    assert math.isclose(half.fx, 50.0) and math.isclose(half.cx, (199.5 + 0.5) / 2 - 0.5)
    eq = _rig(model="equidistant", k=None).camera("f")
    assert type(camera_projection(eq, 300, 400)) is Equidistant
    with pytest.raises(InputError, match="aspect ratio"):
        camera_projection(cam, 300, 300)


@pytest.mark.parametrize("fields, message", [
    ({"fx": None}, "missing field 'fx'"),
    ({"fy": -3}, "fy must be positive"),
    ({"k": [0.1, 0.2]}, "k must be a list of 4"),
    ({"fov_deg": 400}, "fov_deg must be in"),
    ({"cx": "centre"}, "cx must be a finite number"),
    ({"image_size": [400]}, "image_size must be"),
    ({"model": "equidistant"}, "has no 'k'"),
])
def test_bad_fields_raise_one_line_input_errors(fields, message):
    with pytest.raises(InputError, match=message) as e:
        _rig(**fields)
    assert "rig.json" in str(e.value) and "\n" not in str(e.value)
