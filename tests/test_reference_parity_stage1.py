"""Stage-1 parity (issue 22): this project's network on a reference-layout checkpoint gives the reference
MCPDepth network's disparity and confidence.

The fixture (``tests/fixtures/reference_parity/stage1.npz``) holds the reference's outputs for a fixed input
and state dict, made once by running the reference code outside the project
(``scripts/make_reference_parity_fixtures.py``, docs/reference-parity.md). Here the same state dict is
regenerated (``tests/reference_parity.py``), written as a ``.tar`` checkpoint with the reference's key names,
loaded with :func:`mcpdepth.stereo.load_reference_checkpoint` into ``create_model("mcp-deep360",
attention_wrap=False, circular_padding=False)``, and run on the same input: no reference code is needed.
"""

import numpy as np
import pytest

from reference_parity import STAGE1_FIXTURE, load_fixture, parity_figures, project_outputs

#: issue 22's bound for stage 1
MAX_MEAN_ABS_PX = 0.01


@pytest.fixture(scope="module")
def fixture():
    return load_fixture(STAGE1_FIXTURE)


@pytest.fixture(scope="module")
def outputs(fixture, tmp_path_factory):
    return project_outputs(fixture, tmp_path_factory.mktemp("parity"))


def test_fixture_is_informative(fixture):
    # a parity check on a flat or saturated output would prove little: the reference's disparity spreads over
    # the range, is not stuck at integers or at the ends, and its confidence is neither flat nor one-hot
    d, c, md = fixture["disparity"], fixture["confidence"].astype(np.float32), int(fixture["max_disp"])
    assert d.shape == c.shape == (int(fixture["height"]), int(fixture["width"]))
    assert d.std() > 3.0 and np.ptp(d) > md / 2
    assert np.abs(d - np.round(d)).mean() > 0.2
    assert ((d < 0.5) | (d > md - 1.5)).mean() < 0.01
    assert np.percentile(c, 10) < 0.05 and np.percentile(c, 99) > 0.5
    assert STAGE1_FIXTURE.stat().st_size < 500_000


def test_stage1_matches_reference(fixture, outputs):
    disp, conf, loaded = outputs
    # every part of the network came from the checkpoint
    assert {k.split(".")[0] for k in loaded} == {"feature_extraction", "attention", "volume"}
    assert disp.shape == fixture["disparity"].shape
    fig = parity_figures(fixture, disp, conf)
    assert fig["mean_abs_px"] <= MAX_MEAN_ABS_PX, fig
    assert fig["p99_abs_px"] <= 0.01 and fig["max_abs_px"] <= 0.05, fig  # measured: 2e-5 / 1e-4 / 3e-4 px
    # the confidence: the same three-hypothesis mass (stored in float16: 5e-4 at most from rounding)
    assert fig["conf_pixels"] > 0.99 * disp.size, fig
    assert fig["conf_max_abs"] <= 2e-3, fig


def test_stage1_control_detects_a_wrong_bn_statistic(fixture, tmp_path):
    # the comparison can fail: the attention's logits BN with its running variance doubled (a statistic that
    # only acts through the scales the eval path folds into q and k) moves the disparity by ~3.6 px on average
    # (one 3D BN's variance doubled: 1.5 px; one attention BN's running mean 10 % off: 1.5 px)
    disp, conf, _ = project_outputs(fixture, tmp_path, perturb={"attention.height_block.logits_bn.running_var": 2.0})
    fig = parity_figures(fixture, disp, conf)
    assert fig["mean_abs_px"] > 100 * MAX_MEAN_ABS_PX, fig
