"""The pipeline end to end on an analytic scene (a textured sphere room), plus its helpers and errors.

The sphere room needs no renderer: every camera inside a sphere of radius ``RADIUS`` around the rig
origin sees the wall at the analytic range, textured by a sum of 3D sinusoids of the wall point, so all
views agree exactly. Other test files import :func:`render_sphere_room` and :func:`write_rig` from here.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mcpdepth.errors import InputError
from mcpdepth.geometry.erp import ERP
from mcpdepth.io.images import write_image
from mcpdepth.io.ply import read_ply
from mcpdepth.matching import SGBMMatcher
from mcpdepth.metrics import depth_metrics
from mcpdepth.pipeline import (PipelineConfig, depth_to_png, load_rig_images, output_size, predict,
                               range_to_points, write_outputs)
from mcpdepth.rig import load_rig, make_rig

RADIUS = 3.0
TRIANGLE = {"a": (0.0, 0.0, 0.0), "b": (0.3, 0.0, 0.0), "c": (0.0, -0.3, 0.0)}


def render_sphere_room(rig, height: int, seed: int = 0, waves: int = 32) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{camera: (rgb uint8 (H, 2H, 3), range float32 (H, 2H))}`` of the sphere room seen by ``rig``'s cameras."""
    rng = np.random.default_rng(seed)
    pixel = RADIUS * np.pi / height  # meters per ERP pixel on the wall
    k = rng.normal(size=(waves, 3))
    k *= (2 * np.pi / (pixel * rng.uniform(3.0, 10.0, waves)))[:, None] / np.linalg.norm(k, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, (waves, 3))
    rays, _ = ERP(height, 2 * height).rays()
    out = {}
    for cam in rig.cameras:
        d = rays @ cam.rotation.T  # camera rays in the rig frame
        c = cam.position
        b = d @ c
        t = -b + np.sqrt(b * b - (c @ c - RADIUS ** 2))
        s = np.sin(((c + t[..., None] * d) @ k.T)[..., None] + phase).mean(-2)
        out[cam.name] = (np.clip(128 + 120 * np.tanh(4.0 * s), 0, 255).astype(np.uint8), t.astype(np.float32))
    return out


def write_rig(folder: Path, positions: dict, height: int = 64, rotations: dict | None = None) -> tuple[Path, dict]:
    """A rig file with one PNG per camera in ``folder``; returns its path and the renders."""
    rig = make_rig(positions, rotations)
    renders = render_sphere_room(rig, height)
    folder.mkdir(parents=True, exist_ok=True)
    data = rig.to_json()
    for cam in data["cameras"]:
        write_image(folder / f"{cam['name']}.png", renders[cam["name"]][0])
        cam["image"] = f"{cam['name']}.png"
    (folder / "rig.json").write_text(json.dumps(data))
    return folder / "rig.json", renders


@pytest.fixture(scope="module")
def triangle_prediction():
    rig = make_rig(TRIANGLE)
    renders = render_sphere_room(rig, 64)
    pred = predict(rig, {n: v[0] for n, v in renders.items()}, SGBMMatcher())
    return rig, renders, pred


def test_three_cameras_cover_and_measure_the_room(triangle_prediction):
    rig, renders, pred = triangle_prediction
    assert pred.depth.shape == pred.confidence.shape == (64, 128)
    assert pred.depth.dtype == pred.confidence.dtype == np.float32
    assert len(pred.pairs) == 3 and pred.reference.name == "a"
    m = depth_metrics(pred.depth, renders["a"][1])
    assert m["coverage"] > 0.97
    assert m["absrel"] < 0.03 and m["delta1"] > 97
    assert np.all(pred.confidence[pred.depth == 0] == 0)
    assert 0 <= pred.confidence.min() and pred.confidence.max() <= 1
    assert pred.confidence[pred.depth > 0].mean() > 0.3


