"""``mcpdepth convert``: every target, the pair frame options, and bad input (one line, exit 2, nothing written)."""

import json
import math

import cv2
import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.geometry import ERP, Cassini, Cubemap, Cylindrical, build_map, remap
from mcpdepth.io.images import read_image
from mcpdepth.rig import load_rig, pair_rotation

H = 32  # ERP 32 x 64


def erp_rgb() -> np.ndarray:
    rays, _ = ERP(H, 2 * H).rays()
    return np.clip((rays * 0.45 + 0.5) * 255, 0, 255).round().astype(np.uint8)


@pytest.fixture
def erp_png(tmp_path):
    path = tmp_path / "erp.png"
    cv2.imwrite(str(path), erp_rgb()[..., ::-1])
    return path


def run(*args) -> int:
    return main(["convert", *map(str, args)])


@pytest.mark.parametrize("to, shape", [("erp", (32, 64)), ("cassini", (64, 32)), ("cylindrical", (64, 32)),
                                       ("cubemap", (48, 64)), ("perspective", (24, 32))])
def test_every_target_with_default_sizes(tmp_path, erp_png, to, shape, capsys):
    out = tmp_path / f"{to}.png"
    assert run(erp_png, out, "--to", to) == 0
    img = read_image(out)
    assert img.shape == (*shape, 3) and img.dtype == np.uint8
    assert "wrote" in capsys.readouterr().out


def test_cassini_values_match_the_library(tmp_path, erp_png):
    out = tmp_path / "c.png"
    assert run(erp_png, out, "--to", "cassini", "--axis", "0,0,1", "--height", 48, "--width", 20) == 0
    rot = pair_rotation(np.zeros(3), np.array([0.0, 0, 1]), np.eye(3))  # pair -> camera
    expected = remap(erp_rgb(), build_map(ERP(H, 2 * H), Cassini(48, 20), rot))
    np.testing.assert_array_equal(read_image(out), expected)


def test_cylinder_fov_and_cubemap_layout_options(tmp_path, erp_png):
    assert run(erp_png, tmp_path / "cyl.png", "--to", "cylindrical", "--fov", 90) == 0
    assert read_image(tmp_path / "cyl.png").shape[:2] == (64, Cylindrical.for_pair(64, fov_deg=90).width)
    assert run(erp_png, tmp_path / "cube.png", "--to", "cubemap", "--layout", "horizontal", "--face-size", 8) == 0
    cube = read_image(tmp_path / "cube.png")
    assert cube.shape[:2] == (8, 48)
    expected = remap(erp_rgb(), build_map(ERP(H, 2 * H), Cubemap.from_face_size(8, "horizontal")))
    np.testing.assert_array_equal(cube, expected)


def test_perspective_yaw_and_pitch(tmp_path, erp_png):
    out = tmp_path / "p.png"
    assert run(erp_png, out, "--to", "perspective", "--height", 9, "--width", 9, "--persp-fov", 40, "--yaw", 90) == 0
    center = read_image(out)[4, 4].astype(int)
    # the view looks along +x: color (0.45 + 0.5, 0.5, 0.5) * 255
    np.testing.assert_allclose(center, [242, 128, 128], atol=3)
    assert run(erp_png, out, "--to", "perspective", "--height", 9, "--width", 9, "--persp-fov", 40, "--pitch", 90) == 0
    # up is -y; the pole reads the ERP's top row (2.8° off the pole at 32 rows), hence the looser bound
    np.testing.assert_allclose(read_image(out)[4, 4].astype(int), [128, 13, 128], atol=8)


def test_rig_pair_frame_and_camera_choice(tmp_path, erp_png):
    c, s = math.cos(0.4), math.sin(0.4)
    rig = {"cameras": [
        {"name": "a", "model": "erp", "position": [0, 0, 0], "rotation": np.eye(3).tolist()},
        {"name": "b", "model": "erp", "position": [0.3, 0.1, 0.2], "rotation": [[c, 0, s], [0, 1, 0], [-s, 0, c]]}]}
    rig_path = tmp_path / "rig.json"
    rig_path.write_text(json.dumps(rig))
    pair = load_rig(rig_path).pair("a", "b")
    for camera, flag in ((pair.left, []), (pair.right, ["--camera", "b"])):
        out = tmp_path / f"pair_{camera.name}.png"
        assert run(erp_png, out, "--to", "cylindrical", "--rig", rig_path, "--pair", "a,b", *flag) == 0
        expected = remap(erp_rgb(), build_map(ERP(H, 2 * H), Cylindrical.for_pair(64), pair.camera_to_pair(camera).T))
        np.testing.assert_array_equal(read_image(out), expected)


