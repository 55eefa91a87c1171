"""Smoke tests of benchmark scripts at tiny sizes: they run, print their table and end with one JSON line."""

import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _main(name: str):
    sys.path.insert(0, str(BENCH))
    try:
        module = __import__(name)
    finally:
        sys.path.remove(str(BENCH))
    return module.main


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.slow
def test_stereo_scale_scores_a_network_at_two_sizes(capsys):
    from mcpdepth.matching.factory import shipped_weights

    assert _main("stereo_scale")(["--weights", str(shipped_weights("stereo")), "--rows", "128,256", "--scenes", "1",
                                  "--modes", "fixed,scaled"]) == 0
    got = _last_json(capsys.readouterr().out)
    fixed, scaled = got["results"]
    assert (fixed["mode"], scaled["mode"]) == ("fixed", "scaled")
    # at the trained size both modes are the same network; at 2x they search 48 and 96 px
    assert fixed["sizes"]["128"]["epe"] == scaled["sizes"]["128"]["epe"]
    assert fixed["sizes"]["256"]["epe"] != scaled["sizes"]["256"]["epe"]
    assert all(0 < s["epe"] < 5 and s["pixels"] > 0 for r in got["results"] for s in r["sizes"].values())


@pytest.mark.slow
def test_refine_benchmark_scores_the_refinement_alone(capsys):
    assert _main("refine")(["--cases", "indoor-triangle-0.3m", "--scenes", "1", "--height", "256",
                            "--pair-height", "512"]) == 0
    row = _last_json(capsys.readouterr().out)["rows"][0]
    assert row["case"] == "indoor-triangle-0.3m" and row["before_max"] > 0.05
    assert row["after_max"] < row["before_max"]
