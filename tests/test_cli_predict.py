"""``mcpdepth predict``: outputs on a small rig, and every kind of bad input as one line, exit 2, nothing written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.io.images import write_image
from mcpdepth.metrics import depth_metrics

from test_pipeline import TRIANGLE, write_rig

OUTPUTS = {"depth.npy", "depth.png", "confidence.npy", "points.ply", "depth_color.png", "confidence_color.png",
           "rig_refined.json", "measured.png"}


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("rig")
    path, renders = write_rig(folder, TRIANGLE, height=64)
    return path, renders


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main(["predict", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(code: int, err: str, *words: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mcpdepth predict: error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_predict_writes_the_spec_outputs(tmp_path, capsys, rig_dir):
    rig, renders = rig_dir
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o")
    assert code == 0, err
    assert {p.name for p in (tmp_path / "o").iterdir()} == OUTPUTS
    depth = np.load(tmp_path / "o" / "depth.npy")
    assert depth.shape == (64, 128) and depth.dtype == np.float32
    m = depth_metrics(depth, renders["a"][1])
    assert m["coverage"] > 0.95 and m["absrel"] < 0.04
    assert "wrote" in out and "coverage" in out and "(measured " in out
    from mcpdepth.io.images import read_image

    measured = read_image(tmp_path / "o" / "measured.png", color=False) == 255
    assert measured.mean() > 0.5 and (depth[measured] > 0).all()
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "n", "--no-complete", "--exr")
    assert code == 0 and "measured.png" not in {p.name for p in (tmp_path / "n").iterdir()}, err
    from mcpdepth.io.exr import read_exr

    np.testing.assert_array_equal(read_exr(tmp_path / "n" / "depth.exr"), np.load(tmp_path / "n" / "depth.npy"))


def test_fusion_options_reach_the_pipeline(tmp_path, capsys, rig_dir):
    rig, renders = rig_dir
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "a", "--quiet")
    assert code == 0, err
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "b", "--quiet", "--fusion-precision", "disparity",
                        "--fusion-tolerance", "5")
    assert code == 0, err
    a, b = np.load(tmp_path / "a" / "depth.npy"), np.load(tmp_path / "b" / "depth.npy")
    assert (a != b).mean() > 0.01  # another weighting of the same candidates
    assert depth_metrics(b, renders["a"][1])["absrel"] < 0.05


def test_set_overrides_reach_the_pipeline_as_their_flags_do(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "f", "--quiet", "--fusion-precision", "disparity",
                        "--fusion-tolerance", "5", "--no-complete")
    assert code == 0, err
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "s", "--quiet", "--set", "fusion_precision=disparity",
                        "fusion_tolerance=5", "complete=false")
    assert code == 0, err
    np.testing.assert_array_equal(np.load(tmp_path / "s" / "depth.npy"), np.load(tmp_path / "f" / "depth.npy"))
    assert "measured.png" not in {p.name for p in (tmp_path / "s").iterdir()}
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "d", "--quiet")
    assert code == 0, err
    assert (np.load(tmp_path / "d" / "depth.npy") != np.load(tmp_path / "s" / "depth.npy")).mean() > 0.01


@pytest.mark.parametrize("item, words", [("no_such_field=1", ["--set no_such_field=1", "PipelineConfig field"]),
                                         ("plane_snap", ["--set plane_snap", "FIELD=VALUE"]),
                                         ("plane_snap=abc", ["plane_snap takes a float", "'abc'"]),
                                         ("complete=maybe", ["complete takes a bool", "'maybe'"]),
                                         ("plain_extrusion=0.5", ["--set", "plain_extrusion (0.5)", "factors"]),
                                         ("plane_unmeasured_extruded=2", ["--set", "share in [0, 1]", "got 2.0"]),
                                         ("plane_split_share=-1", ["--set", "plane_split_share", "got -1.0"]),
                                         ("fill_extent=0.5", ["--set", "fill_extent is a factor", "got 0.5"]),
                                         ("footing_bound=0.9", ["--set", "footing_bound (0: off)", "got 0.9"]),
                                         ("plane_local_deg=-1", ["--set", "plane_local_deg (0: off)", "-1.0"]),
                                         ("blind_rim_deg=-2", ["--set", "blind_rim_deg is an angle", "got -2.0"])])
def test_bad_set_overrides_are_one_line(tmp_path, capsys, rig_dir, item, words):
    rig, _ = rig_dir
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--set", item)
    _one_line_error(code, err, *words)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_config_overrides_are_typed_like_the_fields():
    from mcpdepth.cli.overrides import config_overrides
    from mcpdepth.pipeline import PipelineConfig

    got = config_overrides(["plane_snap=0", "segment_planes=no", "plane_hull_margin=none", "edge_band=3",
                            "height=256"], PipelineConfig())
    assert got == {"plane_snap": 0.0, "segment_planes": False, "plane_hull_margin": None, "edge_band": 3,
                   "height": 256}
    assert type(got["plane_snap"]) is float and type(got["edge_band"]) is int


def test_images_on_the_command_line_in_rig_order(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir
    # strip the rig's image paths: the images must then come from the command line
    data = json.loads(rig.read_text())
    for cam in data["cameras"]:
        del cam["image"]
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(data))
    imgs = [rig.parent / f"{n}.png" for n in TRIANGLE]
    code, _, err = _run(capsys, "--rig", bare, "--out", tmp_path / "o", *imgs, "--quiet")
    assert code == 0, err
    code, _, err = _run(capsys, "--rig", bare, "--out", tmp_path / "o2")
    _one_line_error(code, err, "has no image")
    assert not (tmp_path / "o2").exists() or not any((tmp_path / "o2").iterdir())


def test_height_option_sets_the_output_grid(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--height", "32", "--quiet")
    assert code == 0, err
    assert np.load(tmp_path / "o" / "depth.npy").shape == (32, 64)


def _bad_image_case(tmp_path, rig, kind):
    imgs = [rig.parent / f"{n}.png" for n in TRIANGLE]
    if kind == "count":
        return imgs[:2], "expected 3 images"
    if kind == "missing":
        return imgs[:2] + [tmp_path / "nope.png"], "nope.png"
    if kind == "corrupt":
        bad = tmp_path / "corrupt.png"
        bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
        return imgs[:2] + [bad], "corrupt.png"
    if kind == "size":
        small = tmp_path / "small.png"
        write_image(small, np.zeros((32, 64, 3), np.uint8))
        return imgs[:2] + [small], "small.png"
    if kind == "aspect":
        sq = tmp_path / "square.png"
        write_image(sq, np.zeros((64, 64, 3), np.uint8))
        return [sq] + imgs[1:], "2:1"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["count", "missing", "corrupt", "size", "aspect"])
def test_bad_images(tmp_path, capsys, rig_dir, kind):
    rig, _ = rig_dir
    imgs, word = _bad_image_case(tmp_path, rig, kind)
    out = tmp_path / "out"
    code, _, err = _run(capsys, "--rig", rig, "--out", out, *imgs)
    _one_line_error(code, err, word)
    assert not out.exists() or not any(out.iterdir())  # nothing half-written


RIG_ERRORS = {
    "missing": (None, "rig file not found"),
    "json": ("{not json", "not valid JSON"),
    "one camera": ({"cameras": [{"name": "a", "model": "erp", "position": [0, 0, 0], "rotation": np.eye(3).tolist()}]},
                   "at least 2 cameras"),
    "duplicate": ({"cameras": [{"name": "a", "model": "erp", "position": [0, 0, 0], "rotation": np.eye(3).tolist()},
                               {"name": "a", "model": "erp", "position": [1, 0, 0], "rotation": np.eye(3).tolist()}]},
                  "duplicate"),
    "rotation": ({"cameras": [{"name": "a", "model": "erp", "position": [0, 0, 0], "rotation": (2 * np.eye(3)).tolist()},
                              {"name": "b", "model": "erp", "position": [1, 0, 0], "rotation": np.eye(3).tolist()}]},
                 "not a rotation"),
    "model": ({"cameras": [{"name": "a", "model": "magic", "position": [0, 0, 0], "rotation": np.eye(3).tolist()},
                           {"name": "b", "model": "erp", "position": [1, 0, 0], "rotation": np.eye(3).tolist()}]},
              "unknown camera model"),
    "same place": ({"cameras": [{"name": "a", "model": "erp", "position": [0, 0, 0], "rotation": np.eye(3).tolist()},
                                {"name": "b", "model": "erp", "position": [0, 0, 0], "rotation": np.eye(3).tolist()}]},
                   "no baseline"),
    "reference": ({"reference": "zz", "cameras": [
        {"name": "a", "model": "erp", "position": [0, 0, 0], "rotation": np.eye(3).tolist()},
        {"name": "b", "model": "erp", "position": [1, 0, 0], "rotation": np.eye(3).tolist()}]}, "reference camera"),
}


@pytest.mark.parametrize("case", sorted(RIG_ERRORS))
def test_rig_errors(tmp_path, capsys, rig_dir, case):
    content, word = RIG_ERRORS[case]
    path = tmp_path / "rig.json"
    if content is not None:
        path.write_text(content if isinstance(content, str) else json.dumps(content))
    imgs = [rig_dir[0].parent / f"{n}.png" for n in ("a", "b")]
    code, _, err = _run(capsys, "--rig", path, "--out", tmp_path / "out", *imgs)
    _one_line_error(code, err, word, "rig.json")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_unwritable_output_folder(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    code, _, err = _run(capsys, "--rig", rig, "--out", blocker)
    _one_line_error(code, err, "a-file")
    code, _, err = _run(capsys, "--rig", rig, "--out", blocker / "sub")
    _one_line_error(code, err, "a-file")
    assert blocker.read_text() == "x"


def test_backend_errors(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--matcher", "net",
                        "--weights", tmp_path / "none.safetensors")
    _one_line_error(code, err, "none.safetensors")
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--weights", tmp_path / "w.safetensors")
    _one_line_error(code, err, "--weights")
    # a missing fusion net given with SGBM (which takes the classical fusion) was ignored: exit 0 (issue 23)
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--fusion-weights", tmp_path / "f.safetensors")
    _one_line_error(code, err, "f.safetensors", "not found")
    import torch

    if not torch.cuda.is_available():
        code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--device", "cuda")
        _one_line_error(code, err, "CUDA")
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--height", "2")
    _one_line_error(code, err, "--height")
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--photo-max", "-1")
    _one_line_error(code, err, "--photo-max")
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--fusion-tolerance", "0")
    _one_line_error(code, err, "--fusion-tolerance")
    assert not (tmp_path / "o" / "depth.npy").exists()


def test_fusion_auto_takes_the_shipped_fusion_net_that_fits(tmp_path, capsys, rig_dir):
    from mcpdepth.weights import FUSION_GRID, shipped_fusion_weights

    assert shipped_fusion_weights(3, 3) is not None, "no shipped fusion network for 3-camera rigs (packaging)"
    rig, _ = rig_dir
    assert FUSION_GRID[0] == 64  # the rig's 64 x 128 ERP images are the shipped nets' grid
    # --no-complete: the two fusions' own coverage (the completion's depends on the estimates)
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "auto", "--matcher", "net", "--no-complete")
    assert code == 0, err
    assert "net (fp32) + net fusion" in out or "net (bf16) + net fusion" in out
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "classical", "--matcher", "net", "--fusion",
                          "classical", "--no-complete")
    assert code == 0 and " + classical fusion" in out and "net (" in out, err
    a, b = np.load(tmp_path / "auto" / "depth.npy"), np.load(tmp_path / "classical" / "depth.npy")
    assert ((a > 0) == (b > 0)).all() and (a != b).mean() > 0.5  # same coverage, another estimate
    # SGBM, or another output grid than the one the nets were trained in: classical
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "sgbm")
    assert code == 0 and "sgbm + classical fusion" in out, err
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "h32", "--matcher", "net", "--height", "32")
    assert code == 0 and " + classical fusion" in out and "net (" in out, err


def test_fusion_net_without_a_fitting_network_is_one_line(tmp_path, capsys):
    folder = tmp_path / "pair"
    folder.mkdir()
    rig, _ = write_rig(folder, {"a": (0.0, 0.0, 0.0), "b": (0.3, 0.0, 0.0)}, height=32)
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--fusion", "net")
    _one_line_error(code, err, "2 cameras", "--fusion classical")
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_flip_average_needs_the_network_matcher(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--flip-average")
    _one_line_error(code, err, "--flip-average")
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "f", "--matcher", "net", "--flip-average",
                          "--fusion", "classical", "--quiet", "--no-complete")
    assert code == 0, err
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "p", "--matcher", "net", "--fusion", "classical",
                          "--quiet", "--no-complete")
    assert code == 0, err
    f, p = np.load(tmp_path / "f" / "depth.npy"), np.load(tmp_path / "p" / "depth.npy")
    assert ((f > 0) == (p > 0)).all() and 0 < np.abs(f - p)[p > 0].mean() < 0.2 * p[p > 0].mean()


def test_bf16_on_a_cpu_without_it_is_one_line_and_auto_says_what_it_took(tmp_path, capsys, rig_dir, monkeypatch):
    import mcpdepth.cpu as cpu

    rig, _ = rig_dir
    monkeypatch.setattr(cpu, "bf16_convolution_native", lambda: False)  # an AVX2-only CPU
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--matcher", "net", "--precision", "bf16")
    _one_line_error(code, err, "--precision bf16", "no native bf16 convolution", "auto")
    assert not (tmp_path / "o").exists()
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "auto", "--matcher", "net")
    assert code == 0 and "net (fp32)" in out, err
    monkeypatch.setattr(cpu, "bf16_convolution_native", lambda: True)  # AMX: auto takes bf16 (run here on
    monkeypatch.setattr("mcpdepth.stereo.ring.bf16_convolution_native", lambda: False)  # reference kernels)
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "amx", "--matcher", "net")
    assert code == 0 and "net (bf16)" in out, err


def test_weights_errors_name_the_file_given(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir
    (tmp_path / "evil.pth").write_bytes(b"\x80\x04pickle")
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--matcher", "net", "--weights",
                        tmp_path / "evil.pth")
    _one_line_error(code, err, "evil.pth", "legacy pickle checkpoint")
    assert "evil.safetensors" not in err
    (tmp_path / "junk.safetensors").write_bytes(bytes(range(256)) * 4)
    code, _, err = _run(capsys, "--rig", rig, "--out", tmp_path / "o", "--matcher", "net", "--weights",
                        tmp_path / "junk.safetensors")
    _one_line_error(code, err, "junk.safetensors", "not a safetensors file")
    assert "junk.json" not in err and not (tmp_path / "o" / "depth.npy").exists()


def test_the_network_matches_at_its_trained_pair_height_unless_told(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir  # 64 x 128 ERP cameras: 128-row pairs, the shipped net's own size
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "own", "--matcher", "net", "--fusion", "classical")
    assert code == 0 and "scaled" not in out and "searching" not in out and "warning" not in err, err
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "big", "--matcher", "net", "--fusion",
                          "classical", "--height", "128")
    assert code == 0 and "at its trained 128-row pairs, disparity scaled x2 to 256-row pairs" in out, err
    assert "searching" not in out and "warning" not in err
    code, out, err = _run(capsys, "--rig", rig, "--out", tmp_path / "told", "--matcher", "net", "--fusion",
                          "classical", "--pair-height", "256")
    assert code == 0 and "scaled" not in out, err
    warnings = [line for line in err.splitlines() if line.startswith("warning")]
    assert len(warnings) == 1 and "trained on 128-row pairs" in warnings[0] and "256" in warnings[0]
    assert "searching 96 px" in warnings[0] and "searching 96 px (trained on 128 rows)" in out  # the range grown


def test_self_calibration_writes_the_rig_it_used_and_no_refine_trusts_the_file(tmp_path, capsys):
    from mcpdepth.rig import load_rig
    from mcpdepth.synth.capture import CaptureEffects, calibration_error

    folder = tmp_path / "rig"
    path, _ = write_rig(folder, TRIANGLE, height=128)
    true = load_rig(path)
    calibration_error(true, seed=7, effects=CaptureEffects.only("calibration")).write(folder / "off.json")
    code, out, err = _run(capsys, "--rig", folder / "off.json", "--out", tmp_path / "o")
    assert code == 0, err
    line = [s for s in out.splitlines() if s.startswith("self-calibration")]
    assert len(line) == 1 and "°" in line[0], out
    refined = load_rig(tmp_path / "o" / "rig_refined.json")
    assert refined.names == true.names and refined.reference == true.reference
    # image paths are rewritten relative to the output folder, so the refined file is usable as it is
    assert all(refined.image_path(c).resolve() == true.image_path(true.camera(c.name)).resolve()
               for c in refined.cameras)
    code, out, err = _run(capsys, "--rig", folder / "off.json", "--out", tmp_path / "n", "--no-refine")
    assert code == 0 and "self-calibration" not in out and not (tmp_path / "n" / "rig_refined.json").exists()


def test_rig_check_prints_row_errors_and_draws_each_pair(tmp_path, capsys, rig_dir):
    rig, _ = rig_dir
    code = main(["rig", "check", str(rig), "--out", str(tmp_path / "check"), "--pair-height", "128"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert out.count("row error median") == 3 and "self-calibration" in out
    assert sorted(p.name for p in (tmp_path / "check").iterdir()) == ["a-b.png", "a-c.png", "b-c.png"]
    code = main(["rig", "check", str(rig), "--pair-height", "7"])
    assert code == 2 and "--pair-height" in capsys.readouterr().err
