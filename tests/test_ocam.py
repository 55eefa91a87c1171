"""OCamCalib (Scaramuzza) projection: axis convention, analytic pinhole case, round trips, rescaling, the real files."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from mcpdepth.cameras import camera_projection
from mcpdepth.errors import InputError
from mcpdepth.geometry.ocam import OCam, polyval
from mcpdepth.geometry.perspective import Perspective
from mcpdepth.rig import rig_from_json

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "sweepnet-real-indoor"


def _fit_invpol(pol, max_angle, degree=12):
    """A world2cam polynomial for ``pol``, as OCamCalib fits one (angle t = atan(z/norm) -> radius)."""
    r = np.linspace(0, 2000, 20001)
    t = np.arctan2(np.polynomial.polynomial.polyval(r, pol), r)
    keep = np.arctan2(r, -np.polynomial.polynomial.polyval(r, pol)) <= max_angle + 0.05
    return tuple(np.polynomial.polynomial.polyfit(t[keep], r[keep], degree))


def _equidistant_pol(f, r_max):
    """cam2world polynomial of an equidistant lens (angle = r / f): z = -r / tan(r / f), fitted up to ``r_max``."""
    r = np.linspace(1e-3, r_max, 2000)
    return tuple(np.polynomial.polynomial.polyfit(r, -r / np.tan(r / f), 6))


POL = _equidistant_pol(170.0, 360.0)  # 100° off axis at r ~ 297 px: the 200° circle cuts a 640 x 480 image
FISHEYE = dict(height=480, width=640, pol=POL, invpol=_fit_invpol(POL, math.radians(100)), xc=241.3, yc=318.7,
               c=1.001, d=-0.012, e=0.015, fov_deg=200.0)


def test_axis_convention_matches_ours():
    o = OCam(**FISHEYE)
    # center looks forward; below the center (larger row) looks down (+y); right of it (larger column) looks +x
    rays, ok = o.pixel_to_ray(np.array([o.yc, o.yc, o.yc + 50]), np.array([o.xc, o.xc + 50, o.xc]))
    assert ok.all()
    np.testing.assert_allclose(rays[0], [0, 0, 1], atol=1e-12)
    assert rays[1, 1] > 0.1 and abs(rays[1, 0]) < 0.02 and rays[2, 0] > 0.1 and abs(rays[2, 1]) < 0.02


def test_constant_pol_is_a_pinhole():
    f = 300.0
    o = OCam(height=240, width=320, pol=(-f,), invpol=_fit_invpol((-f,), math.radians(50), 8), xc=119.2,
             yc=160.7, fov_deg=120.0)
    pin = Perspective(height=240, width=320, fx=f, fy=f, cx=160.7, cy=119.2)
    u, v = pin.pixel_grid()
    ro, _ = o.pixel_to_ray(u, v)
    rp, _ = pin.pixel_to_ray(u, v)
    np.testing.assert_allclose(ro, rp, atol=1e-12)
    uo, vo, ok = o.ray_to_pixel(rp)
    assert ok.all() and np.abs(uo - u).max() < 1e-8 and np.abs(vo - v).max() < 1e-8


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_round_trips(backend):
    o = OCam(**FISHEYE)
    u, v = o.pixel_grid()
    rays, ok = o.pixel_to_ray(u, v)
    assert 0.5 < ok.mean() < 1.0
    if backend == "torch":
        rays_t, ok_t = o.pixel_to_ray(torch.from_numpy(u), torch.from_numpy(v))
        np.testing.assert_allclose(rays_t.numpy(), rays, atol=1e-12)
        u2, v2, ok2 = (a.numpy() for a in o.ray_to_pixel(rays_t))
    else:
        u2, v2, ok2 = o.ray_to_pixel(rays)
    assert ok2[ok].all()
    assert np.hypot(u2 - u, v2 - v)[ok].max() < 1e-6
    rng = np.random.default_rng(0)
    r = rng.normal(size=(3000, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    pu, pv, pok = o.ray_to_pixel(r)
    back, bok = o.pixel_to_ray(pu, pv)
    in_fov = np.degrees(np.arccos(np.clip(r[:, 2], -1, 1))) < 99.9
    assert pok[in_fov & (np.abs(pu - 320) < 300) & (np.abs(pv - 240) < 220)].all()
    assert not pok[np.degrees(np.arccos(np.clip(r[:, 2], -1, 1))) > 100.1].any()
    assert np.abs(back - r)[pok & bok].max() < 1e-9


def test_without_refinement_is_plain_world2cam():
    o = OCam(**{**FISHEYE, "refine_steps": 0})
    t = -0.4
    ray_o = np.array([math.cos(t) * 0.6, math.cos(t) * 0.8, math.sin(t)])  # OCamCalib frame
    rho = polyval(o.invpol, t)
    u, v, ok = o.ray_to_pixel(np.array([ray_o[1], ray_o[0], -ray_o[2]]))
    a, b = 0.6 * rho, 0.8 * rho
    assert ok and abs(v - (o.c * a + o.d * b + o.xc)) < 1e-9 and abs(u - (o.e * a + b + o.yc)) < 1e-9


def test_scaled_matches_resized_pixel_centers():
    o = OCam(**FISHEYE)
    small = o.scaled(120, 160)
    us, vs = small.pixel_grid()
    rs, oks = small.pixel_to_ray(us, vs)
    rf, okf = o.pixel_to_ray((us + 0.5) * 4 - 0.5, (vs + 0.5) * 4 - 0.5)
    np.testing.assert_allclose(rs, rf, atol=1e-9)
    assert (oks == okf).mean() > 0.999  # the rim may move by rounding


def _rig(**fields):
    cam = {"name": "o", "model": "ocam", "pol": list(POL), "invpol": list(FISHEYE["invpol"]), "xc": 241.3,
           "yc": 318.7, "affine": [1.001, -0.012, 0.015], "fov_deg": 200, "image_size": [640, 480],
           "position": [0, 0, 0], "rotation": np.eye(3).tolist()}
    cam.update(fields)
    cam = {k: v for k, v in cam.items() if v is not None}
    other = {"name": "e", "model": "erp", "position": [0, 0, 0.3], "rotation": np.eye(3).tolist()}
    return rig_from_json({"cameras": [cam, other]}, "rig.json")


def test_rig_fields():
    cam = _rig().camera("o")
    proj = camera_projection(cam, 240, 320)
    assert isinstance(proj, OCam) and proj.width == 320 and math.isclose(proj.xc, (241.3 + 0.5) / 2 - 0.5)


@pytest.mark.parametrize("fields, message", [
    ({"pol": [250.0, 0.0]}, "pol\\[0\\] must be negative"),
    ({"invpol": None}, "missing field 'invpol'"),
    ({"image_size": None}, "missing field 'image_size'"),
    ({"affine": [0.0, 1.0, 0.0]}, "singular"),
    ({"affine": [1.0, 0.0]}, "affine must be a list of 3"),
    ({"xc": None}, "missing field 'xc'"),
])
def test_bad_fields(fields, message):
    with pytest.raises(InputError, match=message) as e:
        _rig(**fields)
    assert "rig.json" in str(e.value)


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/realdata is not here")
@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_real_files_pol_and_invpol_agree(index):
    from mcpdepth.calibration import read_ocam_file

    f = read_ocam_file(REAL / f"ocam{index}.txt")
    w, h = f["image_size"]
    c, d, e = f["affine"]
    kw = dict(height=h, width=w, pol=f["pol"], invpol=f["invpol"], xc=f["xc"], yc=f["yc"], c=c, d=d, e=e, fov_deg=220)
    u, v = np.meshgrid(np.arange(0, w, 8.0), np.arange(0, h, 8.0))
    plain = OCam(**kw, refine_steps=0)
    rays, ok = plain.pixel_to_ray(u, v)
    assert 0.6 < ok.mean() < 0.75  # the 220° circle inside the 1600 x 1532 image
    u0, v0, _ = plain.ray_to_pixel(rays)
    err = np.hypot(u0 - u, v0 - v)[ok]
    # invpol (6 printed digits) is the inverse of pol to a few pixels over the whole 220° FoV ...
    assert np.median(err) < 2.5 and err.max() < 4.0
    # ... and the refined world2cam is exact
    u1, v1, _ = OCam(**kw).ray_to_pixel(rays)
    assert np.hypot(u1 - u, v1 - v)[ok].max() < 1e-6