def test_pair_results_are_consistent_with_their_geometry(triangle_prediction):
    rig, renders, pred = triangle_prediction
    for p in pred.pairs:
        assert p.disparity.shape == p.confidence.shape == p.projection.shape == (128, 64)
        assert p.left.shape == (128, 64, 3) and p.range.shape == (64, 128)
        # disparity = R B / rho: in a sphere room of radius 3 m, rho <= 3 m + baseline
        ok = p.disparity > 0
        assert ok.mean() > 0.8
        assert np.percentile(p.disparity[ok], 1) > p.projection.radius * p.pair.baseline / (RADIUS + 0.5)


def test_rotated_cameras_give_the_same_depth():
    """Camera orientations are only a relabelling of rays: depth must not depend on them."""
    rot = {"b": np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float), "c": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)}
    rig = make_rig(TRIANGLE, rot)
    renders = render_sphere_room(rig, 64)
    pred = predict(rig, {n: v[0] for n, v in renders.items()}, SGBMMatcher())
    m = depth_metrics(pred.depth, renders["a"][1])
    assert m["coverage"] > 0.97 and m["absrel"] < 0.03


def test_two_cameras_leave_the_baseline_axis_uncovered():
    rig = make_rig({"a": (0, 0, 0), "b": (0.3, 0, 0)})
    renders = render_sphere_room(rig, 64)
    pred = predict(rig, {n: v[0] for n, v in renders.items()}, SGBMMatcher())
    m = depth_metrics(pred.depth, renders["a"][1])
    assert m["absrel"] < 0.03
    rays, _ = pred.grid.rays()
    near_axis = np.abs(rays[..., 0]) > np.sin(np.radians(70))  # within 20° of the baseline (x) axis
    assert (pred.depth[near_axis] == 0).mean() > 0.9
    assert 0.5 < m["coverage"] < 0.95


def test_write_outputs(tmp_path, triangle_prediction):
    _, _, pred = triangle_prediction
    files = write_outputs(pred, tmp_path / "out")
    assert sorted(files) == sorted(["depth.npy", "depth.png", "confidence.npy", "points.ply", "depth_color.png",
                                    "confidence_color.png", "measured.png"])
    depth = np.load(files["depth.npy"])
    assert depth.dtype == np.float32 and np.array_equal(depth, pred.depth)
    from mcpdepth.io.images import read_image

    png = read_image(files["depth.png"], color=False)
    assert png.dtype == np.uint16 and np.array_equal(png, depth_to_png(depth))
    assert np.allclose(np.load(files["confidence.npy"]), pred.confidence)
    measured = read_image(files["measured.png"], color=False)
    assert measured.dtype == np.uint8 and np.array_equal(measured == 255, pred.measured)
    assert set(np.unique(measured)) <= {0, 255} and (depth[pred.measured] > 0).all()
    pts, cols = read_ply(files["points.ply"])
    assert len(pts) == int((depth > 0).sum()) and cols is not None
    assert np.allclose(np.sort(np.linalg.norm(pts, axis=1)), np.sort(depth[depth > 0]), rtol=1e-5)
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".")]  # no temporary files left


def test_range_to_points_is_the_erp_ray_times_range():
    grid = ERP(4, 8)
    depth = np.zeros((4, 8), np.float32)
    depth[1, 4] = 2.0  # lat = 22.5° up, lon = 22.5° right of +z
    img = np.full((4, 8, 3), 7, np.uint8)
    pts, cols = range_to_points(depth, grid, img)
    lat, lon = np.radians(22.5), np.radians(22.5)
    assert np.allclose(pts, [[2 * np.cos(lat) * np.sin(lon), -2 * np.sin(lat), 2 * np.cos(lat) * np.cos(lon)]], atol=1e-6)
    assert np.array_equal(cols, [[7, 7, 7]])


def test_depth_png_is_millimeters_and_saturates():
    d = np.array([[0.0, 1.2345, np.nan, 70.0, -1.0]], np.float32)
    assert depth_to_png(d).tolist() == [[0, 1234, 0, 65535, 0]]  # 1234.5 mm rounds half to even


