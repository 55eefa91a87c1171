"""Alignment: true pair disparities through range, 3D points and the z-buffered splat give the reference
camera's true range (analytic box room, ``test_fusion_scene``)."""

import numpy as np
import pytest
import torch

from mcpdepth.fusion import pair_grid_rotation, pair_range, panoramas_in_grid, splat_pair, splat_points
from mcpdepth.geometry import ERP, Cassini
from mcpdepth.pairs import pair_projection
from mcpdepth.rig import make_rig
from test_fusion_scene import Room, pair_gt, reference_range, square_rig

ROOM = Room(spheres=(((0.5, 0.3, 1.5), 0.4),))


def _splat(room, pair, ref, grid, height, footprint=8, rotation=None, dtype=torch.float32):
    proj, disp, _ = pair_gt(room, pair, height)
    d = torch.as_tensor(disp, dtype=dtype)[None]
    return splat_pair(d, torch.full_like(d, 0.7), pair, proj, ref, grid, rotation, max_footprint=footprint)


def test_pair_range_is_true_range():
    rig = square_rig()
    pair = rig.pairs()[3]
    proj, disp, rng = pair_gt(ROOM, pair, 64)
    np.testing.assert_allclose(pair_range(torch.from_numpy(disp), pair, proj).numpy(), rng, rtol=1e-9)
    cas = pair_projection(64, "cassini")
    with pytest.raises(TypeError):
        pair_range(torch.ones(64, 32), pair, ERP(32, 64))
    assert pair_range(torch.zeros(2, 64, 32), pair, cas).abs().max() == 0  # invalid disparity -> 0


@pytest.mark.parametrize("index", range(6))
def test_true_disparities_give_true_reference_range(index):
    rig = square_rig()
    ref, pair = rig.reference_camera, rig.pairs()[index]
    grid = ERP(48, 96)
    gt = reference_range(ROOM, ref, grid)
    r, c = _splat(ROOM, pair, ref, grid, 96)
    assert r.shape == (1, 48, 96) and c.shape == r.shape and r.dtype == torch.float32
    r, c = r[0].numpy(), c[0].numpy()
    hit = r > 0
    rel = np.abs(r[hit] - gt[hit]) / gt[hit]
    assert hit.mean() > 0.8  # the cylinder sees ~115° around the baseline plane: most of the sphere
    assert np.median(rel) < 0.01 and np.mean(rel < 0.05) > 0.98
    np.testing.assert_allclose(c[hit], 0.7, rtol=1e-6)  # confidence travels with depth
    assert (c[~hit] == 0).all()


def test_footprint_fills_sampling_gaps():
    # an empty box room: every direction of the pair's cylinder is visible, so the expected region is known
    room, rig = Room(), square_rig()
    ref, pair = rig.reference_camera, rig.pairs()[4]  # cam1-cam3: not the reference, parallax
    grid = ERP(48, 96)
    rays, _ = grid.rays()
    pts = ref.position + reference_range(room, ref, grid)[..., None] * rays
    d = (pts - pair.left.position) @ pair.rotation
    proj = pair_projection(96)
    _, _, inside = proj.ray_to_pixel(d / np.linalg.norm(d, axis=-1, keepdims=True))
    inner = inside & (np.abs(np.arange(48) - 23.5) < 21)[:, None]  # the pole rows are the footprint limit's
    full = _splat(room, pair, ref, grid, 96)[0][0].numpy() > 0
    nearest = _splat(room, pair, ref, grid, 96, footprint=1)[0][0].numpy() > 0
    assert full[inner].mean() > 0.995
    assert nearest[inner].mean() < full[inner].mean() - 0.05
    assert (full & ~inside).mean() < 0.02  # footprints spill at most a pixel past the FoV's edge


def test_cassini_grid_of_the_first_pair():
    rig = square_rig()
    ref, first = rig.reference_camera, rig.pairs()[0]
    grid = Cassini(96, 48)
    rot = pair_grid_rotation(first, ref)
    rays, _ = grid.rays()
    gt = ROOM.range(ref.position, rays @ (ref.rotation @ rot.T).T)
    for pair in rig.pairs()[:2]:
        r = _splat(ROOM, pair, ref, grid, 96, rotation=rot, dtype=torch.float64)[0][0].numpy()
        hit = r > 0
        assert hit.mean() > 0.5
        assert np.median(np.abs(r[hit] - gt[hit]) / gt[hit]) < 0.01


def test_zbuffer_nearest_wins_and_confidence_travels():
    grid = ERP(8, 16)
    ray, _ = grid.pixel_to_ray(np.array(5.0), np.array(3.0))
    ray = torch.as_tensor(ray, dtype=torch.float64)
    for near_first in (True, False):
        ranges = [2.0, 5.0] if near_first else [5.0, 2.0]
        pts = torch.stack([ray * ranges[0], ray * ranges[1]])[None, None]  # (1, 1, 2, 3): two isolated points
        conf = torch.tensor([[[0.3, 0.9] if near_first else [0.9, 0.3]]], dtype=torch.float64)
        r, c = splat_points(pts, conf, grid, max_footprint=1)
        assert r[0, 3, 5] == pytest.approx(2.0) and c[0, 3, 5] == pytest.approx(0.3)
        assert (r > 0).sum() == 1 and (c > 0).sum() == 1  # holes stay 0


