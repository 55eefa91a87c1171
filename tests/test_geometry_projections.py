"""Every projection: analytic pixel <-> ray cases (seams, poles, edges), round trips, numpy == torch, gradients."""

import math

import numpy as np
import pytest
import torch

from mcpdepth.geometry import ERP, Cassini, Cubemap, Cylindrical, Perspective

S2 = math.sqrt(0.5)

# (projection, [(u, v, expected ray)]) in index coordinates; pixel j covers [j - 0.5, j + 0.5)
ANALYTIC = {
    "erp": (ERP(8, 16), [
        (7.5, 3.5, (0, 0, 1)),  # image center looks forward
        (11.5, 3.5, (1, 0, 0)),  # right half looks toward +x
        (3.5, 3.5, (-1, 0, 0)),
        (-0.5, 3.5, (0, 0, -1)),  # the seam behind the camera, both of its sides
        (15.5, 3.5, (0, 0, -1)),
        (7.5, -0.5, (0, -1, 0)),  # top edge: the up pole (-y)
        (2.0, 7.5, (0, 1, 0)),  # bottom edge: the down pole, whatever the column
        (9.5, 1.5, (S2 * S2, -S2, S2 * S2)),  # lon 45°, lat 45°
    ]),
    "cassini": (Cassini(8, 4), [
        (1.5, 3.5, (0, 0, 1)),  # phi = 0, theta = 0: the middle looks along +z
        (3.5, 3.5, (1, 0, 0)),  # right edge: along the baseline toward R
        (-0.5, 1.5, (-1, 0, 0)),  # left edge: toward -x, whatever the row
        (1.5, 1.5, (0, -1, 0)),  # theta = -90°: up (-y) for a y-down pair frame
        (1.5, 5.5, (0, 1, 0)),
        (1.5, -0.5, (0, 0, -1)),  # theta = ±180° at the row seam, both of its sides
        (1.5, 7.5, (0, 0, -1)),
        (2.5, 3.5, (S2, 0, S2)),  # phi = 45°
    ]),
    "cylindrical": (Cylindrical(8, 4, radius=2.0), [
        (1.5, 3.5, (0, 0, 1)),
        (3.5, 3.5, (S2, 0, S2)),  # R tan(phi) = 2 columns right of the center: phi = 45°
        (-0.5, 3.5, (-S2, 0, S2)),
        (1.5, 1.5, (0, -1, 0)),
        (1.5, -0.5, (0, 0, -1)),  # row seam
        (1.5, 7.5, (0, 0, -1)),
        (3.5, 5.5, (S2, S2, 0)),
    ]),
    "perspective": (Perspective.from_fov(4, 6, 90.0), [
        (2.5, 1.5, (0, 0, 1)),  # principal point (W-1)/2, (H-1)/2
        (5.5, 1.5, (S2, 0, S2)),  # right outer edge at 45° for a 90° FoV
        (-0.5, 1.5, (-S2, 0, S2)),
        (2.5, 4.5, (0, S2, S2)),  # f = 3 px, so 3 px below the principal point is 45°
    ]),
}


@pytest.mark.parametrize("name", list(ANALYTIC))
def test_analytic_pixel_to_ray_and_back(name):
    proj, cases = ANALYTIC[name]
    u = np.array([c[0] for c in cases], dtype=np.float64)
    v = np.array([c[1] for c in cases], dtype=np.float64)
    expected = np.array([c[2] for c in cases], dtype=np.float64)
    rays, _ = proj.pixel_to_ray(u, v)
    np.testing.assert_allclose(rays, expected, atol=1e-12)
    # back: the pixel found has the same ray (at poles, seams and baseline ends the pixel is not unique)
    u2, v2, _ = proj.ray_to_pixel(expected)
    rays2, _ = proj.pixel_to_ray(u2, v2)
    np.testing.assert_allclose(rays2, expected, atol=1e-9)


