"""``mcpdepth evaluate --data``: the dataset protocol wired to the CLI, on a tiny native tree."""

import json

import pytest

from mcpdepth.cli import main


@pytest.fixture(scope="module")
def tiny_tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaldata")
    assert main(["synth", "--rig", "square", "--scenes", "1", "--height", "32", "--layout", "native",
                 "--out", str(root / "data"), "--workers", "1"]) == 0
    from mcpdepth.stereo import create_model, save_model

    weights, _ = save_model(create_model("mcp-lite", max_disparity=32), root / "lite.safetensors")
    return root / "data", weights


def test_dataset_protocol_prints_disparity_metrics(tiny_tree, capsys):
    data, weights = tiny_tree
    rc = main(["evaluate", "--data", "native", "--root", str(data), "--split", "train",
               "--weights", str(weights), "--limit", "2", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    d = res["disparity"]
    assert {"mae", "rmse", "px1", "px3", "px5", "d1"} <= set(d)
    assert d["mae"] > 0 and 0 <= d["px1"] <= 100 and d["px3"] <= d["px1"]


@pytest.mark.parametrize("args, needle", [
    (["--data", "native"], "--root and --weights"),
    (["--data", "native", "--root", "/nonexistent/x", "--weights", "w.safetensors"], "not a folder"),
    ([], "--pred and --gt"),
])
def test_bad_arguments_are_one_line_exit_2(tiny_tree, args, needle, capsys, tmp_path):
    rc = main(["evaluate", *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and len(err.splitlines()) == 1


def test_missing_weights_file(tiny_tree, capsys, tmp_path):
    data, _ = tiny_tree
    rc = main(["evaluate", "--data", "native", "--root", str(data), "--weights", str(tmp_path / "none.safetensors")])
    assert rc == 2 and "weights file not found" in capsys.readouterr().err
