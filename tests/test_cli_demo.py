"""``mcpdepth demo``: a tiny run writes the figure, the outputs and the tables; --scenes ends with one JSON line."""

from __future__ import annotations

import json

import numpy as np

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
    # a regression band, not a target: SGBM on the 32 x 64 outdoor demo scene measures AbsRel 0.201 (at the
    # demo's 512 x 1024, 0.013); the band fails a change that makes this tiny case 25 % worse
    assert m["depth"]["coverage"] > 0.9 and m["depth"]["absrel"] < 1.25 * 0.201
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
