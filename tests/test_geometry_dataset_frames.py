"""datasets.frames: the Deep360 and 3D60 rigs, and MODE's Cassini pixels of Deep360 mapped onto ours."""

import math

import numpy as np
import pytest

from mcpdepth.datasets import frames
from mcpdepth.geometry import Cassini
from mcpdepth.geometry.stereo import cassini_disparity_to_range

H, W = 64, 32  # Deep360 is 1024 x 512; the geometry does not depend on the size


def test_deep360_rig_and_pairs():
    rig = frames.deep360_rig()
    assert rig.names == ["cam1", "cam2", "cam3", "cam4"] and rig.reference == "cam1"
    pairs = frames.deep360_pairs()
    assert [p.left.name[-1] + p.right.name[-1] for p in pairs] == ["12", "13", "14", "23", "24", "34"]
    assert [p.index for p in pairs] == list(range(6))
    for name, p in zip(frames.DEEP360_PAIRS, pairs):
        assert p.baseline == pytest.approx(frames.DEEP360_BASELINES[name], abs=1e-12)
        # every baseline is horizontal, so every pair frame keeps the camera's vertical as its y axis
        np.testing.assert_allclose(p.rotation[:, 1], [0, 1, 0], atol=1e-12)
    # the spec's baselines: 1, 1, √2, √2, 1, 1
    assert [round(p.baseline ** 2) for p in pairs] == [1, 1, 2, 2, 1, 1]
    # our camera 1 frame is MODE's turned by π about z: camera 2 is on our +x (MODE: -x), camera 3 behind
    np.testing.assert_allclose(rig.camera("cam2").position, [1, 0, 0])
    np.testing.assert_allclose(rig.camera("cam3").position, [0, 0, -1])
    assert np.linalg.det(frames.MODE_TO_OURS) == pytest.approx(1.0)
    assert frames.deep360_pair("23").name == "cam2-cam3"
    with pytest.raises(KeyError):
        frames.deep360_pair("21")


def test_mode_pair_frames_put_the_right_camera_at_minus_x():
    """MODE's convention (datasets.md): in its pair frame the right camera sits at -x·B."""
    for name, (left, right) in frames.DEEP360_PAIRS.items():
        b = np.subtract(frames.DEEP360_POSITIONS_MODE[right], frames.DEEP360_POSITIONS_MODE[left])
        r = frames.deep360_mode_pair_rotation(name)  # MODE pair -> MODE camera 1
        np.testing.assert_allclose(r.T @ b, [-frames.DEEP360_BASELINES[name], 0, 0], atol=1e-12)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("name", list(frames.DEEP360_PAIRS))
def test_mode_cassini_pixels_are_our_cassini_pixels(name):
    """MODE's direction formula, taken through the frames, lands on the same pixel of our Cassini image."""
    u, v = frames.deep360_mode_pixel_to_ours(name, H, W)
    grid_v, grid_u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    np.testing.assert_allclose(u, grid_u, atol=1e-9)
    np.testing.assert_allclose(v, grid_v, atol=1e-9)
    # the same, ray by ray, written out without the helper
    pair = frames.deep360_pair(name)
    mode_rays = frames.mode_cassini_rays(H, W)
    in_camera = mode_rays @ frames.deep360_mode_pair_rotation(name).T @ frames.MODE_TO_OURS.T
    ours, _ = Cassini(H, W).rays()
    np.testing.assert_allclose(in_camera, ours @ pair.left_to_pair, atol=1e-12)


def test_the_pixel_layouts_would_differ_without_the_frame_turn():
    """The check above can fail: taking MODE's coordinates as ours (no π turn) mirrors or half-turns the grid."""
    grid_v, grid_u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    for name in frames.DEEP360_PAIRS:
        pair = frames.deep360_pair(name)
        rays = frames.mode_cassini_rays(H, W) @ frames.deep360_mode_pair_rotation(name).T
        u, v, _ = Cassini(H, W).ray_to_pixel(rays @ pair.left_to_pair.T)
        off = np.maximum(np.abs(u - grid_u), np.abs(np.mod(v + 0.5, H) - 0.5 - grid_v))
        assert off.mean() > 1


@pytest.mark.parametrize("name", list(frames.DEEP360_PAIRS))
def test_mode_disparity_and_depth_formulas_are_ours(name):
    """A point seen by both cameras: MODE's disparity (phi_R = phi_L + d π/W, its phi) equals ours, and so does range."""
    pair = frames.deep360_pair(name)
    cas = Cassini(H, W)
    gen = np.random.default_rng(0)
    rows, cols = gen.integers(0, H, 10), gen.integers(3, W - 3, 10)
    ranges = gen.uniform(2, 50, 10)
    for i, j, r in zip(rows, cols, ranges):
        ray, _ = cas.pixel_to_ray(np.float64(j), np.float64(i))
        point_pair = r * ray
        to_r = point_pair - [pair.baseline, 0, 0]
        u_r, v_r, _ = cas.ray_to_pixel(to_r / np.linalg.norm(to_r))
        assert v_r == pytest.approx(i, abs=1e-9)
        d_ours = j - u_r
        # MODE: phi = π/2 - (col + 0.5) π/W at the same (row, column) pixels
        phi_l_mode = math.pi / 2 - (j + 0.5) * math.pi / W
        phi_r_mode = math.pi / 2 - (u_r + 0.5) * math.pi / W
        d_mode = (phi_r_mode - phi_l_mode) * W / math.pi
        r_mode = pair.baseline * math.sin(math.pi / 2 - phi_r_mode) / math.sin(phi_r_mode - phi_l_mode)
        assert d_mode == pytest.approx(d_ours, abs=1e-9)
        dmap = np.zeros((1, W))
        dmap[0, j] = d_ours
        r_lib = cassini_disparity_to_range(dmap, cas, pair.baseline)[0, j]
        assert r_mode == pytest.approx(r, rel=1e-9) and r_lib == pytest.approx(r, rel=1e-9)


def test_threed60_rig_and_pairs():
    rig = frames.threed60_rig()
    assert rig.names == ["center", "right", "up"] and rig.reference == "center"
    pairs = frames.threed60_pairs()
    assert [(p.left.name, p.right.name) for p in pairs] == [("center", "right"), ("up", "center"), ("up", "right")]
    assert [p.baseline for p in pairs] == pytest.approx([0.26, 0.26, 0.26 * math.sqrt(2)])
    lr, ud, ur = pairs
    np.testing.assert_allclose(lr.rotation, np.eye(3), atol=1e-12)  # level pair = camera frame
    np.testing.assert_allclose(ud.rotation[:, 0], [0, 1, 0], atol=1e-12)  # up -> center points down (+y)
    np.testing.assert_allclose(ud.rotation[:, 2], [0, 0, 1], atol=1e-12)  # top-bottom pair: z stays forward
    np.testing.assert_allclose(ur.rotation[:, 0], np.array([1, 1, 0]) / math.sqrt(2), atol=1e-12)
    assert frames.threed60_pair("ur").baseline == pytest.approx(0.26 * math.sqrt(2))
    assert set(frames.THREED60_FILE_TAGS.values()) == {"Left_Down", "Right", "Up"}
