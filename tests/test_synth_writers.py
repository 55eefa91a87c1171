"""Dataset layouts written by the synth writers and read back: file names, shapes, dtypes, values; the CLI."""

import json

import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.geometry import Cassini
from mcpdepth.geometry.stereo import range_to_cassini_disparity
from mcpdepth.io.images import read_image, read_npy
from mcpdepth.rig import load_rig
from mcpdepth.synth import builtin_rig, make_scene, write_3d60, write_deep360, write_native, write_split
from mcpdepth.io.exr import read_exr
from mcpdepth.synth.writers import deep360_pairs_of


def test_native_layout_round_trip(tmp_path):
    rig = builtin_rig("triangle")
    scene = make_scene(4, "indoor", rig)
    rel = write_native(tmp_path, "scene00000", scene, rig, 16, split="val")
    write_split(tmp_path, "val", [rel.as_posix()])
    assert (tmp_path / "val.txt").read_text() == "val/scene00000\n"
    folder = tmp_path / rel
    loaded = load_rig(folder / "rig.json")
    assert loaded.names == ["center", "right", "up"]
    meta = json.loads((folder / "rig.json").read_text())["synth"]
    assert meta == {"seed": 4, "kind": "indoor", "max_range": 20.0, "height": 16}
    for cam in loaded.cameras:
        np.testing.assert_allclose(cam.position, rig.camera(cam.name).position)
        img = read_image(loaded.image_path(cam))
        rng = np.load(folder / f"{cam.name}_range.npy")
        assert img.shape == (16, 32, 3) and img.dtype == np.uint8
        assert rng.shape == (16, 32) and rng.dtype == np.float32 and (rng > 0.3).all()


def test_deep360_layout_round_trip(tmp_path):
    rig = builtin_rig("square")
    scene = make_scene(6, "outdoor", rig)
    write_deep360(tmp_path, 3, scene, rig, height=16)
    base = tmp_path / "ep1_500frames" / "training"
    names = sorted(p.name for p in (base / "rgb").iterdir())
    pairs = ["12", "13", "14", "23", "24", "34"]
    assert names == sorted(f"000003_{p}_rgb{s}.png" for p in pairs for s in (1, 2))
    assert sorted(p.name for p in (base / "disp").iterdir()) == [f"000003_{p}_disp.npz" for p in pairs]
    depth = read_npy(base / "depth" / "000003_depth.npz")
    assert depth.shape == (32, 16) and depth.dtype == np.float32 and depth.max() == 1000.0  # the sky
    cas = Cassini(32, 16)
    for code, pair in deep360_pairs_of(rig):
        with np.load(base / "disp" / f"000003_{code}_disp.npz") as f:
            disp, valid = f["arr_0"], f["valid"]
        assert disp.dtype == np.float32 and disp.shape == (32, 16) and valid.dtype == bool
        assert read_image(base / "rgb" / f"000003_{code}_rgb1.png").shape == (32, 16, 3)
        if code == "12":  # the depth map is camera 1's range in pair 12's Cassini image
            np.testing.assert_allclose(disp, range_to_cassini_disparity(depth.astype(np.float64), cas, 1.0),
                                       rtol=1e-4, atol=1e-5)


def test_deep360_pairs_are_the_datasets_frames():
    from mcpdepth.datasets import frames  # the project's own module: missing fails
    ours = deep360_pairs_of(builtin_rig("square", rotate=True, seed=3))  # orientations do not matter
    for (code, pair), ref in zip(ours, frames.deep360_pairs()):
        assert (pair.left.name, pair.right.name) == frames.DEEP360_PAIRS[code]
        np.testing.assert_allclose(pair.rotation, ref.rotation, atol=1e-12)
        assert pair.baseline == pytest.approx(frames.DEEP360_BASELINES[code])


def test_3d60_layout_round_trip(tmp_path):
    rig = builtin_rig("triangle")
    scene = make_scene(9, "outdoor", rig)
    line = write_3d60(tmp_path, 7, "synthA", scene, rig, height=16)
    paths = line.split()
    assert len(paths) == 9 and paths[0] == "./Matterport3D/7_synthA_color_0_Left_Down_0.0.png"
    assert paths[4] == "./Matterport3D/7_synthA_depth_0_Right_0.0.exr"
    assert paths[8] == "./Matterport3D/7_synthA_normal_0_Up_0.0.exr"
    for p in paths:
        assert (tmp_path / p).is_file()
    rgb = read_image(tmp_path / paths[0])
    depth = read_exr(tmp_path / paths[3])
    normals = read_exr(tmp_path / paths[6])
    assert rgb.shape == (16, 32, 3) and depth.shape == (16, 32) and depth.dtype == np.float32
    sky = np.isinf(depth)
    assert sky.any() and (rgb[sky] == 64).all() and np.isfinite(depth[~sky]).all()
    assert normals.shape == (16, 32, 3)
    np.testing.assert_allclose(np.linalg.norm(normals[~sky], axis=-1), 1.0, atol=1e-5)
    # normals face the camera: their dot product with the pixel's ray is negative
    from mcpdepth.geometry import ERP

    rays, _ = ERP(16, 32).rays()
    assert (np.einsum("...i,...i->...", normals, rays)[~sky] < 0).all()


def test_3d60_npy_depth_is_what_the_loader_reads(tmp_path):
    from mcpdepth.datasets import threed60  # the project's own module: missing fails
    rig = builtin_rig("triangle")
    line = write_3d60(tmp_path, 0, "s", make_scene(1, "indoor", rig), rig, height=8, depth_format="npy")
    depth_exr_name = tmp_path / line.split()[3]
    assert not depth_exr_name.exists() and depth_exr_name.with_suffix(".npy").is_file()
    rng = threed60.read_depth(depth_exr_name)
    assert rng.shape == (8, 16) and (rng > 0).all()


def test_cli_is_deterministic_for_any_worker_count(tmp_path):
    args = ["synth", "--rig", "vertical", "--scenes", "2", "--height", "8", "--kind", "mixed", "--seed", "5"]
    assert main(args + ["--out", str(tmp_path / "a"), "--workers", "1"]) == 0
    assert main(args + ["--out", str(tmp_path / "b"), "--workers", "2"]) == 0
    a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert a == b and len(a) == 1 + 2 * 5  # split file + (rig.json, 2 png, 2 npy) per scene
    for p in a:
        if p.suffix == ".npy":
            np.testing.assert_array_equal(np.load(tmp_path / "a" / p), np.load(tmp_path / "b" / p))
        elif p.suffix == ".png":
            np.testing.assert_array_equal(read_image(tmp_path / "a" / p), read_image(tmp_path / "b" / p))


def test_cli_rejects_bad_input(tmp_path, capsys):
    assert main(["synth", "--rig", "triangle", "--layout", "deep360", "--out", str(tmp_path)]) == 2
    assert "needs a 4-camera rig" in capsys.readouterr().err
    assert main(["synth", "--rig", str(tmp_path / "missing.json"), "--out", str(tmp_path)]) == 2
    assert "rig file not found" in capsys.readouterr().err