def test_load_rig_images_errors(tmp_path):
    rig_path, _ = write_rig(tmp_path / "r", TRIANGLE, height=16)
    rig = load_rig(rig_path)
    assert set(load_rig_images(rig)) == {"a", "b", "c"}
    with pytest.raises(InputError, match="expected 3 images"):
        load_rig_images(rig, [tmp_path / "r" / "a.png"])
    write_image(tmp_path / "small.png", np.zeros((8, 16, 3), np.uint8))
    with pytest.raises(InputError, match="one size"):
        load_rig_images(rig, [tmp_path / "r" / "a.png", tmp_path / "r" / "b.png", tmp_path / "small.png"])
    write_image(tmp_path / "square.png", np.zeros((16, 16, 3), np.uint8))
    with pytest.raises(InputError, match="2:1"):
        load_rig_images(rig, [tmp_path / "square.png"] * 3)
    bare = make_rig(TRIANGLE)
    with pytest.raises(InputError, match="has no image"):
        load_rig_images(bare)


def test_output_size_rules():
    rig = make_rig(TRIANGLE)
    imgs = {n: np.zeros((32, 64, 3), np.uint8) for n in TRIANGLE}
    assert output_size(rig, imgs, PipelineConfig()) == (32, 64)
    assert output_size(rig, imgs, PipelineConfig(height=16)) == (16, 32)
    assert output_size(rig, imgs, PipelineConfig(pair_height=48)) == (24, 48)
    assert output_size(rig, imgs, PipelineConfig(height=16, pair_height=64)) == (16, 64)
    with pytest.raises(InputError):
        output_size(rig, imgs, PipelineConfig(height=2))
    # images larger than the automatic working size: capped unless asked for, or the cap is off
    assert output_size(rig, imgs, PipelineConfig(max_auto_height=16)) == (16, 32)
    assert output_size(rig, imgs, PipelineConfig(max_auto_height=0)) == (32, 64)
    assert output_size(rig, imgs, PipelineConfig(height=24, max_auto_height=16)) == (24, 48)


def test_fisheye_cameras_with_an_output_height(tmp_path):
    """Non-ERP cameras go through the camera-model registry; the output ERP size comes from ``height``."""
    size = 160
    fish = {"model": "equidistant", "fx": size / np.pi * 1.0, "fy": size / np.pi * 1.0, "cx": (size - 1) / 2,
            "cy": (size - 1) / 2, "fov_deg": 190.0}
    data = {"reference": "a", "cameras": [
        {"name": n, "position": list(p), "rotation": np.eye(3).tolist(), **fish} for n, p in TRIANGLE.items()]}
    from mcpdepth.cameras import camera_projection
    from mcpdepth.rig import rig_from_json

    rig = rig_from_json(data)
    images = {}
    erp = render_sphere_room(rig, 160)
    for cam in rig.cameras:  # resample each camera's ERP render into its fisheye image
        from mcpdepth.geometry.remap import build_map, remap

        smap = build_map(ERP(160, 320), camera_projection(cam, size, size))
        images[cam.name] = remap(erp[cam.name][0], smap)
    pred = predict(rig, images, SGBMMatcher(), PipelineConfig(height=64))
    assert pred.depth.shape == (64, 128)
    gt = render_sphere_room(rig, 64)["a"][1]
    m = depth_metrics(pred.depth, gt)
    assert m["absrel"] < 0.05
    assert 0.3 < m["coverage"] < 0.9  # the front hemisphere (190° lenses), not the back
    rays, _ = pred.grid.rays()
    assert (pred.depth[rays[..., 2] < -0.3] == 0).mean() > 0.9


def test_fusion_defaults_follow_the_matcher_kind():
    from mcpdepth.pipeline import fusion_settings

    class Dense:
        dense = True

    assert fusion_settings(PipelineConfig(), SGBMMatcher()) == (1.0, "baseline")
    assert fusion_settings(PipelineConfig(), Dense()) == (5.0, "disparity")
    assert fusion_settings(PipelineConfig(fusion_tolerance=0.2, fusion_precision="baseline"), Dense()) == (0.2, "baseline")
    with pytest.raises(ValueError, match="fusion_precision"):
        fusion_settings(PipelineConfig(fusion_precision="pixels"), Dense())
    with pytest.raises(ValueError, match="fusion_tolerance"):
        fusion_settings(PipelineConfig(fusion_tolerance=0.0), SGBMMatcher())