def test_cubemap_analytic_face_centers_and_corner():
    cube = Cubemap.from_face_size(4, "dice")
    centers = {"F": (0, 0, 1), "R": (1, 0, 0), "B": (0, 0, -1), "L": (-1, 0, 0), "U": (0, -1, 0), "D": (0, 1, 0)}
    for face, ray in centers.items():
        r0, c0 = cube.face_origin(face)
        got, ok = cube.pixel_to_ray(np.float64(c0 + 1.5), np.float64(r0 + 1.5))
        np.testing.assert_allclose(got, ray, atol=1e-12)
        u, v, ok2 = cube.ray_to_pixel(np.array(ray, dtype=np.float64))
        assert ok and ok2 and (u, v) == pytest.approx((c0 + 1.5, r0 + 1.5), abs=1e-12)
    # F's top-right pixel edge corner: the cube corner (1, -1, 1)
    r0, c0 = cube.face_origin("F")
    got, ok = cube.pixel_to_ray(np.float64(c0 + 3.5 - 1e-9), np.float64(r0 - 0.5))
    np.testing.assert_allclose(got, np.array([1, -1, 1]) / math.sqrt(3), atol=1e-8)
    # ... which is also R's top-left corner, across the cell boundary at u = c0 + 3.5
    got_r, ok_r = cube.pixel_to_ray(np.float64(c0 + 3.5), np.float64(r0 - 0.5))
    np.testing.assert_allclose(got_r, np.array([1, -1, 1]) / math.sqrt(3), atol=1e-12)
    assert ok and ok_r
    # U is seen from below: its bottom row looks toward +z, its right column toward +x
    r0, c0 = cube.face_origin("U")
    bottom, _ = cube.pixel_to_ray(np.float64(c0 + 1.5), np.float64(r0 + 3.5))
    right, _ = cube.pixel_to_ray(np.float64(c0 + 3.5 - 1e-12), np.float64(r0 + 1.5))
    np.testing.assert_allclose(bottom, np.array([0, -1, 1]) / math.sqrt(2), atol=1e-12)
    np.testing.assert_allclose(right, np.array([1, -1, 0]) / math.sqrt(2), atol=1e-10)


PROJECTIONS = {
    "erp": ERP(16, 32),
    "cassini": Cassini(32, 16),
    "cylindrical": Cylindrical.for_pair(32),
    "cylindrical_narrow": Cylindrical.for_pair(32, fov_deg=60),
    "perspective": Perspective(12, 20, fx=9.0, fy=11.0, cx=10.3, cy=5.2),
    "cubemap_dice": Cubemap.from_face_size(6, "dice"),
    "cubemap_horizontal": Cubemap.from_face_size(6, "horizontal"),
}


@pytest.mark.parametrize("name", list(PROJECTIONS))
def test_pixel_ray_pixel_round_trip(name):
    proj = PROJECTIONS[name]
    u, v = proj.pixel_grid()
    # centers and random fractional positions inside the pixels
    jitter = np.random.default_rng(0).uniform(-0.45, 0.45, size=(2, *u.shape))
    for jittered, (du, dv) in ((False, (0.0, 0.0)), (True, jitter)):
        rays, valid = proj.pixel_to_ray(u + du, v + dv)
        assert np.allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
        u2, v2, ok = proj.ray_to_pixel(rays)
        if isinstance(proj, Cubemap) and jittered:
            # ray_to_pixel clamps to the outermost pixel centers of a face (no mixing of cells)
            s = proj.face_size
            exp_u = np.floor((u + 0.5) / s) * s + np.clip(np.mod(u + du + 0.5, s) - 0.5, 0, s - 1)
            exp_v = np.floor((v + 0.5) / s) * s + np.clip(np.mod(v + dv + 0.5, s) - 0.5, 0, s - 1)
        else:
            exp_u, exp_v = u + du, v + dv
        assert ok[valid].all()
        assert np.abs(u2 - exp_u)[valid].max() < 1e-9 and np.abs(v2 - exp_v)[valid].max() < 1e-9


@pytest.mark.parametrize("name", list(PROJECTIONS))
def test_numpy_and_torch_agree(name):
    proj = PROJECTIONS[name]
    u, v = proj.pixel_grid()
    rays, valid = proj.pixel_to_ray(u, v)
    rt, vt = proj.pixel_to_ray(torch.from_numpy(u), torch.from_numpy(v))
    assert rt.dtype == torch.float64 and torch.equal(vt, torch.from_numpy(valid))
    np.testing.assert_allclose(rt.numpy(), rays, atol=1e-12)
    ut, vtt, okt = proj.ray_to_pixel(torch.from_numpy(rays))
    un, vn, okn = proj.ray_to_pixel(rays)
    np.testing.assert_allclose(ut.numpy(), un, atol=1e-9)
    np.testing.assert_allclose(vtt.numpy(), vn, atol=1e-9)
    assert torch.equal(okt, torch.from_numpy(np.asarray(okn)))
    # float32 tensors stay float32
    r32, _ = proj.pixel_to_ray(torch.from_numpy(u).float(), torch.from_numpy(v).float())
    assert r32.dtype == torch.float32


