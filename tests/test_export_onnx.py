"""ONNX export of the stereo network: standard operators, checker, onnxruntime parity, CLI."""

import numpy as np
import onnx
import pytest
import torch

from mcpdepth.cli import main
from mcpdepth.errors import InputError
from mcpdepth.export.onnx import OnnxStereo, check_onnx, export_onnx
from conftest import calibrated_stereo
from mcpdepth.stereo import save_model


@pytest.fixture(scope="module")
def lite():
    """mcp-lite (max disparity 32 to keep it quick) with BN statistics set from a shifted random pair."""
    return calibrated_stereo(height=256, width=128, shift=6)


def test_export_parity_with_torch(lite, tmp_path):
    model, left, right = lite
    path = export_onnx(model, tmp_path / "lite.onnx", 256, 128)
    graph = onnx.load(str(path))
    assert all(n.domain in ("", "ai.onnx") for n in graph.graph.node)
    assert max(o.version for o in graph.opset_import if o.domain in ("", "ai.onnx")) >= 17
    assert not [n for n in graph.graph.node if n.op_type in ("Identity", "Constant")]
    check_onnx(path)
    with torch.no_grad():
        d_ref, c_ref = (t.numpy() for t in model(left, right))
    runner = OnnxStereo(path)
    disp, conf = runner(left.numpy(), right.numpy())   # batch 2 through a graph traced at batch 1
    assert disp.shape == conf.shape == (2, 256, 128) and disp.dtype == np.float32
    assert np.abs(disp - d_ref).max() <= 1e-3
    # confidence sums the hypotheses around round(d): where the two runtimes round a d that sits within
    # ~1e-4 of a half integer differently, the window moves by one; compare everywhere else
    same = np.round(disp) == np.round(d_ref)
    assert (~same).mean() < 1e-3
    assert np.abs(conf - c_ref)[same].max() <= 1e-4
    d1, c1 = runner(left[0].numpy(), right[0].numpy())  # a single (3, H, W) pair
    assert d1.shape == (256, 128)
    np.testing.assert_allclose(d1, disp[0], atol=1e-4)
    with pytest.raises(ValueError, match="expects"):
        runner(left[:, :, :128].numpy(), right[:, :, :128].numpy())


def test_export_rejects_sizes_and_opsets(lite, tmp_path):
    model = lite[0]
    with pytest.raises(ValueError, match="multiples of 16"):
        export_onnx(model, tmp_path / "x.onnx", 250, 128)
    with pytest.raises(ValueError, match="opset"):
        export_onnx(model, tmp_path / "x.onnx", 256, 128, opset=13)
    assert not list(tmp_path.iterdir())
    with pytest.raises(InputError, match="not found"):
        OnnxStereo(tmp_path / "missing.onnx")


def test_cli_export_onnx(lite, tmp_path, capsys):
    model = lite[0]
    save_model(model, tmp_path / "w.safetensors")
    out = tmp_path / "cli.onnx"
    rc = main(["export-onnx", "--config", "mcp-lite", "--weights", str(tmp_path / "w.safetensors"), "--out", str(out),
               "--height", "64", "--width", "32"])
    assert rc == 0 and out.is_file() and "64x32" in capsys.readouterr().out
    x = np.random.default_rng(0).random((1, 3, 64, 32), dtype=np.float32)
    with torch.no_grad():
        d_ref, _ = model(torch.from_numpy(x), torch.from_numpy(x))
    d, _ = OnnxStereo(out)(x, x)
    assert np.abs(d - d_ref.numpy()).max() <= 1e-3
    assert main(["export-onnx", "--config", "mcp-lite", "--out", str(out), "--height", "60"]) == 2
    assert "multiples of 16" in capsys.readouterr().err
    assert main(["export-onnx", "--config", "mcp-nope", "--out", str(out)]) == 2
    assert main(["export-onnx", "--config", "mcp-lite", "--weights", str(tmp_path / "no.tar"), "--out", str(out)]) == 2
    assert "no.tar" in capsys.readouterr().err
