"""``mcpdepth demo``: a tiny run writes the figure, the outputs and the tables; --scenes ends with one JSON line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.io.images import read_image


def test_demo_writes_figure_outputs_and_tables(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--height", "32", "--out", str(out), "--matcher", "sgbm"]) == 0
    text = capsys.readouterr().out
    for word in ("AbsRel", "SqRel(paper)", "SqRel", "d1%", ">3px%", "D1%", "cam1-cam2", "cam3-cam4", str(out.resolve())):
        assert word in text, word
    names = {p.name for p in out.iterdir()}
    assert {"summary.png", "depth.npy", "depth.png", "confidence.npy", "points.ply", "metrics.json"} <= names
    fig = read_image(out / "summary.png")
    assert fig.shape[0] > 300 and fig.shape[1] > 600 and fig.std() > 10  # a real picture, not a blank page
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["pairs"]) == {"cam1-cam2", "cam1-cam3", "cam1-cam4", "cam2-cam3", "cam2-cam4", "cam3-cam4"}
    # a regression band, not a target: SGBM on the 32 x 64 outdoor demo scene measures AbsRel 0.162 at 82 %
    # coverage (at the demo's 512 x 1024, 0.0107 at 99.8 %); the band fails a change that makes this tiny case
    # 25 % worse. Its 64-row pairs reach only ~10 m: fills where they matched beyond are dropped (0.201 at 92 %
    # before the far evidence, 0.180 at 89 % while fills farther than the reach were kept, docs/results.md al).
    assert m["depth"]["coverage"] > 0.78 and m["depth"]["absrel"] < 1.25 * 0.162
    assert np.load(out / "depth.npy").shape == (32, 64)


def test_demo_scenes_prints_a_table_and_one_json_line(tmp_path, capsys):
    assert main(["demo", "--height", "32", "--out", str(tmp_path), "--scenes", "2", "--rig", "triangle",
                 "--kind", "indoor"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    # regression band: measured 0.184 (two 32 x 64 indoor triangle scenes, SGBM)
    assert summary["scenes"] == 2 and summary["rig"] == "triangle" and 0 < summary["absrel"] < 1.25 * 0.184
    assert any(line.startswith("mean") for line in lines)


def test_demo_bad_output_folder(tmp_path, capsys):
    blocker = tmp_path / "f"
    blocker.write_text("x")
    assert main(["demo", "--out", str(blocker), "--height", "32"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(blocker) in err and "Traceback" not in err


#: bad input, and what its one line must say (the option or file, and the problem)
BAD_INPUT = {
    "height": (["--height", "8"], ["--height", "at least 16"]),
    "scenes": (["--scenes", "-1"], ["--scenes", ">= 0"]),
    "baseline": (["--baseline", "0"], ["--baseline", "positive"]),
    "cuda": (["--device", "cuda"], ["--device cuda", "no CUDA device"]),
    "flip-average": (["--flip-average", "--matcher", "sgbm"], ["--flip-average", "--matcher net"]),
    "weights missing": (["--weights", "{tmp}/none.safetensors"], ["none.safetensors", "not found"]),
    "weights junk": (["--weights", "{tmp}/junk.safetensors"], ["junk.safetensors", "not a safetensors file"]),
    "weights pickle": (["--weights", "{tmp}/evil.pth"], ["evil.pth", "legacy pickle checkpoint"]),
    "weights for sgbm": (["--matcher", "sgbm", "--weights", "{tmp}/junk.safetensors"], ["junk.safetensors", "SGBM"]),
    "fusion weights missing": (["--fusion-weights", "{tmp}/nf.safetensors"], ["nf.safetensors", "not found"]),
    "no fusion net fits": (["--fusion", "net", "--rig", "vertical"], ["2 cameras", "--fusion classical"]),
    "bf16 without it": (["--matcher", "net", "--precision", "bf16"], ["--precision bf16", "no native bf16"]),
}


@pytest.mark.parametrize("case", list(BAD_INPUT))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, monkeypatch, case):
    """Controls (the code before this test): ``--device cuda`` without CUDA ran on into a traceback (the CUDA
    check was skipped for ``--matcher auto``); a missing ``--fusion-weights`` with SGBM was ignored (exit 0,
    the outputs written); bad ``--weights`` left an empty output folder behind (it was made first)."""
    import torch

    import mcpdepth.cpu as cpu

    if case == "cuda" and torch.cuda.is_available():
        pytest.skip("this machine has CUDA: --device cuda is not bad input here (tests/test_cuda.py runs it)")
    monkeypatch.setattr(cpu, "bf16_convolution_native", lambda: False)  # an AVX2-only CPU, whatever this one is
    (tmp_path / "junk.safetensors").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "evil.pth").write_bytes(b"\x80\x04pickle")
    args, words = BAD_INPUT[case]
    out = tmp_path / "out"
    code = main(["demo", "--height", "32", "--out", str(out), *(a.format(tmp=tmp_path) for a in args)])
    captured = capsys.readouterr()
    assert code == 2, captured
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mcpdepth demo: error: "), captured.err
    assert "Traceback" not in captured.err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out.exists()  # nothing written, not even the folder
