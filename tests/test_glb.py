"""GLB point clouds: trimesh opens them with the right point count, positions (glTF's y up) and colours; the
container is well formed; non-finite points are dropped; no points is still a valid file; predict --glb."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh

from mcpdepth.cli import main
from mcpdepth.io.glb import write_glb
from mcpdepth.io.ply import read_ply

from test_pipeline import TRIANGLE, write_rig


def _load(path):
    scene = trimesh.load(str(path), force="scene")
    clouds = [g for g in scene.geometry.values() if isinstance(g, trimesh.PointCloud)]
    return scene, clouds


def test_trimesh_reads_points_and_colours_back_exactly(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(1001, 3)).astype(np.float32)  # an odd count: the chunks still align
    cols = rng.integers(0, 256, (1001, 3), dtype=np.uint8)
    path = write_glb(tmp_path / "a.glb", pts, cols)
    _, clouds = _load(path)
    assert len(clouds) == 1 and len(clouds[0].vertices) == 1001
    # glTF is y up, looking down -z: the camera frame's (x, y, z) is stored as (x, -y, -z)
    np.testing.assert_array_equal(np.asarray(clouds[0].vertices, np.float32), pts * [1, -1, -1])
    np.testing.assert_array_equal(np.asarray(clouds[0].colors)[:, :3], cols)
    assert (np.asarray(clouds[0].colors)[:, 3] == 255).all()


def test_the_container_is_well_formed(tmp_path):
    pts = np.array([[0.0, 1.0, 2.0], [-3.0, 4.0, 5.0], [1.0, -1.0, 0.5]], np.float32)
    data = write_glb(tmp_path / "b.glb", pts, np.zeros((3, 3), np.uint8)).read_bytes()
    magic, version, length = struct.unpack("<4sII", data[:12])
    assert (magic, version, length) == (b"glTF", 2, len(data))
    json_len, kind = struct.unpack("<I4s", data[12:20])
    assert kind == b"JSON" and json_len % 4 == 0
    gltf = json.loads(data[20:20 + json_len])
    bin_len, kind = struct.unpack("<I4s", data[20 + json_len:28 + json_len])
    assert kind == b"BIN\x00" and bin_len == gltf["buffers"][0]["byteLength"] == 3 * 12 + 3 * 4
    position = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    assert position["min"] == [-3.0, -4.0, -5.0] and position["max"] == [1.0, 1.0, -0.5]  # glTF axes, required
    assert gltf["meshes"][0]["primitives"][0]["mode"] == 0  # POINTS


def test_non_finite_points_are_dropped_and_no_points_is_a_valid_file(tmp_path):
    pts = np.array([[0, 0, 1], [np.nan, 0, 0], [1, 2, 3], [0, np.inf, 0]], np.float64)
    cols = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12]], np.uint8)
    _, clouds = _load(write_glb(tmp_path / "c.glb", pts, cols))
    np.testing.assert_array_equal(clouds[0].vertices, [[0, 0, -1], [1, -2, -3]])
    np.testing.assert_array_equal(np.asarray(clouds[0].colors)[:, :3], [[1, 2, 3], [7, 8, 9]])
    scene, clouds = _load(write_glb(tmp_path / "empty.glb", np.zeros((0, 3)), np.zeros((0, 3), np.uint8)))
    assert clouds == [] and len(scene.geometry) == 0
    _, clouds = _load(write_glb(tmp_path / "plain.glb", np.eye(3)))  # no colours
    assert len(clouds[0].vertices) == 3


def test_mismatched_colours_write_nothing(tmp_path):
    with pytest.raises(ValueError):
        write_glb(tmp_path / "d.glb", np.zeros((3, 3)), np.zeros((2, 3), np.uint8))
    assert not list(tmp_path.iterdir())


def test_predict_glb_holds_the_ply_cloud(tmp_path):
    rig_file, _ = write_rig(tmp_path / "rig", TRIANGLE, height=32)
    out = tmp_path / "out"
    assert main(["predict", "--rig", str(rig_file), "--out", str(out), "--quiet", "--no-refine", "--glb"]) == 0
    ply_points, ply_colors = read_ply(out / "points.ply")
    _, clouds = _load(out / "points.glb")
    assert len(clouds[0].vertices) == len(ply_points) == int((np.load(out / "depth.npy") > 0).sum())
    np.testing.assert_array_equal(np.asarray(clouds[0].vertices, np.float32), ply_points * [1, -1, -1])
    np.testing.assert_array_equal(np.asarray(clouds[0].colors)[:, :3], ply_colors)
    assert len(np.unique(ply_colors, axis=0)) > 10  # the image's colours, not one default
