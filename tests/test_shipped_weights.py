"""The shipped stereo (and fusion) weights load and beat random weights on a freshly rendered pair."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mcpdepth.matching.factory import shipped_weights as factory_shipped
from mcpdepth.pairs import pair_projection
from mcpdepth.stereo import load_model
from mcpdepth.stereo.model import MCPStereo
from mcpdepth.datasets.base import erp_pair_to_projection
from mcpdepth.synth import builtin_rig, make_scene, render_rig
from mcpdepth.weights import STEREO_PAIR_SIZE, shipped_weights

#: regression bands, not targets: the shipped net's end-point error (px) on the two test pairs measured
#: 2.19 indoor and 0.43 outdoor (these weights); a change that makes either 25 % worse fails. Random weights
#: of the same config measure 12-25 px (more than twice the larger band)
MEASURED_MAE = {"indoor": 2.19, "outdoor": 0.43}
MAX_TRAINED_MAE = {kind: 1.25 * mae for kind, mae in MEASURED_MAE.items()}


def _erp_pair(seed: int, kind: str):
    """Pair 12 of the square rig in an unseen scene, as the pipeline makes it: ERP views rectified to the cylinder."""
    rig = builtin_rig("square")
    views = render_rig(make_scene(seed, kind, rig), rig, STEREO_PAIR_SIZE[0] // 2)
    pair = rig.pairs()[0]
    left, right, disp = erp_pair_to_projection(views[pair.left.name][0], views[pair.right.name][0],
                                               views[pair.left.name][1], pair, pair_projection(STEREO_PAIR_SIZE[0]))
    return left, right, disp, disp > 0


@pytest.fixture(scope="module", params=[(424242, "indoor"), (424243, "outdoor")], ids=["indoor", "outdoor"])
def rendered_pair(request):
    return _erp_pair(*request.param)


@pytest.fixture(scope="module", params=["indoor", "outdoor"])
def kind_and_pair(request):
    return request.param, _erp_pair(424242 if request.param == "indoor" else 424243, request.param)


def _mae(model: torch.nn.Module, pair) -> float:
    left, right, disp, valid = pair
    t = lambda im: torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1)[None].float() / 255.0  # noqa: E731
    model.eval()
    with torch.no_grad():
        pred, conf = model(t(left), t(right))
    pred = pred[0].numpy()
    assert pred.shape == disp.shape and conf.shape[1:] == disp.shape
    assert torch.all((conf >= 0) & (conf <= 1))
    # columns whose match lies inside the right image, and disparities the net can represent
    cols = np.arange(disp.shape[1])[None, :]
    ok = valid & (disp > 0) & (disp < model.config.max_disparity) & (cols - disp >= 0)
    return float(np.abs(pred - disp)[ok].mean())


def test_shipped_paths_exist_and_agree_with_factory():
    path = shipped_weights("stereo")
    assert path is not None and path.is_file() and path.with_suffix(".json").is_file()
    assert factory_shipped("stereo") == path
    with pytest.raises(ValueError):
        shipped_weights("nope")


def test_shipped_stereo_beats_random(kind_and_pair):
    kind, pair = kind_and_pair
    torch.manual_seed(0)
    model = load_model(shipped_weights("stereo"))
    assert model.config.attention and model.config.attention_wrap and model.config.circular_padding
    trained = _mae(model, pair)
    random = _mae(MCPStereo(model.config), pair)
    assert trained < MAX_TRAINED_MAE[kind], trained
    assert random > 2 * max(MAX_TRAINED_MAE.values()), random


def test_shipped_stereo_commutes_with_ring_rolls(rendered_pair):
    """Circular attention + padding: rolling both views along the ring rolls the disparity (up to float error)."""
    left, right, _, _ = rendered_pair
    model = load_model(shipped_weights("stereo")).eval()
    t = lambda im: torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1)[None].float() / 255.0  # noqa: E731
    shift = 3 * model.size_multiple
    with torch.no_grad():
        base, _ = model(t(left), t(right))
        rolled, _ = model(t(np.roll(left, shift, 0)), t(np.roll(right, shift, 0)))
    assert torch.allclose(torch.roll(base, shift, 1), rolled, atol=1e-3)


@pytest.mark.parametrize("rig_name", ["square", "triangle"])
def test_shipped_fusion_beats_the_classical_fusion(rig_name):
    """On unseen 64 x 128 scenes (one indoor, one outdoor) the shipped fusion net lowers the classical fusion's AbsRel by > 5 %.

    The fusion stage alone: the completion after it (``complete``) is off in both, since it re-derives the
    inferred pixels from the measured ones whichever fusion made them (with it on: 0.98x on the triangle).
    """
    from mcpdepth.fusion import load_fusion_net
    from mcpdepth.matching.factory import create_matcher
    from mcpdepth.metrics import depth_metrics
    from mcpdepth.pipeline import PipelineConfig, predict
    from mcpdepth.weights import FUSION_GRID, shipped_fusion_weights

    rig = builtin_rig(rig_name)
    path = shipped_fusion_weights(len(rig.cameras), len(rig.pairs()))
    # packaging is the point: a missing shipped net fails (issue 23, item 6)
    assert path is not None, f"no fusion weights shipped for the {rig_name} rig"
    net = load_fusion_net(path).eval()
    assert net.config.head == "select" and (net.config.n_cameras, net.config.n_pairs) == (len(rig.cameras),
                                                                                           len(rig.pairs()))
    matcher = create_matcher("net")
    config = PipelineConfig(max_disparity=48 / FUSION_GRID[1], complete=False)
    absrel = {"classical": [], "net": []}
    for seed, kind in ((424242, "indoor"), (424243, "outdoor")):
        views = render_rig(make_scene(seed, kind, rig), rig, FUSION_GRID[0])
        images = {name: v[0] for name, v in views.items()}
        gt = views[rig.reference_camera.name][1]
        for fusion in absrel:
            pred = predict(rig, images, matcher, PipelineConfig(**{**config.__dict__, "fusion": fusion}),
                           fusion_model=net)
            assert pred.depth.shape == FUSION_GRID and np.isfinite(pred.depth).all()
            absrel[fusion].append(depth_metrics(pred.depth, gt, max_depth=100.0)["absrel"])
    # a regression band: measured 0.82x (square) and 0.71x (triangle); an untrained select head gives 1.00x
    assert np.mean(absrel["net"]) < 0.95 * np.mean(absrel["classical"]), absrel


@pytest.mark.slow
def test_default_network_size_does_not_lose_to_its_trained_size():
    """Pairs of 2x the trained height, six held-out clean scenes: the default (match at the trained height, the
    disparity scaled) is on average at least as good as the whole pipeline run at the trained size; matching
    the pairs as given with the range grown (``match_height="auto"``) is better still on these clean scenes
    (not on capture-mode ones: docs/results.md section f)."""
    from mcpdepth.matching.factory import create_matcher
    from mcpdepth.metrics import depth_metrics
    from mcpdepth.pipeline import predict

    trained = load_model(shipped_weights("stereo")).config.trained_pair_height
    assert trained == STEREO_PAIR_SIZE[0]
    default, at_trained = create_matcher("net", match_height="trained"), create_matcher("net")
    grown = create_matcher("net", match_height="auto")
    absrel = {"trained size": [], "default": [], "as given, range grown": []}
    for seed in (424250, 424251, 424252):
        for kind in ("indoor", "outdoor"):
            rig = builtin_rig("square", rotate=True, seed=seed)
            scene = make_scene(seed, kind, rig)
            for name, erp_height, matcher in (("trained size", trained // 2, at_trained),
                                              ("default", trained, default),
                                              ("as given, range grown", trained, grown)):
                views = render_rig(scene, rig, erp_height)
                pred = predict(rig, {n: v[0] for n, v in views.items()}, matcher)
                assert pred.depth.shape == (erp_height, 2 * erp_height)
                gt = views[rig.reference_camera.name][1]
                absrel[name].append(depth_metrics(pred.depth, gt, max_depth=20.0 if kind == "indoor" else 100.0)[
                    "absrel"])
    # measured (2026-12-20): as given with the range grown 0.069, default 0.111, trained size 0.119; with the
    # trained range only, the 256-row pairs as given were the worst (0.160); docs/results.md section (f)
    assert np.mean(absrel["default"]) <= np.mean(absrel["trained size"]), absrel
    assert np.mean(absrel["as given, range grown"]) <= np.mean(absrel["default"]), absrel