def test_occluder_in_front_of_a_camera():
    # a ball 0.5 m in front of cam1 hides part of the room from the cam1-cam3 pair; from the reference
    # it covers a patch of the view: where that pair splats there, the nearer surface must win
    rig = square_rig()
    ref, pair = rig.reference_camera, rig.pairs()[4]
    room = Room(spheres=(((1.45, 0.0, 0.2), 0.25),))
    grid = ERP(64, 128)
    gt = reference_range(room, ref, grid)
    empty = reference_range(Room(), ref, grid)
    ball = gt < empty - 0.1  # reference pixels that see the ball, far in front of the wall behind it
    assert ball.sum() > 20
    r = _splat(room, pair, ref, grid, 128)[0][0].numpy()
    seen = ball & (r > 0)
    assert seen.sum() > 0.5 * ball.sum()
    rel = (r[seen] - gt[seen]) / gt[seen]
    assert np.mean(rel > 0.05) < 0.05 and np.median(np.abs(rel)) < 0.01  # the wall does not show through
    # where the ball hides the room from cam1, this pair leaves holes in the reference view
    r_empty = _splat(Room(), pair, ref, grid, 128)[0][0].numpy()
    shadow = (r == 0) & (r_empty > 0) & ~ball
    assert shadow.sum() > 20
    wall = ~ball & (r > 0)
    bleed = wall & (r < 0.95 * gt)  # ball points splatted onto wall pixels: at most a rim at the silhouette
    assert bleed.sum() < 0.25 * ball.sum()

def test_device_dtype_and_shapes():
    rig = square_rig()
    ref, pair = rig.reference_camera, rig.pairs()[0]
    proj, disp, _ = pair_gt(ROOM, pair, 32)
    d = torch.as_tensor(disp)  # (H, W) float64
    r, c = splat_pair(d, torch.ones_like(d), pair, proj, ref, ERP(16, 32))
    assert r.shape == (16, 32) and r.dtype == torch.float64 and c.dtype == torch.float64
    rb, _ = splat_pair(torch.stack([d, 2 * d]), torch.ones(2, *d.shape, dtype=d.dtype), pair, proj, ref, ERP(16, 32))
    hit = (rb[0] > 0) & (rb[1] > 0)
    # doubling the disparity halves every range: the batch elements stay independent
    assert hit.sum() > 100 and torch.allclose(rb[1][hit] * 2, rb[0][hit], rtol=0.1)
    torch.testing.assert_close(rb[0], r)
    with pytest.raises(ValueError):
        splat_pair(d[:, :-1], torch.ones_like(d[:, :-1]), pair, proj, ref, ERP(16, 32))


def test_panoramas_in_grid_rotation_only():
    rig = square_rig()
    ref, cam = rig.reference_camera, rig.camera("cam1")
    img = torch.rand(3, 16, 32, dtype=torch.float64)
    same = panoramas_in_grid(img, cam, ref, ERP(16, 32))  # identical orientation: the image itself
    torch.testing.assert_close(same, img, atol=1e-4, rtol=0)
    # a camera turned 90° to the right (its +z is the rig's +x): its image appears 1/4 turn to the right
    yaw = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    turned = make_rig({"a": (0, 0, 0), "b": (1, 0, 0)}, rotations={"b": yaw}).camera("b")
    out = panoramas_in_grid(img, turned, ref, ERP(16, 32))
    torch.testing.assert_close(out, torch.roll(img, 8, dims=-1), atol=1e-4, rtol=0)


def test_pixel_rays_are_a_writable_copy_without_warnings():
    """The cached numpy rays are read-only: the tensor must be built from a copy (no 'not writable' warning)."""
    import warnings

    from mcpdepth.fusion.splat import pixel_rays

    proj = pair_projection(40)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rays = pixel_rays(proj, torch.zeros(1, dtype=torch.float64))
    assert rays.shape == (*proj.shape, 3) and rays.dtype == torch.float64
    norms = torch.linalg.norm(rays, dim=-1)
    assert torch.allclose(norms[torch.isfinite(norms)], torch.ones((), dtype=torch.float64), atol=1e-12)


def test_batched_sources_splat_like_single_ones():
    """Two sources in one call (batch) give exactly what each gives alone (the batch offset of the z-buffer)."""
    rig = square_rig()
    ref, pairs = rig.reference_camera, rig.pairs()
    grid = ERP(24, 48)
    outs, disps, projs = [], [], []
    for p in pairs[:2]:
        proj, disp, _ = pair_gt(ROOM, p, 48)
        outs.append(splat_pair(torch.as_tensor(disp, dtype=torch.float32), torch.full(disp.shape, 0.5), p, proj, ref, grid))
        disps.append(disp)
        projs.append(proj)
    # two different maps of one pair in one batch (the second 30 % nearer, with its own confidence): each
    # must equal its single-call result. A z-buffer shared across the batch would give both elements the
    # nearer map's ranges where they overlap, so element 0 would fail (control: the two results differ).
    d0 = torch.as_tensor(disps[0], dtype=torch.float32)
    d1 = 1.3 * d0
    c0, c1 = torch.full_like(d0, 0.5), torch.linspace(0.2, 0.9, d0.numel()).reshape(d0.shape)
    single = [splat_pair(d, c, pairs[0], projs[0], ref, grid) for d, c in ((d0, c0), (d1, c1))]
    r2, c2 = splat_pair(torch.stack([d0, d1]), torch.stack([c0, c1]), pairs[0], projs[0], ref, grid)
    for k in range(2):
        assert torch.equal(r2[k], single[k][0]) and torch.equal(c2[k], single[k][1])
    both = (single[0][0] > 0) & (single[1][0] > 0)
    assert both.float().mean() > 0.3 and (single[1][0][both] < 0.9 * single[0][0][both]).float().mean() > 0.9
    assert (outs[0][0] > 0).float().mean() > 0.5 and (outs[1][0] > 0).float().mean() > 0.5
