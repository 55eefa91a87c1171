"""Calibration importers (OCamCalib + poses, OpenCV YAML) and the ``mcpdepth rig`` command."""

import argparse
import json
import math

import cv2
import numpy as np
import pytest

from mcpdepth.calibration import read_ocam_file, read_poses_file, rig_from_ocamcalib, rig_from_opencv_yaml
from mcpdepth.calibration.ocamcalib import rotation_from_vector
from mcpdepth.cameras import camera_projection
from mcpdepth.cli import rig as rig_cli
from mcpdepth.errors import InputError
from mcpdepth.rig import load_rig, rig_from_json

OCAM_TEXT = """#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world

5 -3.865249e+02 0.000000e+00 1.290965e-03 -1.811634e-06 2.396821e-09

#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam

4 601.314000 375.411000 -23.745000 -32.876300

#center: "row" and "column", starting from 0 (C convention)

801.017555 799.043287

#affine parameters "c", "d", "e"

0.999210 -0.021197 0.022237

#image size: "height" and "width"

1532 1600
"""


def test_read_ocam_file(tmp_path):
    p = tmp_path / "ocam1.txt"
    p.write_text(OCAM_TEXT)
    f = read_ocam_file(p)
    assert f["model"] == "ocam" and f["pol"][0] == -386.5249 and len(f["pol"]) == 5 and len(f["invpol"]) == 4
    assert (f["xc"], f["yc"]) == (801.017555, 799.043287) and f["affine"] == [0.99921, -0.021197, 0.022237]
    assert f["image_size"] == [1600, 1532]  # [width, height]; the file says "height width"


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("5 -3.865249e+02", "6 -3.865249e+02"), "count 6.0 does not match 5"),
    (lambda t: t.replace("1532 1600", "1532"), "size 2"),
    (lambda t: t.replace("801.017555", "eight"), "center: expected numbers"),
    (lambda t: t.split("#affine")[0], "expected 5 data lines"),
    (lambda t: t.replace("5 -3.865249e+02", "5 3.865249e+02"), "pol\\[0\\] must be negative"),
])
def test_bad_ocam_files(tmp_path, edit, message):
    p = tmp_path / "ocam1.txt"
    p.write_text(edit(OCAM_TEXT))
    with pytest.raises(InputError, match=message) as e:
        read_ocam_file(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(InputError, match="not found"):
        read_ocam_file(tmp_path / "missing.txt")


def test_rotation_vector_matches_opencv():
    rng = np.random.default_rng(0)
    for r in list(rng.normal(size=(5, 3))) + [np.zeros(3), np.array([0, 1.6001, 0])]:
        np.testing.assert_allclose(rotation_from_vector(r), cv2.Rodrigues(r)[0], atol=1e-12)


def _sweepnet_folder(tmp_path, n=3):
    tmp_path.mkdir(exist_ok=True)
    for i in range(1, n + 1):
        (tmp_path / f"ocam{i}.txt").write_text(OCAM_TEXT)
    (tmp_path / "poses.txt").write_text("0 0 0 0 0 0\n-0.001278 1.600107 -0.060279 219.473100 -3.097406 -210.762720\n"
                                        "-0.069435 3.093020 -0.095838 6.692774 -10.276664 -417.648506\n")
    return tmp_path


def test_rig_from_ocamcalib(tmp_path):
    data = rig_from_ocamcalib(_sweepnet_folder(tmp_path), fov_deg=220)
    rig = rig_from_json(data)
    assert rig.names == ["cam1", "cam2", "cam3"] and rig.reference == "cam1"
    cam2 = rig.camera("cam2")
    # the translation (mm) is cam2's center in metres; the rotation (camera-to-rig) turns cam2's forward to +x
    np.testing.assert_allclose(cam2.position, [0.2194731, -0.003097406, -0.21076272])
    assert cam2.rotation[:, 2] @ [1, 0, 0] > 0.99
    assert camera_projection(cam2, 383, 400).fov_deg == 220
    with pytest.raises(InputError, match="2 poses for 3 ocam files"):
        (tmp_path / "poses.txt").write_text("0 0 0 0 0 0\n0 0 0 100 0 0\n")
        rig_from_ocamcalib(tmp_path)
    with pytest.raises(InputError, match="expected 6 finite numbers"):
        (tmp_path / "poses.txt").write_text("0 0 0 0 0\n")
        read_poses_file(tmp_path / "poses.txt")


K1 = np.array([[285.0, 0.0, 322.5], [0.0, 286.0, 241.0], [0.0, 0.0, 1.0]])
D1 = np.array([0.021, -0.004, 0.0013, -0.0002])
R12 = cv2.Rodrigues(np.array([0.01, -0.2, 0.02]))[0]
T12 = np.array([-120.0, 3.0, 8.0])  # mm


def _stereo_yaml(path, **extra):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in dict(K1=K1, D1=D1, K2=K1 * [[1.01], [1.01], [1]], D2=D1 * 0.9, R=R12, T=T12, **extra).items():
        fs.write(k, v)
    fs.write("model", "fisheye")
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.release()
    return path


def test_opencv_stereo_yaml_reprojects_like_opencv(tmp_path):
    rig = rig_from_json(rig_from_opencv_yaml(_stereo_yaml(tmp_path / "stereo.yaml"), units_to_m=0.001, fov_deg=190))
    cam0, cam1 = rig.camera("cam0"), rig.camera("cam1")
    assert math.isclose(rig.pair("cam0", "cam1").baseline, np.linalg.norm(T12) / 1000)
    # a point in cam0's frame, projected by OpenCV into cam1 with (R, T), and by the rig with our models
    pts = np.array([[0.5, -0.2, 2.0], [-1.0, 0.3, 1.5], [0.1, 0.1, 3.0]])
    ref, _ = cv2.fisheye.projectPoints((pts * 1000)[None], cv2.Rodrigues(R12)[0], T12, K1 * [[1.01], [1.01], [1]],
                                       D1 * 0.9)
    x_cam1 = (pts - cam1.position) @ cam1.rotation  # rig (= cam0) -> cam1: R^T (X - c)
    u, v, ok = camera_projection(cam1, 480, 640).ray_to_pixel(x_cam1 / np.linalg.norm(x_cam1, axis=1, keepdims=True))
    assert ok.all()
    np.testing.assert_allclose(np.stack([u, v], -1), ref[0], atol=1e-6)
    assert camera_projection(cam0, 480, 640).fov_deg == 190


def test_opencv_per_camera_yaml_with_rotation_vectors(tmp_path):
    p = tmp_path / "rig.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    for name, rvec, t in (("front", np.zeros(3), np.zeros(3)), ("right", np.array([0, math.pi / 2, 0]), np.array([0.0, 0, -0.3]))):
        fs.startWriteStruct(name, cv2.FileNode_MAP)
        fs.write("K", K1)
        fs.write("D", D1)
        fs.write("R", rvec)
        fs.write("T", t)
        fs.endWriteStruct()
    fs.release()
    rig = rig_from_json(rig_from_opencv_yaml(p))
    right = rig.camera("right")
    # X_cam = R X_rig + T: the center is -R^T T, and R^T is camera-to-rig
    np.testing.assert_allclose(right.position, -cv2.Rodrigues(np.array([0, math.pi / 2, 0]))[0].T @ [0, 0, -0.3],
                               atol=1e-12)
    np.testing.assert_allclose(right.rotation @ [0, 0, 1], [-1, 0, 0], atol=1e-12)
    assert right.model == "opencv_fisheye"


def test_opencv_yaml_errors(tmp_path):
    bad = tmp_path / "pinhole.yaml"
    fs = cv2.FileStorage(str(bad), cv2.FILE_STORAGE_WRITE)
    for k, v in dict(K1=K1, D1=np.array([0.1, 0.0, 0.0, 0.0, 0.0]), K2=K1, D2=np.zeros(5), R=np.eye(3), T=T12).items():
        fs.write(k, v)
    fs.release()
    with pytest.raises(InputError, match="undistort the images") as e:
        rig_from_opencv_yaml(bad)
    assert str(bad) in str(e.value)
    (tmp_path / "junk.yaml").write_text("%YAML:1.0\nfoo: [1, 2\n")
    with pytest.raises(InputError, match="not an OpenCV calibration file"):
        rig_from_opencv_yaml(tmp_path / "junk.yaml")
    with pytest.raises(InputError, match="not found"):
        rig_from_opencv_yaml(tmp_path / "none.yaml")
    p = _stereo_yaml(tmp_path / "s.yaml", R_extra=np.eye(3))
    fs = cv2.FileStorage(str(tmp_path / "norot.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("K1", K1)
    fs.release()
    with pytest.raises(InputError, match="K2 is missing"):
        rig_from_opencv_yaml(tmp_path / "norot.yaml")
    assert rig_from_opencv_yaml(p)["cameras"][1]["model"] == "opencv_fisheye"


def _cli(argv):
    parser = argparse.ArgumentParser(prog="mcpdepth")
    rig_cli.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_writes_loadable_rigs(tmp_path, capsys):
    out = tmp_path / "out" / "rig.json"
    assert _cli(["rig", "from-opencv", str(_stereo_yaml(tmp_path / "s.yaml")), "--out", str(out),
                 "--units-to-m", "0.001", "--names", "left,right"]) == 0
    rig = load_rig(out)
    assert rig.names == ["left", "right"] and "0.120" in capsys.readouterr().out
    folder = _sweepnet_folder(tmp_path / "sweep")
    (folder / "cam1").mkdir()
    cv2.imwrite(str(folder / "cam1" / "f0.png"), np.zeros((8, 8), np.uint8))
    with pytest.raises(InputError, match="image file not found"):  # cam2/f0.png is missing
        _cli(["rig", "from-ocamcalib", str(folder), "--out", str(out), "--frame", "f0"])
    assert _cli(["rig", "from-ocamcalib", str(folder), "--out", str(folder / "rig.json"), "--fov-deg", "220",
                 "--image", f"cam1={folder / 'cam1' / 'f0.png'}", "--reference", "cam2"]) == 0
    data = json.loads((folder / "rig.json").read_text())
    assert data["reference"] == "cam2" and data["cameras"][0]["image"] == "cam1/f0.png"
    up, down = tmp_path / "up.png", tmp_path / "down.png"
    for p in (up, down):
        cv2.imwrite(str(p), np.zeros((8, 16, 3), np.uint8))
    assert _cli(["rig", "top-bottom", str(up), str(down), "--out", str(tmp_path / "tb.json"), "--baseline", "0.25"]) == 0
    tb = load_rig(tmp_path / "tb.json")
    pair = tb.pairs()[0]
    assert pair.name == "up-down" and math.isclose(pair.baseline, 0.25) and tb.camera("down").position[1] == 0.25
    with pytest.raises(InputError, match="--baseline must be positive"):
        _cli(["rig", "top-bottom", str(up), str(down), "--out", str(tmp_path / "x.json"), "--baseline", "0"])
    assert not (tmp_path / "x.json").exists()
