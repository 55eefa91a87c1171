"""Smoke tests of benchmark scripts at tiny sizes: they run, print their table and end with one JSON line."""

import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _module(name: str):
    sys.path.insert(0, str(BENCH))
    try:
        return __import__(name)
    finally:
        sys.path.remove(str(BENCH))


def _main(name: str):
    return _module(name).main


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


def test_pipeline_judges_a_two_camera_capture_by_coverage_and_the_rest_by_accuracy_too():
    judge = _module("pipeline").judge
    accurate = {"absrel": 0.03, "delta1": 97.0, "coverage": 0.99}
    rough = {"absrel": 0.05, "delta1": 97.0, "coverage": 0.99}
    # capture mode: 3+ cameras need AbsRel, delta1 and 97 % of the observable pixels
    assert judge("indoor", 4, True, accurate, 0.975, 0.99) == (True, True)
    assert judge("indoor", 4, True, accurate, 0.965, 0.99) == (False, True)
    assert judge("indoor", 4, True, rough, 0.99, 0.99) == (False, False)
    # a 2-camera rig: 90 % of its pair-measurable pixels, its accuracy reported only
    assert judge("indoor", 2, True, rough, 0.63, 0.95) == (True, False)
    assert judge("indoor", 2, True, accurate, 0.63, 0.85) == (False, True)
    # the clean table judges a 2-camera rig's accuracy, not its coverage
    assert judge("indoor", 2, False, {**accurate, "coverage": 0.6}, 0.6, 0.9) == (True, True)
    assert judge("indoor", 2, False, rough, 0.6, 0.9) == (False, False)
    assert judge("outdoor", 3, False, {"absrel": 0.09, "delta1": 91.0, "coverage": 0.97}, 0.97, 0.97) == (False, True)


@pytest.mark.slow
def test_pipeline_reports_what_the_pairs_can_measure(capsys):
    """The 2-camera rig's pairs cannot measure along their baseline: its pair-measurable share is well under
    what the other camera sees; a triangle's pairs reach (nearly) everything observable."""
    assert _main("pipeline")(["--height", "64", "--scenes", "1", "--cases", "indoor-vertical", "indoor-triangle"]) == 0
    got = _last_json(capsys.readouterr().out)["cases"]
    vertical, triangle = got["indoor-vertical"], got["indoor-triangle"]
    assert 0.3 < vertical["pair_measurable"] < vertical["observable"] - 0.2
    assert triangle["observable"] - 0.05 < triangle["pair_measurable"] <= triangle["observable"]
    for case in (vertical, triangle):
        assert 0 < case["coverage_of_pair_measurable"] <= 1
        # what no pair can measure is left unknown rather than guessed, so the narrower set is covered at least as well
        assert case["coverage_of_pair_measurable"] >= case["coverage_of_observable"] - 1e-6


def test_pipeline_overrides_are_typed_like_the_config_and_none_turns_an_optional_field_off():
    from mcpdepth.pipeline import PipelineConfig

    parse = _module("pipeline").config_overrides
    got = parse(["plane_extent=1.5", "segment_planes=false", "plane_hull_margin=none", "edge_band=3"],
                PipelineConfig())
    assert got == {"plane_extent": 1.5, "segment_planes": False, "plane_hull_margin": None, "edge_band": 3}
    assert parse(["plane_hull_margin=0.1"], PipelineConfig()) == {"plane_hull_margin": 0.1}
    with pytest.raises(SystemExit):
        parse(["no_such_field=1"], PipelineConfig())


def test_fisheye_ring_scores_in_front_of_and_behind_the_reference(capsys):
    """A tiny clean fisheye ring: the pairs of the other three cameras measure behind the reference fisheye."""
    assert _main("fisheye_ring")(["--scenes", "1", "--kinds", "indoor", "--size", "240", "--height", "96"]) == 0
    got = _last_json(capsys.readouterr().out)
    row = got["scenes"][0]
    assert 0.15 < row["behind"]["share"] < 0.35  # the 140° cap behind a 220° lens
    assert row["front"]["coverage"] > 0.8 and row["behind"]["coverage"] > 0.3
    assert row["all"]["absrel"] < 0.1 and got["summary"]["indoor"]["all"]["absrel"] == row["all"]["absrel"]
