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
    # the CLI prints exactly what the protocol computes with the arguments given (the protocol's own values
    # are checked on a stub with a known offset below); --limit reaches it: one item scores otherwise
    from mcpdepth.training.evaluate_dataset import evaluate_dataset

    assert res == evaluate_dataset("native", data, weights, split="train", limit=2, device="cpu")
    assert res != evaluate_dataset("native", data, weights, split="train", limit=1, device="cpu")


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


def test_the_protocol_scores_a_known_offset_exactly():
    """A stub network that returns the ground truth plus a known offset: +0.5 px on half the pixels, +2 on a
    quarter, +4 on a quarter, and ground truth of 10 px (one pixel beyond max_disp, left out). The metrics are
    then exact: MAE 1.75, RMSE sqrt(5.125), px1 50 %, px3 25 %, px5 0, D1 25 % (4 px is > 5 % of 10)."""
    import math

    import torch

    from mcpdepth.training.stereo import validate_stereo

    h, w = 8, 16
    gt = torch.full((h, w), 10.0)
    gt[0, 0] = 100.0  # beyond max_disp: not evaluated
    offset = torch.zeros(h, w)
    offset[:, : w // 2] = 0.5
    offset[:, w // 2: 3 * w // 4] = 2.0
    offset[:, 3 * w // 4:] = 4.0

    class Stub(torch.nn.Module):
        def forward(self, left, right):
            return (gt + offset)[None]

    items = [{"left": torch.zeros(3, h, w), "right": torch.zeros(3, h, w), "disp_cassini": gt} for _ in range(2)]
    m = validate_stereo(Stub(), items, torch.device("cpu"), "cassini", max_disp=50)
    kept = torch.ones(h, w, dtype=torch.bool)
    kept[0, 0] = False
    e = offset[kept]  # what the protocol must score: every pixel but the one beyond max_disp
    assert math.isclose(m["mae"], float(e.mean()), rel_tol=1e-6) and abs(m["mae"] - 1.75) < 0.01
    assert math.isclose(m["rmse"], math.sqrt(float((e * e).mean())), rel_tol=1e-6)
    assert math.isclose(m["px1"], 100 * float((e >= 1).double().mean()), rel_tol=1e-9)
    assert math.isclose(m["px3"], 100 * float((e >= 3).double().mean()), rel_tol=1e-9) and m["px5"] == 0
    assert math.isclose(m["d1"], m["px3"], rel_tol=1e-9)


def test_the_reference_protocol_crops_the_columns_of_mcpdepths_test():
    """Deep360 with cylindrical pairs: the reference scores Cassini columns 93:419 (of 512), the project's
    protocol every column the cylinder covers (92..419). An error only in columns 92 and 419 shows which."""
    import torch

    from mcpdepth.training.stereo import reference_columns, to_cassini, validate_stereo

    cols = reference_columns(512).nonzero()[:, 0]
    assert (int(cols.min()), int(cols.max())) == (93, 418)
    h, w = 1024, 512
    pred = torch.full((1, h, w), 10.0)

    class Stub(torch.nn.Module):
        def forward(self, left, right):
            return pred

    gt = to_cassini(pred, "cylindrical", w)[0].clone()
    gt[:, [92, 419]] += 2.0  # the prediction is off there only
    items = [{"left": torch.zeros(3, h, w), "right": torch.zeros(3, h, w), "disp_cassini": gt}]
    ref = validate_stereo(Stub(), items, torch.device("cpu"), "cylindrical", 272, columns="reference")
    own = validate_stereo(Stub(), items, torch.device("cpu"), "cylindrical", 272, columns="central")
    assert ref["mae"] < 1e-3 and own["mae"] > 0.005, (ref["mae"], own["mae"])


def test_an_unknown_protocol_is_one_line(tiny_tree, capsys):
    from mcpdepth.errors import InputError
    from mcpdepth.training.evaluate_dataset import evaluate_dataset

    data, weights = tiny_tree
    with pytest.raises(InputError, match="protocol"):
        evaluate_dataset("native", data, weights, split="train", protocol="paper")


#: bad input to the dataset protocol, and what its one line must say (the option or file, and the problem)
BAD_DATASET_INPUT = {
    "weights junk": (["--weights", "{tmp}/junk.safetensors"], ["junk.safetensors", "not a safetensors file"]),
    "weights pickle": (["--weights", "{tmp}/evil.pth"], ["evil.pth", "legacy pickle checkpoint"]),
    "fusion weights junk": (["--fusion-weights", "{tmp}/junk.safetensors"], ["junk.safetensors", "not a safetensors"]),
    "root empty": (["--root", "{tmp}/empty"], ["empty", "no <frame>/rig.json"]),
    "root a file": (["--root", "{tmp}/evil.pth"], ["evil.pth", "not a folder"]),
    "limit": (["--limit", "-1"], ["--limit", ">= 0"]),
    "device": (["--device", "tpu"], ["'tpu'", "not a device"]),
    "cuda": (["--device", "cuda"], ["cuda", "CUDA is not available"]),
    "3d60 without split": (["--data", "3d60", "--split", None], ["no default test split", "--split"]),
}


@pytest.mark.parametrize("case", list(BAD_DATASET_INPUT))
def test_bad_dataset_input_is_one_line_exit_2(tiny_tree, tmp_path, capsys, case):
    """Each case: exit 2, one line naming the option or file and the problem, no traceback, no table.

    Controls (the code before this test): ``--device tpu`` ended in torch's RuntimeError traceback, and
    ``--limit -1`` scored every item with exit 0."""
    import torch

    if case == "cuda" and torch.cuda.is_available():
        pytest.skip("this machine has CUDA: --device cuda is not bad input here (tests/test_cuda.py runs it)")
    data, weights = tiny_tree
    (tmp_path / "junk.safetensors").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "evil.pth").write_bytes(b"\x80\x04pickle")
    (tmp_path / "empty").mkdir()
    given = {"--data": "native", "--root": str(data), "--weights": str(weights), "--split": "train", "--limit": "1"}
    changes, words = BAD_DATASET_INPUT[case]
    for key, value in zip(changes[::2], changes[1::2]):
        given[key] = value if value is None else value.format(tmp=tmp_path)
    argv = [x for key, value in given.items() if value is not None for x in (key, value)]
    code = main(["evaluate", *argv, "--json"])
    captured = capsys.readouterr()
    assert code == 2, captured
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mcpdepth evaluate: error: "), captured.err
    assert "Traceback" not in captured.err and captured.out == ""
    for w in words:
        assert w in lines[0], (w, lines[0])
