"""Ray caster and renderer: closed forms, cross-camera consistency, determinism, clearance (spec: conventions.md)."""

import numpy as np
import pytest

from mcpdepth.geometry import ERP, Cylindrical
from mcpdepth.rig import make_rig
from mcpdepth.synth import (Box, Cylinder, Material, Plane, Scene, Sphere, builtin_rig, cast, make_scene,
                            render_camera, render_rig, sky_mask)
from mcpdepth.synth.ground_truth import view_camera
from mcpdepth.synth.raycast import visible_from

MAT = (Material("noise", np.full((3, 3), 0.5), 0.5),)


def _erp_rays(h):
    rays, _ = ERP(h, 2 * h).rays()
    return rays


def test_sphere_range_from_its_center_is_the_radius():
    scene = Scene(primitives=(Sphere([0.3, -0.2, 0.5], 2.5),), materials=MAT, max_range=100.0)
    cam = view_camera("c", [0.3, -0.2, 0.5], np.eye(3))
    rgb, rng = render_camera(scene, cam, ERP(16, 32))
    np.testing.assert_allclose(rng, 2.5, rtol=1e-6)
    assert rgb.dtype == np.uint8 and rgb.shape == (16, 32, 3) and rng.dtype == np.float32


def test_sphere_range_from_outside_matches_the_quadratic():
    c, r = np.array([0.0, 0.0, 5.0]), 1.0
    scene = Scene(primitives=(Sphere(c, r),), materials=MAT, max_range=100.0)
    rays = _erp_rays(32)
    _, rng = render_camera(scene, view_camera("c", np.zeros(3), np.eye(3)), ERP(32, 64))
    b = rays @ c
    disc = b * b - (c @ c - r * r)
    seen = (disc >= 0) & (b > 0)  # the ray's line meets the sphere ahead of the camera
    expected = np.where(seen, b - np.sqrt(np.maximum(disc, 0)), 100.0)
    assert seen.sum() > 10  # the sphere covers some pixels
    np.testing.assert_allclose(rng, expected, rtol=1e-6)
    assert sky_mask(rng, scene).sum() == (~seen).sum()


def test_rotated_camera_sees_the_same_sphere_elsewhere():
    """A camera turned by 90° about y sees the sphere ahead of the rig (+z) on its left (-x)."""
    scene = Scene(primitives=(Sphere([0, 0, 5.0], 1.0),), materials=MAT, max_range=100.0)
    yaw = np.array([[0, 0, 1.0], [0, 1, 0], [-1.0, 0, 0]])  # camera z -> rig +x, camera -x -> rig +z
    _, rng = render_camera(scene, view_camera("c", np.zeros(3), yaw), ERP(32, 64))
    # pixel looking along camera -x: lon = -90° -> u = W/4 - 0.5, middle row
    assert abs(rng[15:17, 15:17].mean() - 4.0) < 0.1  # pixel centers lie 1/2 pixel off the axis
    assert rng[16, 32] == 100.0  # camera forward (rig +x) sees nothing