@pytest.mark.parametrize("name", list(PROJECTIONS))
def test_gradients_flow(name):
    proj = PROJECTIONS[name]
    gen = torch.Generator().manual_seed(0)
    # interior points of the image (away from poles and the dice's empty cells)
    s = proj.face_size if isinstance(proj, Cubemap) else None
    if s is not None:
        r0, c0 = proj.face_origin("F")
        u = c0 + 1 + torch.rand(8, generator=gen, dtype=torch.float64) * (s - 2)
        v = r0 + 1 + torch.rand(8, generator=gen, dtype=torch.float64) * (s - 2)
    else:
        u = 1 + torch.rand(8, generator=gen, dtype=torch.float64) * (proj.width - 2)
        v = 1 + torch.rand(8, generator=gen, dtype=torch.float64) * (proj.height - 2)
    u.requires_grad_(True)
    v.requires_grad_(True)
    rays, valid = proj.pixel_to_ray(u, v)
    assert valid.all()
    (rays * torch.tensor([0.3, -0.5, 0.7], dtype=torch.float64)).sum().backward()
    assert torch.isfinite(u.grad).all() and torch.isfinite(v.grad).all()
    assert (u.grad.abs() + v.grad.abs()).min() > 0
    # and back: d(pixel)/d(ray), checked against finite differences
    ray0 = rays.detach().clone().requires_grad_(True)
    pu, pv, _ = proj.ray_to_pixel(ray0)
    (pu + 2 * pv).sum().backward()
    eps = 1e-6
    for k in range(3):
        delta = torch.zeros(3, dtype=torch.float64)
        delta[k] = eps
        up, vp, _ = proj.ray_to_pixel(ray0.detach() + delta)
        um, vm, _ = proj.ray_to_pixel(ray0.detach() - delta)
        fd = ((up + 2 * vp) - (um + 2 * vm)) / (2 * eps)
        torch.testing.assert_close(ray0.grad[:, k], fd, rtol=1e-4, atol=1e-4)


def test_validity_masks():
    cyl = Cylindrical.for_pair(32, fov_deg=60)
    # rays outside the cylinder's FoV and along the baseline are invalid
    rays = np.array([[0, 0, 1], [math.sin(math.radians(40)), 0, math.cos(math.radians(40))], [1, 0, 0]], float)
    _, _, ok = cyl.ray_to_pixel(rays)
    assert ok.tolist() == [True, False, False]
    # Cassini and ERP cover the whole sphere, the baseline ends included
    for proj in (Cassini(32, 16), ERP(16, 32)):
        _, _, ok = proj.ray_to_pixel(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]]))
        assert ok.all()
    # a perspective camera does not see behind itself; pixels off the image have valid=False
    persp = Perspective.from_fov(10, 10, 60)
    _, _, ok = persp.ray_to_pixel(np.array([[0, 0, -1.0], [0, 0, 1.0], [1.0, 0, 0.2]]))
    assert ok.tolist() == [False, True, False]
    _, okp = persp.pixel_to_ray(np.array([-0.6, 9.4, 9.6]), np.array([0.0, 0.0, 0.0]))
    assert okp.tolist() == [False, True, False]
    # zero and non-finite rays are invalid everywhere
    for proj in PROJECTIONS.values():
        _, _, ok = proj.ray_to_pixel(np.array([[0.0, 0, 0], [np.nan, 0, 1]]))
        assert not ok.any()


def test_periodic_axes_wrap_but_others_do_not():
    erp, cas = ERP(16, 32), Cassini(32, 16)
    _, ok = erp.pixel_to_ray(np.array([-3.0, 40.0, 5.0]), np.array([5.0, 5.0, 16.0]))
    assert ok.tolist() == [True, True, False]  # columns wrap, rows do not
    _, ok = cas.pixel_to_ray(np.array([5.0, 5.0, 16.0]), np.array([-3.0, 40.0, 5.0]))
    assert ok.tolist() == [True, True, False]
    # a column beyond the seam gives the same ray as its wrapped column
    a, _ = erp.pixel_to_ray(np.array(33.25), np.array(4.0))
    b, _ = erp.pixel_to_ray(np.array(1.25), np.array(4.0))
    np.testing.assert_allclose(a, b, atol=1e-12)