def test_dense_matcher_fuses_with_per_candidate_precision():
    import torch

    from mcpdepth.fusion.classical import fuse_classical
    from mcpdepth.fusion.precision import range_precision

    class DenseSGBM(SGBMMatcher):
        dense = True

    rig = make_rig(TRIANGLE)
    renders = render_sphere_room(rig, 64)
    config = PipelineConfig(outlier_ratio=0, fill_holes=0, complete=False)  # the fusion alone
    pred = predict(rig, {n: v[0] for n, v in renders.items()}, DenseSGBM(), config)
    ranges = torch.from_numpy(np.stack([r.range for r in pred.pairs]))
    confs = torch.from_numpy(np.stack([r.range_confidence for r in pred.pairs]))
    # the weighted median does not depend on the per-pixel scale of the weights: raw precisions give the same
    prec = range_precision(ranges, [r.pair for r in pred.pairs], rig.reference_camera, pred.grid)
    prec = torch.where(prec > 0, prec, torch.ones_like(prec))
    ref, _ = fuse_classical(ranges[None], confs[None], rel_tolerance=5.0, precision=prec[None])
    np.testing.assert_allclose(pred.depth, ref[0].numpy(), rtol=1e-5)
    gt = renders[rig.reference_camera.name][1]
    m = depth_metrics(pred.depth, gt)
    assert m["absrel"] < 0.04 and m["coverage"] > 0.95  # SGBM posing as dense: a sanity bound, not a target


def test_learned_select_fusion_starts_at_the_classical_and_checks_the_rig():
    import torch

    from mcpdepth.fusion import FusionNet
    from mcpdepth.fusion.network import PRIOR_LOGIT

    rig = make_rig(TRIANGLE)
    images = {n: v[0] for n, v in render_sphere_room(rig, 32).items()}
    config = PipelineConfig(outlier_ratio=0, fill_holes=0, complete=False)  # the fusion alone
    classical = predict(rig, images, SGBMMatcher(), config)
    torch.manual_seed(0)
    net = FusionNet(3, 3, 20.0, channels=(8, 16), head="select").eval()
    learned = predict(rig, images, SGBMMatcher(), dataclasses.replace(config, fusion="net"), fusion_model=net)
    # an untrained select head puts weight 1 / (1 + 3 e^-6) on the classical fusion, the rest on the pairs
    ok = classical.depth > 0
    assert ok.mean() > 0.9 and ((learned.depth > 0) == ok).all()
    np.testing.assert_array_equal(learned.confidence, classical.confidence)
    w = np.exp(PRIOR_LOGIT) / (np.exp(PRIOR_LOGIT) + 3)
    assert np.abs(np.log(learned.depth[ok] / classical.depth[ok])).max() < 2 * (1 - w)
    with pytest.raises(InputError, match="4 cameras and 6 pairs"):
        predict(rig, images, SGBMMatcher(), dataclasses.replace(config, fusion="net"),
                fusion_model=FusionNet(6, 4, 20.0, channels=(8, 16), head="select"))


def test_min_resolvable_disparity_follows_the_precision():
    from mcpdepth.matching.base import DISPARITY_PRECISION, min_resolvable_disparity
    from mcpdepth.matching.network import NETWORK_DISPARITY_PRECISION, NetworkMatcher
    from mcpdepth.stereo import create_model

    assert min_resolvable_disparity(SGBMMatcher(), 512, 0.25) == pytest.approx(DISPARITY_PRECISION / 0.25)
    assert min_resolvable_disparity(SGBMMatcher(), 512, 0.0) == 0.0
    net = NetworkMatcher(create_model("mcp-lite", max_disparity=16), match_height=128)
    # matched at 128 rows, scaled to 1024: its quarter pixel is two pixels of the 1024-row pair
    assert min_resolvable_disparity(net, 1024, 0.25) == pytest.approx(8 * NETWORK_DISPARITY_PRECISION / 0.25)
    assert min_resolvable_disparity(net, 128, 0.25) == pytest.approx(NETWORK_DISPARITY_PRECISION / 0.25)