def test_gray_16_bit_and_arrays(tmp_path):
    rays, _ = ERP(H, 2 * H).rays()
    gray = ((rays[..., 2] + 1) * 20000).astype(np.uint16)
    src = tmp_path / "depth.png"
    cv2.imwrite(str(src), gray)
    assert run(src, tmp_path / "g.png", "--to", "cassini") == 0
    out = cv2.imread(str(tmp_path / "g.png"), cv2.IMREAD_UNCHANGED)
    assert out.dtype == np.uint16 and out.shape == (64, 32)
    # arrays: nearest by default, so every value comes from the input
    depth = np.random.default_rng(0).choice(np.array([1.5, 7.0, 30.0], np.float32), size=(H, 2 * H))
    np.save(tmp_path / "d.npy", depth)
    assert run(tmp_path / "d.npy", tmp_path / "d_cas.npy", "--to", "cassini", "--axis", "1,1,0") == 0
    arr = np.load(tmp_path / "d_cas.npy")
    assert arr.shape == (64, 32) and arr.dtype == np.float32 and set(np.unique(arr)) <= {1.5, 7.0, 30.0}


def _listing(path):
    return sorted(p.relative_to(path) for p in path.rglob("*"))


def bad_cases(tmp_path, erp_png):
    (tmp_path / "corrupt.png").write_bytes(b"not a png at all")
    cv2.imwrite(str(tmp_path / "square.png"), np.zeros((16, 16, 3), np.uint8))
    (tmp_path / "rig.json").write_text(json.dumps({"cameras": [
        {"name": "a", "model": "erp", "position": [0, 0, 0], "rotation": np.eye(3).tolist()},
        {"name": "b", "model": "erp", "position": [1, 0, 0], "rotation": np.eye(3).tolist()},
        {"name": "c", "model": "erp", "position": [0, 1, 0], "rotation": np.eye(3).tolist()}]}))
    (tmp_path / "outdir").mkdir()
    out = tmp_path / "out.png"
    rig = ["--rig", tmp_path / "rig.json"]
    return {
        "missing": ([tmp_path / "nope.png", out, "--to", "cassini"], "nope.png: image file not found"),
        "corrupt": ([tmp_path / "corrupt.png", out, "--to", "cassini"], "corrupt.png: not a readable image"),
        "not 2:1": ([tmp_path / "square.png", out, "--to", "cassini"], "must be 2:1"),
        "axis text": ([erp_png, out, "--to", "cassini", "--axis", "x"], "--axis: expected three numbers"),
        "axis two": ([erp_png, out, "--to", "cassini", "--axis", "1,0"], "--axis: expected three numbers"),
        "axis zero": ([erp_png, out, "--to", "cassini", "--axis", "0,0,0"], "--axis: the baseline direction"),
        "axis nan": ([erp_png, out, "--to", "cassini", "--axis", "nan,0,1"], "--axis: expected three numbers"),
        "unknown camera": ([erp_png, out, "--to", "cassini", *rig, "--pair", "a,zz"], "no camera named 'zz'"),
        "camera not in pair": ([erp_png, out, "--to", "cassini", *rig, "--pair", "a,b", "--camera", "c"],
                               "not in the pair"),
        "pair without rig": ([erp_png, out, "--to", "cassini", "--pair", "a,b"], "need --rig"),
        "rig without pair": ([erp_png, out, "--to", "cassini", *rig], "--rig needs --pair"),
        "missing rig": ([erp_png, out, "--to", "cassini", "--rig", tmp_path / "no.json", "--pair", "a,b"],
                        "rig file not found"),
        "output is a folder": ([erp_png, tmp_path / "outdir", "--to", "cassini"], "output is a folder"),
        "unwritable output": ([erp_png, tmp_path / "erp.png" / "x.png", "--to", "cassini"], "cannot write here"),
        "unknown suffix": ([erp_png, tmp_path / "out.xyz", "--to", "cassini"], "cannot write an image"),
        "fov and width": ([erp_png, out, "--to", "cylindrical", "--fov", 90, "--width", 10], "--width or --fov"),
        "bad fov": ([erp_png, out, "--to", "cylindrical", "--fov", 200], "FoV must be in (0, 180)"),
        "bad size": ([erp_png, out, "--to", "cassini", "--height", 0], "--height: must be a positive"),
        "bad perspective": ([erp_png, out, "--to", "perspective", "--persp-fov", 0], "FoV must be in (0, 180)"),
    }


CASE_NAMES = ["missing", "corrupt", "not 2:1", "axis text", "axis two", "axis zero", "axis nan", "unknown camera",
              "camera not in pair", "pair without rig", "rig without pair", "missing rig", "output is a folder",
              "unwritable output", "unknown suffix", "fov and width", "bad fov", "bad size", "bad perspective"]


@pytest.mark.parametrize("case", CASE_NAMES)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, erp_png, capsys, case):
    cases = bad_cases(tmp_path, erp_png)
    assert sorted(cases) == sorted(CASE_NAMES)
    args, message = cases[case]
    before = _listing(tmp_path)
    assert run(*args) == 2
    err = capsys.readouterr().err
    assert err.startswith("mcpdepth convert: error: ") and message in err and err.count("\n") == 1
    assert _listing(tmp_path) == before
