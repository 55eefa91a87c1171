"""``mcpdepth evaluate``: analytic metric values, both SqRel forms, input formats and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.io.images import write_image


def _gt():
    return np.linspace(1.0, 10.0, 200, dtype=np.float32).reshape(10, 20)


def test_known_errors_json(tmp_path, capsys):
    gt = _gt()
    np.save(tmp_path / "gt.npy", gt)
    (tmp_path / "pred").mkdir()
    np.save(tmp_path / "pred" / "depth.npy", 1.1 * gt)  # every pixel 10 % too far
    assert main(["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt.npy"), "--json"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["absrel"] == pytest.approx(0.1, rel=1e-5)
    assert m["sqrel_paper"] == pytest.approx(0.01, rel=1e-4)  # mean((0.1 t)^2 / t^2)
    assert m["sqrel"] == pytest.approx(0.01 * gt.mean(), rel=1e-4)  # mean((0.1 t)^2 / t)
    assert m["delta1"] == 100 and m["coverage"] == 1
    assert m["mae"] == pytest.approx(0.1 * gt.mean(), rel=1e-4)


def test_table_names_both_sqrel_forms_and_max_depth(tmp_path, capsys):
    gt = _gt()
    pred = gt.copy()
    pred[gt > 5] *= 2  # wrong only beyond 5 m
    pred[0, 0] = 0  # one unknown pixel lowers coverage
    np.save(tmp_path / "gt.npy", gt)
    np.save(tmp_path / "p.npy", pred)
    assert main(["evaluate", "--pred", str(tmp_path / "p.npy"), "--gt", str(tmp_path / "gt.npy"), "--max-depth", "5"]) == 0
    out = capsys.readouterr().out
    assert "SqRel" in out and "SqRel(paper)" in out and "AbsRel" in out
    assert main(["evaluate", "--pred", str(tmp_path / "p.npy"), "--gt", str(tmp_path / "gt.npy"), "--max-depth", "5",
                 "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["absrel"] == 0 and m["n"] == int((gt <= 5).sum()) - 1


def test_png_millimeters_and_npz(tmp_path, capsys):
    gt = _gt()
    write_image(tmp_path / "gt.png", np.rint(gt * 1000).astype(np.uint16))
    np.savez(tmp_path / "p.npz", gt)
    assert main(["evaluate", "--pred", str(tmp_path / "p.npz"), "--gt", str(tmp_path / "gt.png"), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["absrel"] < 1e-4


#: what each error's line must say: the file it names and the problem
EXPECTED = {"shape": ("p.npy", "prediction is 20x5 but the ground truth 20x10"), "missing": ("nothing", "not found"),
            "not-array": ("p.npy", "not a readable numpy file"), "max-depth": ("--max-depth", "must be positive"),
            "8-bit png": ("gt8.png", "must be 16-bit"), "no pixels": ("gt.npy", "no pixel to evaluate")}


@pytest.mark.parametrize("case", list(EXPECTED))
def test_errors_are_one_line(tmp_path, capsys, case):
    gt = _gt()
    np.save(tmp_path / "gt.npy", gt)
    pred = tmp_path / "p.npy"
    np.save(pred, gt)
    extra = []
    gt_path = tmp_path / "gt.npy"
    if case == "shape":
        np.save(pred, gt[:5])
    elif case == "missing":
        pred = tmp_path / "nothing"
    elif case == "not-array":
        pred.write_bytes(b"hello")
    elif case == "max-depth":
        extra = ["--max-depth", "-1"]
    elif case == "8-bit png":
        gt_path = tmp_path / "gt8.png"
        write_image(gt_path, np.zeros((10, 20), np.uint8))
    elif case == "no pixels":
        np.save(tmp_path / "gt.npy", np.zeros_like(gt))
    code = main(["evaluate", "--pred", str(pred), "--gt", str(gt_path), *extra])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("mcpdepth evaluate: error: ")
    where, problem = EXPECTED[case]
    assert where in err and problem in err, err
