"""build_map / remap: round trips with error bounds, numpy (OpenCV) == torch (grid_sample), seams, fill,
nearest never blends, maps cached and read-only, float32 map precision."""

import math

import numpy as np
import pytest
import torch

from mcpdepth.geometry import ERP, Cassini, Cubemap, Cylindrical, Perspective, build_map, remap
from mcpdepth.geometry.remap import clear_cache, map_coordinates
from mcpdepth.rig import pair_rotation

# a baseline direction that is not on any camera axis, so pair images cross the ERP seam and poles
ROT = pair_rotation(np.zeros(3), np.array([0.6, -0.3, -0.75]), np.eye(3))


def ray_function(rays: np.ndarray) -> np.ndarray:
    """A smooth function on the sphere, 3 channels in [0, 1] (no seam, no pole singularity)."""
    x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
    return np.stack([0.5 + 0.3 * x + 0.15 * y * z, 0.5 + 0.25 * y - 0.2 * x * x, 0.5 + 0.3 * z + 0.1 * x * y], -1)


def smooth_image(proj) -> np.ndarray:
    rays, _ = proj.rays()
    return ray_function(rays).astype(np.float32)


def rotate_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotate_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def to_torch(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(np.moveaxis(img, -1, 0)))[None]


def from_torch(t: torch.Tensor) -> np.ndarray:
    return np.moveaxis(t[0].numpy(), 0, -1)


# ------------------------------------------------------------------ round trips

@pytest.mark.parametrize("rotation", [None, ROT], ids=["level", "rotated"])
def test_erp_cylindrical_erp_round_trip_inside_the_fov(rotation):
    erp = ERP(64, 128)
    img = smooth_image(erp)
    cyl = Cylindrical.for_pair(128)
    pair_img = remap(img, build_map(erp, cyl, rotation))
    # the pair image holds the function of its rays (rotated into the camera frame)
    rays, _ = cyl.rays()
    truth = ray_function(rays if rotation is None else rays @ np.asarray(rotation).T)
    assert np.abs(pair_img - truth).max() < 3e-3
    back_map = build_map(cyl, erp, None if rotation is None else np.asarray(rotation).T)
    back = remap(pair_img, back_map, fill=-1.0)
    inside = back_map.valid
    # the cylinder sees |phi| < atan(pi/2) (115° FoV); phi is the angle of the ERP ray to the baseline's normal plane
    erp_rays, _ = erp.rays()
    pair_rays = erp_rays if rotation is None else erp_rays @ np.asarray(rotation)
    margin = np.abs(np.arcsin(np.clip(pair_rays[..., 0], -1, 1))) - math.atan(math.pi / 2)
    far = np.abs(margin) > 2 * math.pi / 128  # more than a pixel from the FoV's edge
    assert np.array_equal(inside[far], (margin < 0)[far])
    assert (back[~inside] == -1).all()
    err = np.abs(back - img)[inside]
    assert err.max() < 5e-3 and err.mean() < 1e-3


def test_erp_cassini_erp_round_trip_everywhere():
    erp = ERP(64, 128)
    img = smooth_image(erp)
    cas = Cassini(128, 64)
    there = build_map(erp, cas, ROT)
    back_map = build_map(cas, erp, ROT.T)
    assert there.valid.all() and back_map.valid.all()  # both cover the whole sphere
    back = remap(remap(img, there), back_map)
    err = np.abs(back - img)
    assert err.max() < 5e-3 and err.mean() < 1e-3


def test_round_trip_error_shrinks_with_resolution():
    """Bilinear error is O(pixel²) on smooth images: doubling the size cuts it ~4x."""
    errs = []
    for h in (32, 64):
        erp, cas = ERP(h, 2 * h), Cassini(2 * h, h)
        img = smooth_image(erp)
        back = remap(remap(img, build_map(erp, cas, ROT)), build_map(cas, erp, ROT.T))
        errs.append(float(np.abs(back - img).mean()))
    assert errs[1] < 0.4 * errs[0]


# ------------------------------------------------------------------ numpy == torch