class _FarMatcher:
    """A matcher that claims every pixel at a disparity of 0.05 px (a sky, or a plain wall matched wrongly)."""

    name = "far"
    dense = True

    def match(self, left, right, max_disparity):
        import torch

        shape = (left.shape[0],) + tuple(left.shape[-2:])
        return torch.full(shape, 0.05), torch.ones(shape)


@pytest.mark.parametrize("max_range_error", [0.25, 0.0])
def test_ranges_beyond_what_a_pair_resolves_stay_unknown(max_range_error):
    from mcpdepth.geometry.cylindrical import Cylindrical
    from mcpdepth.geometry.stereo import cylindrical_disparity_to_range

    rig = make_rig(TRIANGLE)
    renders = render_sphere_room(rig, 32)
    config = PipelineConfig(max_range_error=max_range_error, fill_holes=0, outlier_ratio=0)
    pred = predict(rig, {n: v[0] for n, v in renders.items()}, _FarMatcher(), config)
    if max_range_error:
        # 0.05 px is a fifth of the quarter-pixel precision: ranges of R B / 0.05 (km) are not measurements
        assert (pred.depth == 0).all() and (pred.confidence == 0).all()
    else:  # the check off: the same matcher gives ranges tens of times the room
        far = cylindrical_disparity_to_range(np.full((1, 32), 0.05), Cylindrical(height=64, width=32), 0.3)
        assert (pred.depth > 0).mean() > 0.5 and pred.depth.max() > 10 * RADIUS and far.min() > 10 * RADIUS


def test_match_pair_asks_a_matcher_that_takes_columns_only_for_the_columns_it_keeps():
    """The pair is widened by the matching margin on both sides and cropped after matching: a matcher that says
    it takes ``columns`` is told which (the crop), one that does not is called as the protocol says."""
    import torch

    from mcpdepth.pipeline import match_pair

    calls = []

    class Spy:
        name = "spy"

        def match(self, left, right, max_disparity, **kwargs):
            calls.append((left.shape[-1], kwargs))
            zeros = torch.zeros(left.shape[0], *left.shape[-2:])
            return zeros, zeros

    class Cropping(Spy):
        takes_columns = True

    rig = make_rig({"a": (0, 0, 0), "b": (1.0, 0, 0)})
    images = {n: np.full((32, 64, 3), 128, np.uint8) for n in ("a", "b")}
    pair = rig.pairs()[0]
    for matcher in (Spy(), Cropping()):
        proj, _, _, disp, _ = match_pair(matcher, images["a"], images["b"], pair, 64)
        assert disp.shape == (64, proj.width)
    (wide, plain), (wide2, cropping) = calls
    assert plain == {} and wide == wide2 > proj.width
    margin = (wide - proj.width) // 2
    assert cropping == {"columns": (margin, margin + proj.width)}


def test_pairs_matched_in_threads_give_the_same_prediction():
    """``pair_threads`` changes when pairs are matched, not what: every output is byte-equal to one at a time."""
    rig = make_rig({"a": (0.0, 0.0, 0.0), "b": (0.3, 0.0, 0.0), "c": (0.0, -0.3, 0.0), "d": (0.3, -0.3, 0.0)})
    images = {n: v[0] for n, v in render_sphere_room(rig, 64, seed=3).items()}
    one = predict(rig, images, SGBMMatcher(), PipelineConfig(pair_threads=1))
    two = predict(rig, images, SGBMMatcher(), PipelineConfig(pair_threads=3))
    assert np.count_nonzero(one.depth) > 0.5 * one.depth.size
    for a, b in ((one.depth, two.depth), (one.confidence, two.confidence), (one.measured, two.measured)):
        np.testing.assert_array_equal(a, b)
    assert [p.pair.name for p in one.pairs] == [p.pair.name for p in two.pairs]
    for p, q in zip(one.pairs, two.pairs):
        np.testing.assert_array_equal(p.range, q.range)


