"""``--device cuda`` succeeds wherever CUDA exists (issue 23 item 8); elsewhere each test skips with its reason.

The refusal on a machine without CUDA (one line, exit 2) is tested in test_cli_predict.py::test_backend_errors.
Each run must put its work on the GPU (its peak allocated memory grows) and give the CPU run's answer.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mcpdepth.cli import main
from mcpdepth.metrics import depth_metrics

from test_cli_train import ARGS as TRAIN_ARGS, train_here
from test_datasets_deep360 import write_deep360
from test_pipeline import TRIANGLE, write_rig

#: where the tests run; the device a test machine without CUDA refuses
DEVICE = "cuda"

requires_cuda = pytest.mark.skipif(DEVICE == "cuda" and not torch.cuda.is_available(),
                                   reason="no CUDA device here (torch.cuda.is_available() is False): the "
                                          "--device cuda runs need one")


def _used_the_device() -> None:
    if DEVICE == "cuda":
        torch.cuda.synchronize()
        assert torch.cuda.max_memory_allocated() > 0, "nothing was allocated on the GPU"


def _reset_the_device() -> None:
    if DEVICE == "cuda":
        torch.cuda.reset_peak_memory_stats()


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory):
    return write_rig(tmp_path_factory.mktemp("rig"), TRIANGLE, height=64)


@requires_cuda
@pytest.mark.parametrize("matcher", ["net", "sgbm"])
def test_predict_on_the_device_gives_the_cpu_answer(tmp_path, capsys, rig_dir, matcher):
    """The network and the fusion net run on the GPU; SGBM runs on the CPU whatever the device and its
    results come back to it. Both are compared with the CPU run: the same pixels known, the same depth up to
    float noise (cuDNN's TF32 rounds products to 11 significant bits, 2^-11 = 5e-4 relative, so the median
    relative difference must stay under 1e-2) and the same accuracy against the rendered truth."""
    rig, renders = rig_dir
    depth = {}
    for name, device in (("ref", "cpu"), ("dev", DEVICE)):
        _reset_the_device()
        code = main(["predict", "--rig", str(rig), "--out", str(tmp_path / name), "--matcher", matcher,
                     "--device", device, "--no-complete", "--quiet"])
        _, err = capsys.readouterr()
        assert code == 0, err
        depth[name] = np.load(tmp_path / name / "depth.npy")
    if matcher == "net":
        _used_the_device()
    cpu, dev = depth["ref"], depth["dev"]
    both = (cpu > 0) & (dev > 0)
    assert both.mean() > 0.9 and ((cpu > 0) != (dev > 0)).mean() < 0.01
    assert np.median(np.abs(dev[both] / cpu[both] - 1)) < 1e-2
    truth = renders["a"][1]
    assert depth_metrics(dev, truth)["absrel"] <= 1.1 * depth_metrics(cpu, truth)["absrel"] + 1e-3


@requires_cuda
def test_train_on_the_device(tmp_path):
    """Two stereo steps with ``run.device=cuda`` finish and export weights that load and run."""
    from mcpdepth.stereo import load_model

    tree = write_deep360(tmp_path / "deep360", splits=(("training", 1),))
    _reset_the_device()
    assert train_here("stereo", f"data.root={tree}", f"run.out={tmp_path / 'run'}",
                      *[a for a in TRAIN_ARGS if not a.startswith("run.device=")], f"run.device={DEVICE}") == 0
    _used_the_device()
    model = load_model(tmp_path / "run" / "stereo.safetensors").eval()
    left = torch.rand(1, 3, 64, 32)
    with torch.no_grad():
        disp, _ = model(left, torch.roll(left, -2, dims=3))
    assert torch.isfinite(disp).all()


@requires_cuda
def test_demo_and_evaluate_on_the_device(tmp_path, capsys):
    """``demo --device cuda`` with the network and ``evaluate --data --device cuda`` with the shipped weights
    give the CPU runs' metrics, up to float noise (TF32: 5e-4 relative per product; 1e-2 allowed)."""
    from mcpdepth.weights import shipped_weights

    data = tmp_path / "native"
    assert main(["synth", "--rig", "square", "--scenes", "1", "--height", "32", "--layout", "native",
                 "--out", str(data), "--workers", "1"]) == 0
    demo, evaluated = {}, {}
    for name, device in (("ref", "cpu"), ("dev", DEVICE)):
        _reset_the_device()
        code = main(["demo", "--height", "32", "--out", str(tmp_path / name), "--matcher", "net", "--device", device])
        _, err = capsys.readouterr()
        assert code == 0, err
        demo[name] = json.loads((tmp_path / name / "metrics.json").read_text())["depth"]
        code = main(["evaluate", "--data", "native", "--root", str(data), "--split", "train", "--weights",
                     str(shipped_weights("stereo")), "--limit", "1", "--json", "--device", device])
        out, err = capsys.readouterr()
        assert code == 0, err
        evaluated[name] = json.loads(out.strip().splitlines()[-1])["disparity"]
    _used_the_device()
    assert demo["dev"]["absrel"] == pytest.approx(demo["ref"]["absrel"], rel=1e-2, abs=1e-4)
    assert demo["dev"]["coverage"] == pytest.approx(demo["ref"]["coverage"], abs=1e-2)
    assert evaluated["dev"]["mae"] == pytest.approx(evaluated["ref"]["mae"], rel=1e-2)
    assert evaluated["ref"]["mae"] > 0
