"""``mcpdepth weights import`` and ``predict`` with the imported reference networks (issue 22)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mcpdepth.cli import main
from mcpdepth.fusion import ModeFusionNet

from test_fusion_mode import _lively
from test_pipeline import TRIANGLE, write_rig
from test_stereo_weights import _psmnet_3d_layout, _psmnet_feature_layout, _reference_attention_layout


#: a triangle whose first baseline (a-b) is 40° off the cameras' x axis, so the first pair's Cassini grid is
#: turned against the reference camera's frame (with TRIANGLE's a-b along x the two frames coincide)
TILTED = {"a": (0.0, 0.0, 0.0), "b": (0.3 * np.cos(np.radians(40)), 0.0, 0.3 * np.sin(np.radians(40))),
          "c": (0.0, -0.3, 0.0)}


def _cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([*map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def _fusion_tar(path, n_pairs: int, n_cameras: int, seed: int = 5):
    net = _lively(ModeFusionNet(n_pairs, n_cameras, 1000.0, (4, 8, 16, 32)), seed)
    torch.save({"state_dict": {f"module.feature_extraction.{k}": v for k, v in net.state_dict().items()}}, path)
    return net


def test_import_stage1_carries_what_the_reference_implies(tmp_path, capsys):
    """The reference MCPDepth stage 1 (attention keys): linear offsets, zero padding, shift 3, 272 disparities."""
    layout = {**_psmnet_feature_layout(), **_reference_attention_layout(), **_psmnet_3d_layout()}
    gen = torch.Generator().manual_seed(0)
    state = {f"module.{k}": torch.randn(s, generator=gen) * 0.01 for k, s in layout.items()}
    torch.save({"state_dict": state}, tmp_path / "MCPDepth_disparity_Deep360.tar")
    code, out, err = _cli(capsys, "weights", "import", tmp_path / "MCPDepth_disparity_Deep360.tar", "--out",
                          tmp_path / "disp.safetensors")
    assert code == 0, err
    assert "stage 1" in out and "predict --weights" in out
    cfg = json.loads((tmp_path / "disp.json").read_text())
    assert (cfg["attention"], cfg["attention_wrap"], cfg["circular_padding"]) == (True, False, False)
    assert (cfg["input_shift"], cfg["max_disparity"], cfg["trained_pair_height"]) == (3, 272, 1024)
    assert "MCPDepth_disparity_Deep360.tar" in cfg["origin"]
    from mcpdepth.stereo import load_model

    model = load_model(tmp_path / "disp.safetensors")
    key = "feature_extraction.firstconv.0.0.weight"
    assert torch.equal(model.state_dict()[key], state[f"module.{key}"])


def test_predict_runs_the_reference_fusion_in_the_first_pairs_cassini_grid(tmp_path, capsys):
    folder = tmp_path / "rig"
    folder.mkdir()
    rig, _ = write_rig(folder, TILTED, height=64)
    net = _fusion_tar(tmp_path / "MCPDepth_fusion_tri.tar", 3, 3)
    code, out, err = _cli(capsys, "weights", "import", tmp_path / "MCPDepth_fusion_tri.tar", "--out",
                          tmp_path / "fusion.safetensors")
    assert code == 0 and "stage 2" in out and "--fusion-weights" in out, err

    seen = {}
    from mcpdepth.fusion import mode as mode_module

    original = mode_module.ModeFusionNet.forward

    def spy(self, depth, confidence, panoramas):
        result = original(self, depth, confidence, panoramas)
        seen.update(depth=depth.clone(), panoramas=panoramas.clone(), out=result.clone())
        return result

    mode_module.ModeFusionNet.forward = spy
    try:
        code, out, err = _cli(capsys, "predict", "--rig", rig, "--out", tmp_path / "o", "--fusion", "net",
                              "--fusion-weights", tmp_path / "fusion.safetensors", "--no-complete", "--no-refine",
                              "--pairs")
    finally:
        mode_module.ModeFusionNet.forward = original
    assert code == 0, err
    assert "reference ModeFusion" in out and "Cassini" in out
    # the network saw the first pair's Cassini grid: 2H x H for the 64 x 128 output, 3 pairs, 3 cameras
    assert tuple(seen["depth"].shape) == (1, 3, 128, 64) and tuple(seen["panoramas"].shape) == (1, 9, 128, 64)
    # the written range is the network's, where the classical agreement says a pair saw something
    depth = np.load(tmp_path / "o" / "depth.npy")
    known = depth > 0
    assert known.mean() > 0.5
    out_c = seen["out"][0].numpy()
    assert np.isin(depth[known], out_c).mean() > 0.99  # nearest samples of the Cassini output
    # the grid is where it should be: the first pair's range in the Cassini grid, brought back to the ERP,
    # is the pipeline's own ERP splat of that pair (a wrong rotation or frame would move it)
    from mcpdepth.fusion.splat import pair_grid_rotation
    from mcpdepth.geometry import ERP, Cassini, build_map, remap
    from mcpdepth.rig import load_rig

    r = load_rig(rig)
    first = r.pairs()[0]
    erp = np.load(tmp_path / "o" / "pairs.npz")[first.name]

    def disagreement(rotation) -> float:
        back = remap(seen["depth"][0, 0], build_map(Cassini(128, 64), ERP(64, 128), rotation=rotation),
                     mode="nearest").numpy()
        both = (back > 0) & (erp > 0)
        assert both.mean() > 0.3
        return float(np.median(np.abs(back[both] - erp[both]) / erp[both]))

    rotation = pair_grid_rotation(first, r.reference_camera)
    assert not np.allclose(rotation, np.eye(3), atol=0.1)
    right = disagreement(rotation)
    assert right < 0.01  # measured 0.003
    # control: the grid taken in the reference camera's frame (measured 0.024; the room's range is smooth)
    assert disagreement(np.eye(3)) > 3 * right
    assert net.config.n_pairs == 3


def test_reference_fusion_needs_the_reference_as_the_first_pairs_left_camera(tmp_path, capsys):
    folder = tmp_path / "rig"
    folder.mkdir()
    rig, _ = write_rig(folder, TRIANGLE, height=64)
    data = json.loads(rig.read_text())
    data["reference"] = data["cameras"][1]["name"]
    rig.write_text(json.dumps(data))
    _fusion_tar(tmp_path / "f.tar", 3, 3)
    assert _cli(capsys, "weights", "import", tmp_path / "f.tar", "--out", tmp_path / "f.safetensors")[0] == 0
    code, _, err = _cli(capsys, "predict", "--rig", rig, "--out", tmp_path / "o", "--fusion", "net",
                        "--fusion-weights", tmp_path / "f.safetensors", "--no-complete", "--no-refine")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Cassini grid" in err and "Traceback" not in err


@pytest.mark.parametrize("case", ["missing", "junk", "not-a-checkpoint", "suffix", "max-disparity"])
def test_weights_import_bad_input_is_one_line(tmp_path, capsys, case):
    src = tmp_path / "ref.tar"
    extra = []
    if case == "junk":
        src.write_bytes(b"not a zip or a pickle")
    elif case == "not-a-checkpoint":
        torch.save({"state_dict": {"head.weight": torch.zeros(2)}}, src)
    elif case in ("suffix", "max-disparity"):
        _fusion_tar(src, 2, 2)
        extra = ["--max-disparity", "100"] if case == "max-disparity" else []
    out = tmp_path / ("w.pt" if case == "suffix" else "w.safetensors")
    code, stdout, err = _cli(capsys, "weights", "import", src, "--out", out, *extra)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mcpdepth weights: error: ") and "Traceback" not in err
    assert not out.exists() and not out.with_suffix(".json").exists() and stdout == ""