def test_pair_threads_follow_the_matcher_and_the_thread_budget(monkeypatch):
    import torch

    from mcpdepth.pipeline import pair_threads

    class Serial:
        name = "serial"

    auto = PipelineConfig()
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    assert pair_threads(auto, SGBMMatcher(), 6) == 2
    assert pair_threads(auto, SGBMMatcher(), 1) == 1
    assert pair_threads(auto, Serial(), 6) == 1  # a matcher that does not say it may run concurrently
    assert pair_threads(PipelineConfig(pair_threads=4), Serial(), 3) == 3  # asked for: at most one per pair
    monkeypatch.setattr(torch, "get_num_threads", lambda: 1)  # e.g. a frame worker given one thread
    assert pair_threads(auto, SGBMMatcher(), 6) == 1


def test_a_one_pair_rig_checks_its_matches_correlation_and_fills_only_near_them():
    """A top-bottom pair has no second pair: each match must also correlate, and its holes are filled only
    within ``single_pair_gap_deg`` of a match; with both off it is predicted as before (all matched, no fill)."""
    rig = make_rig({"a": (0.0, 0.0, 0.0), "b": (0.0, -0.3, 0.0)})
    renders = render_sphere_room(rig, 128, seed=5)
    rays, _ = ERP(128, 256).rays()
    spot = np.array([RADIUS, 0.0, 0.0])  # a plain disc of 0.9 m radius on the wall, seen by both cameras
    images = {}
    for cam in rig.cameras:
        rgb, rng = renders[cam.name]
        points = cam.position + rng[..., None] * (rays @ cam.rotation.T)
        images[cam.name] = np.where((np.linalg.norm(points - spot, axis=-1) < 0.9)[..., None], 128, rgb).astype(np.uint8)
    off = predict(rig, images, SGBMMatcher(), PipelineConfig(single_pair_gap_deg=0, single_pair_ncc_floor=0))
    on = predict(rig, images, SGBMMatcher(), PipelineConfig())
    from mcpdepth.geometry.erp import erp_angular_distance

    np.testing.assert_array_equal(off.measured, off.depth > 0)
    assert on.measured.sum() <= off.measured.sum()  # the correlation term only lowers confidences
    assert on.confidence[on.measured].mean() < off.confidence[on.measured].mean()
    inferred = (on.depth > 0) & ~on.measured
    assert inferred.any() and (erp_angular_distance(on.measured)[inferred] <= 15.0 + 2 * 180 / 128).all()
    # the cameras are within 0.3 m of the 3 m sphere's centre: its range from the reference is 2.7-3.3 m
    assert (on.depth[inferred] > 2.6).all() and (on.depth[inferred] < 3.4).all()


def test_the_reference_sees_its_fisheye_field_of_view_and_all_of_an_erp():
    """``RigGeometry.reference_sees``: a 190° fisheye reference sees the 190° cap about its axis (and its image's
    square cuts it no further here); an ERP reference sees the whole sphere. The completion keeps the fisheye's blank
    surround out of the footing bounds (its segments are no surfaces)."""
    from mcpdepth.pipeline import RigGeometry
    from mcpdepth.rig import rig_from_json

    size = 160
    fish = {"model": "equidistant", "fx": size / np.pi, "fy": size / np.pi, "cx": (size - 1) / 2,
            "cy": (size - 1) / 2, "fov_deg": 190.0}
    rig = rig_from_json({"reference": "a", "cameras": [
        {"name": n, "position": list(p), "rotation": np.eye(3).tolist(), **fish} for n, p in TRIANGLE.items()]})
    grid = ERP(64, 128)
    geometry = RigGeometry(rig.reference_camera, [], {c.name: (size, size) for c in rig.cameras}, 64, 0.5)
    sees = geometry.reference_sees(grid)
    angle = np.degrees(np.arccos(np.clip(grid.rays(np.float64)[0][..., 2], -1, 1)))  # from the optical axis (+z)
    assert sees.shape == grid.shape and sees.dtype == bool
    assert sees[angle < 90].all() and not sees[angle > 100].any()
    assert abs(sees.mean() - (1 - np.cos(np.radians(95))) / 2) < 0.03  # the cap's share of the sphere
    erp_rig = rig_from_json({"reference": "a", "cameras": [
        {"name": n, "position": list(p), "rotation": np.eye(3).tolist(), "model": "erp"} for n, p in TRIANGLE.items()]})
    erp_geometry = RigGeometry(erp_rig.reference_camera, [], {c.name: (64, 128) for c in erp_rig.cameras}, 64, 0.5)
    assert erp_geometry.reference_sees(grid).all()