CASES = {
    "erp_to_cassini_rotated": (ERP(32, 64), Cassini(64, 32), ROT),
    "erp_to_cylinder_rotated": (ERP(32, 64), Cylindrical.for_pair(64), ROT),
    "cassini_to_cylinder": (Cassini(64, 32), Cylindrical.for_pair(64), None),
    "erp_to_dice": (ERP(32, 64), Cubemap.from_face_size(12, "dice"), rotate_y(0.3)),
    "dice_to_erp": (Cubemap.from_face_size(12, "dice"), ERP(32, 64), None),
    "perspective_to_erp": (Perspective.from_fov(24, 32, 100), ERP(32, 64), rotate_x(0.2)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_numpy_and_torch_paths_agree_bilinear(name):
    src, dst, rot = CASES[name]
    smap = build_map(src, dst, rot)
    img = smooth_image(src)
    a = remap(img, smap, fill=-1.0)
    b = from_torch(remap(to_torch(img), smap, fill=-1.0))
    # with float32 maps OpenCV interpolates with float weights: the paths agree to float32 rounding
    assert np.abs(a - b).max() < 1e-4
    assert ((a == -1) == (~smap.valid[..., None])).all() and ((b == -1) == (~smap.valid[..., None])).all()


@pytest.mark.parametrize("name", list(CASES))
def test_numpy_and_torch_paths_agree_nearest(name):
    src, dst, rot = CASES[name]
    smap = build_map(src, dst, rot)
    img = np.random.default_rng(0).integers(1, 1000, size=src.shape).astype(np.float32)
    a = remap(img, smap, "nearest", fill=-1.0)
    b = remap(torch.from_numpy(img), smap, "nearest", fill=-1.0).numpy()
    # exact ties (a coordinate at x.5) may round either way; none are closer than 1e-3 here
    frac_u, frac_v = np.mod(smap.u, 1), np.mod(smap.v, 1)
    tie = (np.abs(frac_u - 0.5) < 1e-3) | (np.abs(frac_v - 0.5) < 1e-3)
    assert tie.mean() < 0.05
    assert np.array_equal(a[~tie], b[~tie])


def test_nearest_never_blends():
    src, dst, rot = CASES["erp_to_cassini_rotated"]
    smap = build_map(src, dst, rot)
    gen = np.random.default_rng(1)
    img = gen.choice(np.array([3.0, 17.5, 1000.0, 0.25], np.float32), size=src.shape)
    for out in (remap(img, smap, "nearest"), remap(torch.from_numpy(img), smap, "nearest").numpy()):
        assert set(np.unique(out)) <= set(np.unique(img))
    # also for integer images with channels, and with fill where there is no source
    img8 = gen.choice(np.array([7, 200], np.uint8), size=(*src.shape, 3))
    smap_persp = build_map(src, Perspective.from_fov(20, 20, 120), rot)
    out8 = remap(img8, smap_persp, "nearest", fill=0)
    assert out8.dtype == np.uint8 and set(np.unique(out8)) <= {7, 200}


def test_seam_wraps_around_erp_columns():
    """Rotating by half a column about the vertical axis averages neighbouring columns, across the seam too."""
    erp = ERP(16, 32)
    img = np.random.default_rng(2).uniform(0, 1, size=(16, 32)).astype(np.float32)
    smap = build_map(erp, erp, rotate_y(-math.pi / 32))
    expected = 0.5 * (img + np.roll(img, 1, axis=1))  # column j from columns j-1 and j; column 0 from 31 and 0
    np.testing.assert_allclose(remap(img, smap), expected, atol=1e-3)
    np.testing.assert_allclose(remap(torch.from_numpy(img), smap).numpy(), expected, atol=1e-3)


def test_seam_wraps_around_cassini_rows():
    cas = Cassini(32, 16)
    img = np.random.default_rng(3).uniform(0, 1, size=(32, 16)).astype(np.float32)
    smap = build_map(cas, cas, rotate_x(math.pi / 32))  # half a row around the baseline
    expected = 0.5 * (img + np.roll(img, 1, axis=0))
    np.testing.assert_allclose(remap(img, smap), expected, atol=1e-3)
    np.testing.assert_allclose(remap(torch.from_numpy(img), smap).numpy(), expected, atol=1e-3)


def test_invalid_areas_are_fill():
    persp = Perspective.from_fov(16, 16, 90)
    erp = ERP(32, 64)
    smap = build_map(persp, erp)
    rays, _ = erp.rays()
    # an ERP pixel sees the pinhole image iff its ray is inside the 90° x 90° frustum (edges excluded)
    seen = (rays[..., 2] > 0) & (np.abs(rays[..., 0]) < 0.999 * rays[..., 2]) & (np.abs(rays[..., 1]) < 0.999 * rays[..., 2])
    assert (smap.valid[seen]).all() and not (smap.valid & (rays[..., 2] <= 0)).any()
    img = np.full((16, 16), 5.0, np.float32)
    out_np = remap(img, smap, fill=-7.0)
    out_t = remap(torch.from_numpy(img), smap, fill=-7.0).numpy()
    for out in (out_np, out_t):
        assert np.allclose(out[smap.valid], 5.0, atol=1e-5) and (out[~smap.valid] == -7.0).all()


def test_integer_and_multichannel_images():
    src, dst, rot = CASES["erp_to_cylinder_rotated"]
    smap = build_map(src, dst, rot)
    gen = np.random.default_rng(4)
    img8 = np.round(smooth_image(src) * 255).astype(np.uint8)
    a = remap(img8, smap)
    b = from_torch(remap(to_torch(img8), smap))  # integer tensors are rounded like OpenCV, not truncated
    assert a.dtype == b.dtype == np.uint8 and np.abs(a.astype(int) - b.astype(int)).max() <= 1
    # uint8 takes OpenCV's fixed-point maps (1/32-pixel weights): within a level of the exact float path
    exact = np.round(remap(img8.astype(np.float32), smap))
    assert np.abs(a - exact).max() <= 1
    noise = gen.integers(0, 256, size=src.shape, dtype=np.uint8)  # worst case: 255 levels per pixel
    assert np.abs(remap(noise, smap).astype(float) - remap(noise.astype(np.float32), smap)).max() <= 255 / 32 + 1
    six = gen.uniform(size=(*src.shape, 6)).astype(np.float32)  # > 4 channels go one by one through OpenCV
    out6 = remap(six, smap, "nearest")
    assert out6.shape == (*dst.shape, 6)
    np.testing.assert_array_equal(out6[..., 4], remap(six[..., 4], smap, "nearest"))
    one = remap(six[..., :1], smap)
    assert one.shape == (*dst.shape, 1)
    mask = remap(six[..., 0] > 0.5, smap, "nearest")
    assert mask.dtype == bool
    i32 = gen.integers(-5, 5, size=src.shape).astype(np.int32)
    out32 = remap(i32, smap)
    assert out32.dtype == np.int32 and out32.min() >= -5 and out32.max() <= 4


def test_torch_batches_and_gradients():
    src, dst, rot = CASES["erp_to_cassini_rotated"]
    smap = build_map(src, dst, rot)
    img = torch.rand(2, 3, *src.shape, dtype=torch.float64, requires_grad=True)
    out = remap(img, smap)
    assert out.shape == (2, 3, *dst.shape) and out.dtype == torch.float64
    out.sum().backward()
    assert img.grad is not None and img.grad.sum() > 0


def test_bad_arguments():
    smap = build_map(ERP(8, 16), Cassini(16, 8))
    with pytest.raises(ValueError, match="expects 8x16"):
        remap(np.zeros((9, 16), np.float32), smap)
    with pytest.raises(ValueError, match="mode"):
        remap(np.zeros((8, 16), np.float32), smap, mode="cubic")


# ------------------------------------------------------------------ caching

def test_maps_are_cached_and_read_only():
    src, dst = ERP(8, 16), Cylindrical.for_pair(16)
    a = build_map(src, dst, ROT)
    assert build_map(ERP(8, 16), Cylindrical.for_pair(16), ROT.copy()) is a  # equal keys, same object
    assert build_map(src, dst) is not a and build_map(src, dst, rotate_y(0.1)) is not a
    for arr in (a.u, a.v, a.valid):
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[0, 0] = 0
    assert a.torch_grid("cpu", torch.float32) is a.torch_grid("cpu", torch.float32)
    clear_cache()
    assert build_map(src, dst, ROT) is not a


def test_float32_maps_stay_close_to_float64():
    """The cached maps are computed in float32; their coordinates stay within 2e-3 px of float64's."""
    for src, dst, rot in [(ERP(256, 512), Cylindrical.for_pair(512), ROT), (Cassini(512, 256), Cylindrical.for_pair(512), None),
                          (ERP(256, 512), Cubemap.from_face_size(128), None)]:
        u32, v32, ok32 = map_coordinates(src, dst, rot, np.float32)
        u64, v64, ok64 = map_coordinates(src, dst, rot, np.float64)
        assert u32.dtype == np.float32 and u64.dtype == np.float64
        both = ok32 & ok64
        assert (ok32 != ok64).mean() < 1e-4
        du, dv = np.abs(u32 - u64)[both], np.abs(v32 - v64)[both]
        if src.periodic_axis == "u":
            du = np.minimum(du, src.width - du)
        if src.periodic_axis == "v":
            dv = np.minimum(dv, src.height - dv)
        assert max(du.max(), dv.max()) < 2e-3
        assert np.quantile(np.maximum(du, dv), 0.99) < 2e-4