def test_room_box_and_cylinder_closed_forms():
    room = Box([0, 0, 0], [2.0, 1.5, 3.0], inside=True)
    pillar = Cylinder([0, 0, 2.0], 0.5, 1.0)
    plane = Plane([0, -1, 0], -1.2)  # floor 1.2 m below, inside the room
    dirs = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0], [0, 0, -1.0], [0, 1.0, 0], [0, -1.0, 0]])
    hit = cast((room, pillar, plane), np.zeros(3), dirs)
    np.testing.assert_allclose(hit.t, [2.0, 2.0, 1.5, 3.0, 1.2, 1.5], rtol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", hit.normal, dirs), -1.0, atol=1e-12)  # normals face the ray
    # the pillar's top cap seen from above
    top = cast((pillar,), np.array([0, -3.0, 2.0]), np.array([[0, 1.0, 0]]))
    np.testing.assert_allclose(top.t, [2.0])


def test_cross_camera_consistency_of_ranges():
    rig = builtin_rig("square")
    scene = make_scene(11, "indoor", rig)
    h = 48
    renders = render_rig(scene, rig, h)
    a, b = rig.camera("cam1"), rig.camera("cam4")
    erp = ERP(h, 2 * h)
    rays = _erp_rays(h).reshape(-1, 3)
    points = a.position + renders["cam1"][1].reshape(-1, 1) * (rays @ a.rotation.T)
    vis = visible_from(scene.primitives, b.position, points)
    ub, vb, _ = erp.ray_to_pixel((points - b.position) @ b.rotation)
    # bilinear sample of B's range (columns wrap around)
    r_b = renders["cam4"][1].astype(np.float64)
    c0, r0 = np.floor(ub).astype(int), np.clip(np.floor(vb).astype(int), 0, h - 2)
    fu, fv = ub - c0, np.clip(vb - r0, 0, 1)
    c0, c1 = np.mod(c0, 2 * h), np.mod(c0 + 1, 2 * h)
    seen = ((1 - fv) * ((1 - fu) * r_b[r0, c0] + fu * r_b[r0, c1])
            + fv * ((1 - fu) * r_b[r0 + 1, c0] + fu * r_b[r0 + 1, c1]))
    expected = np.linalg.norm(points - b.position, axis=1)
    rel = np.abs(seen - expected) / expected
    assert vis.mean() > 0.7
    assert np.median(rel[vis]) < 0.01 and (rel[vis] < 0.05).mean() > 0.9
    # where B cannot see A's point, B sees something nearer
    occluded = ~vis
    assert (seen[occluded] < expected[occluded] * 1.02).mean() > 0.8


@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_scenes_are_deterministic_and_differ_by_seed(kind):
    rig = builtin_rig("triangle")
    cam = rig.cameras[0]
    one = render_camera(make_scene(3, kind, rig), cam, ERP(16, 32))
    two = render_camera(make_scene(3, kind, rig), cam, ERP(16, 32))
    other = render_camera(make_scene(4, kind, rig), cam, ERP(16, 32))
    assert np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])
    assert not np.array_equal(one[1], other[1])


@pytest.mark.parametrize("rig_name", ["square", "triangle", "vertical"])
@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_cameras_are_clear_of_every_primitive(rig_name, kind):
    rig = builtin_rig(rig_name, baseline=None if rig_name != "square" else 1.5)
    centers = np.stack([c.position for c in rig.cameras])
    for seed in range(3):
        scene = make_scene(seed, kind, rig)
        assert scene.clearance(centers).min() >= 0.3
        assert len(scene.primitives) > 8


def test_outdoor_scene_has_sky_and_distant_buildings():
    rig = builtin_rig("square")
    scene = make_scene(2, "outdoor", rig)
    _, rng = render_camera(scene, rig.cameras[0], ERP(32, 64))
    sky = sky_mask(rng, scene)
    assert scene.max_range == 1000.0 and 0.05 < sky.mean() < 0.6
    assert sky[:4].mean() > sky[-4:].mean()  # sky above, ground below
    assert 20 < rng[~sky].max() < 400


def test_builtin_rigs_positions_scale_and_rotation():
    sq = builtin_rig("square")
    np.testing.assert_allclose(sq.camera("cam4").position, [1, 0, -1])
    tri = builtin_rig("triangle", baseline=0.5)
    np.testing.assert_allclose(tri.camera("up").position, [0, -0.5, 0])
    np.testing.assert_allclose(builtin_rig("vertical").camera("down").position, [0, 0.2, 0])
    r1, r2 = builtin_rig("square", rotate=True, seed=7), builtin_rig("square", rotate=True, seed=7)
    for a, b in zip(r1.cameras, r2.cameras):
        np.testing.assert_array_equal(a.rotation, b.rotation)
        np.testing.assert_allclose(a.rotation @ a.rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(a.rotation) > 0
    assert not np.allclose(r1.cameras[0].rotation, np.eye(3))
    with pytest.raises(ValueError):
        builtin_rig("pentagon")


def test_supersampling_keeps_range_and_smooths_color():
    rig = make_rig({"a": (0, 0, 0), "b": (0.3, 0, 0)})
    scene = make_scene(5, "indoor", rig)
    cyl = Cylindrical.for_pair(64)
    rgb1, r1 = render_camera(scene, rig.cameras[0], cyl)
    rgb3, r3 = render_camera(scene, rig.cameras[0], cyl, supersample=3)
    np.testing.assert_array_equal(r1, r3)
    assert np.abs(rgb1.astype(int) - rgb3).mean() > 0.5  # supersampling changes color...
    assert np.abs(rgb1.astype(float).mean() - rgb3.mean()) < 10  # ...but not the overall brightness