def _fisheye_ring_images(size: int = 160, fov_deg: float = 220.0):
    """Four equidistant fisheyes 0.2 m from the centre, 90° apart, looking outward (SweepNet-like), in the
    sphere room: ``(rig, images)``."""
    from mcpdepth.cameras import camera_projection
    from mcpdepth.geometry.remap import build_map, remap
    from mcpdepth.rig import rig_from_json

    f = (size / 2) / np.radians(fov_deg / 2)
    cams = []
    for i, deg in enumerate((0, 90, 180, 270)):
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        cams.append({"name": f"cam{i + 1}", "position": [0.2 * s, 0.0, 0.2 * c],
                     "rotation": [[c, 0, s], [0, 1, 0], [-s, 0, c]], "model": "equidistant", "fx": f, "fy": f,
                     "cx": (size - 1) / 2, "cy": (size - 1) / 2, "fov_deg": fov_deg})
    rig = rig_from_json({"reference": "cam1", "cameras": cams})
    erp = render_sphere_room(rig, size)
    return rig, {c.name: remap(erp[c.name][0], build_map(ERP(size, 2 * size), camera_projection(c, size, size)))
                 for c in rig.cameras}


def test_a_fisheye_reference_keeps_only_measured_pixels_in_its_blank_surround():
    """Behind a 220° fisheye reference the other cameras' pairs still measure, but the completion has no image
    to follow there: by default only those measured pixels are kept; ``fill_blind_surround`` fills around them."""
    from mcpdepth.pipeline import RigGeometry

    rig, images = _fisheye_ring_images()
    default = predict(rig, images, SGBMMatcher(), PipelineConfig(height=64))
    filled = predict(rig, images, SGBMMatcher(), PipelineConfig(height=64, fill_blind_surround=True))
    sees = RigGeometry(rig.reference_camera, [], {c.name: images[c.name].shape[:2] for c in rig.cameras}, 64,
                       0.5).reference_sees(default.grid)
    assert 0.1 < (~sees).mean() < 0.4  # the 140° cap behind the lens
    blind = ~sees
    gt = render_sphere_room(rig, 64)["cam1"][1]
    measured_behind = blind & default.measured & (default.depth > 0)
    assert measured_behind.sum() > 0.2 * blind.sum()  # the pairs of cam2, cam3 and cam4 see behind cam1
    assert np.median(np.abs(default.depth[measured_behind] / gt[measured_behind] - 1)) < 0.05
    assert (default.depth[blind & ~default.measured] == 0).all()  # inferred: none
    assert (filled.depth[blind & ~filled.measured] > 0).sum() > 0.05 * blind.sum()  # the switch is live
    # in front of the lens nothing depends on the switch
    np.testing.assert_array_equal(default.measured[sees], filled.measured[sees])
    # the point cloud behind the lens takes the other cameras' colours of its points (the room's texture is on
    # its wall, the same from every camera), in front the reference's own
    import cv2

    fine = render_sphere_room(rig, 160)["cam1"][0]  # the texture the fisheye images were resampled from
    scale = 160 / 64
    v, u = np.mgrid[0:64, 0:128]
    truth = cv2.remap(fine, ((u + 0.5) * scale - 0.5).astype(np.float32), ((v + 0.5) * scale - 0.5).astype(np.float32),
                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).astype(float)
    behind = measured_behind & (np.abs(default.depth / gt - 1) < 0.02)
    error = np.median(np.abs(default.image[behind].astype(float) - truth[behind]))
    unrelated = np.median(np.abs(np.roll(truth, 7, axis=1)[behind] - truth[behind]))  # a wrong pixel's colour
    print(f"colours behind the lens: {error:.1f} gray levels off in the median (unrelated pixels {unrelated:.1f})")
    assert error < 0.5 * unrelated
    assert (default.image[blind & (default.depth <= 0)] == 0).all()
