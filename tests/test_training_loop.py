"""The shared training loop: losses, resume after a stop mid-epoch, logs, curves, exports; stage 2 smoke."""

import csv
import json

import numpy as np
import pytest
import torch

from mcpdepth.training.config import load_config
from mcpdepth.training.ddp import DistContext, epoch_batches
from mcpdepth.training.loop import fit
from mcpdepth.training.stereo import StereoTask, central_columns, stereo_loss_terms
from test_datasets_deep360 import cassini_range, write_deep360

#: a micro mcp-lite (the 2-core test machine is shared): 1 block per layer, few channels
MICRO = ('model.options={"stem_channels": 8, "layer_channels": [8, 8, 16, 16], "layer_blocks": [1, 1, 1, 1], '
         '"spp_channels": 4, "feature_channels": 16, "volume_channels": 4, "attention_heads": 2}')
BASE = ["data.workers=0", "model.name=mcp-lite", "model.max_disp=16", "optim.epochs=1", "optim.batch_size=2",
        "run.progress=false", "run.log_every=1", "run.device=cpu", "data.limit=4", MICRO]


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return write_deep360(tmp_path_factory.mktemp("deep360"), splits=(("training", 1), ("validation", 1)))


def test_stereo_loss_is_masked_weighted_smooth_l1():
    gt = torch.tensor([[[0.0, 2.0, 5.0, 20.0]]])  # 0 and >= max_disp (16) are not valid
    outs = [gt + 0.5, gt + 2.0, gt]
    total, count = stereo_loss_terms(outs, gt, 16, [0.5, 0.7, 1.0])
    assert int(count) == 2
    # smooth-L1: 0.5 e² for |e| < 1, |e| - 0.5 beyond
    assert float(total) == pytest.approx(0.5 * 2 * 0.125 + 0.7 * 2 * 1.5 + 0)


def test_relative_stereo_loss_weighs_errors_by_floor_over_disparity():
    gt = torch.tensor([[[0.5, 2.0, 8.0, 20.0]]])  # 20 >= max_disp: not valid
    outs = [gt + 2.0]  # every term is |e| - 0.5 = 1.5
    total, count = stereo_loss_terms(outs, gt, 16, [1.0], relative_floor=2.0)
    assert int(count) == 3
    # weights 2 / max(gt, 2): 1 (below the floor), 1, 0.25
    assert float(total) == pytest.approx(1.5 * (1 + 1 + 0.25))
    plain, _ = stereo_loss_terms(outs, gt, 16, [1.0])
    assert float(plain) == pytest.approx(1.5 * 3)


def test_batches_shard_the_global_batch():
    one = epoch_batches(10, 4, epoch=3, seed=1)
    two = [epoch_batches(10, 4, epoch=3, seed=1, rank=r, world_size=2) for r in range(2)]
    assert len(one) == 2 and all(len(b) == 4 for b in one)
    assert [a + b for a, b in zip(*two)] == one
    assert epoch_batches(10, 4, epoch=4, seed=1) != one


def test_central_columns_cover_the_cylinder_fov():
    from mcpdepth.geometry import Cylindrical

    cols = central_columns(512, Cylindrical.for_pair(1024))
    fov = cols.sum().item() / 512 * 180
    assert abs(fov - np.degrees(2 * np.arctan(np.pi / 2))) < 180 / 512 * 2


def run(tree, out, *extra, resume=False):
    cfg = load_config("stereo", None, BASE + [f"data.root={tree}", f"run.out={out}", *extra])
    return fit(cfg, StereoTask(cfg), DistContext(), resume=resume)


def test_stop_and_resume_ends_where_an_uninterrupted_run_does(tree, tmp_path):
    full = run(tree, tmp_path / "full")
    stopped = run(tree, tmp_path / "part", "run.max_steps=1")  # stops mid-epoch (2 steps per epoch)
    assert (stopped.position.epoch, stopped.position.step_in_epoch, stopped.position.global_step) == (0, 1, 1)
    resumed = run(tree, tmp_path / "part", resume=True)
    assert resumed.position == full.position and full.position.global_step == 2
    from mcpdepth.stereo import load_model

    a, b = load_model(full.weights), load_model(resumed.weights)
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        torch.testing.assert_close(x, y, rtol=0, atol=0, msg=k)
    # the resumed log reads like the uninterrupted one (wall-clock columns aside)
    rows = lambda p: [r for r in csv.DictReader(open(p / "log.csv"))]  # noqa: E731
    assert [(r["kind"], r["step"], r["name"]) for r in rows(tmp_path / "full")] == \
           [(r["kind"], r["step"], r["name"]) for r in rows(tmp_path / "part")]
    val = [r for r in rows(tmp_path / "full") if r["kind"] == "val"]
    assert {r["name"] for r in val} >= {"mae", "rmse", "px1", "px3", "px5", "d1"}
    for p in (tmp_path / "full").glob("checkpoints/step_*"):
        assert json.loads((p / "config.json").read_text())["optim"]["batch_size"] == 2
    png = (tmp_path / "full" / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_fusion_stage_with_sgbm_cache(tree, tmp_path):
    from mcpdepth.training.fusion import FusionTask

    cfg = load_config("fusion", None, [f"data.root={tree}", f"run.out={tmp_path}", "data.workers=0", "data.limit=1",
                                        "model.matcher=sgbm", "model.max_disp=16", "optim.epochs=1",
                                        "optim.batch_size=1", "run.progress=false", "run.device=cpu"])
    result = fit(cfg, FusionTask(cfg, DistContext()), DistContext())
    cached = sorted((tmp_path / "cache" / "training").glob("*.npz"))
    assert len(cached) == 1
    with np.load(cached[0]) as z:
        assert z["range"].shape == (6, 64, 32) and z["panoramas"].shape == (4, 3, 64, 32)
        # the truth is Deep360's depth map as written; ranges are finite (0 where SGBM found nothing)
        np.testing.assert_allclose(z["gt"], cassini_range(0).astype(np.float32))
        assert np.isfinite(z["range"]).all() and (z["range"] >= 0).all()
        assert ((z["confidence"] >= 0) & (z["confidence"] <= 1)).all()
    rec = result.history[-1]
    assert {"mae", "absrel", "silog", "delta1"} <= set(rec) and np.isfinite(rec["mae"])
    from mcpdepth.fusion import load_fusion_net

    assert load_fusion_net(result.weights).config.n_pairs == 6


def test_fusion_stage_native_select_head_caches_the_pipeline_per_frame_rig(tmp_path):
    from mcpdepth.fusion import load_fusion_net
    from mcpdepth.rig import load_rig
    from mcpdepth.synth import builtin_rig, make_scene
    from mcpdepth.synth.writers import write_native, write_split
    from mcpdepth.training.fusion import FusionTask

    root = tmp_path / "data"
    for split, seeds in (("train", (1, 2)), ("val", (3,))):
        lines = []
        for s in seeds:  # every frame its own random camera orientations
            rig = builtin_rig("triangle", rotate=True, seed=s)
            lines.append(write_native(root, f"s{s}", make_scene(s, "indoor", rig), rig, height=32, split=split))
        write_split(root, split, lines)
    rigs = [load_rig(p) for p in sorted((root / "train").glob("*/rig.json"))]
    assert not np.allclose(rigs[0].cameras[1].rotation, rigs[1].cameras[1].rotation)
    overrides = ["data.kind=native", f"data.root={root}", f"run.out={tmp_path / 'run'}", "data.workers=0",
                 "data.train_split=train", "data.val_split=val", "data.ring_shift=true", "model.matcher=sgbm",
                 "model.max_disp=32", "model.max_depth=20", "model.fusion_head=select",
                 "model.fusion_channels=[8,16,32]", "model.fusion_loss=log_l1", "model.fusion_residual=0.5",
                 "optim.epochs=1", "optim.batch_size=1", "run.progress=false", "run.device=cpu", "run.val_every=1"]
    cfg = load_config("fusion", None, overrides)
    result = fit(cfg, FusionTask(cfg, DistContext()), DistContext())
    cached = sorted((tmp_path / "run" / "cache" / "train").glob("*.npz"))
    # the cache remembers how it was made and refuses other stage-1 settings
    from mcpdepth.errors import InputError
    from mcpdepth.training.fusion import check_cache_settings

    settings = json.loads((tmp_path / "run" / "cache" / "settings.json").read_text())
    assert settings["matcher"] == "sgbm" and settings["max_disp"] == 32 and settings["flip_average"] is False
    check_cache_settings(cfg, tmp_path / "run" / "cache", DistContext())  # the same settings pass
    with pytest.raises(InputError, match="max_disp 32 -> 48") as e:
        check_cache_settings(load_config("fusion", None, overrides + ["model.max_disp=48"]), tmp_path / "run" / "cache",
                             DistContext())
    assert "settings.json" in str(e.value)
    assert [p.stem for p in cached] == ["s1", "s2"]
    from mcpdepth.datasets.base import read_rgb
    from mcpdepth.matching import SGBMMatcher
    from mcpdepth.pipeline import PipelineConfig, predict

    # the cache holds what predict gives for that frame with its own rig (not the first frame's)
    frame_dir = root / "train" / "s2"
    rig = load_rig(frame_dir / "rig.json")
    images = {c.name: read_rgb(frame_dir / c.image) for c in rig.cameras}
    pred = predict(rig, images, SGBMMatcher(), PipelineConfig(max_disparity=32 / 64))
    with np.load(cached[1]) as z:
        assert z["range"].shape == (3, 32, 64) and z["precision"].shape == (3, 32, 64)
        assert z["panoramas"].shape == (3, 3, 32, 64) and z["prior"].shape == (32, 64)
        np.testing.assert_allclose(z["prior"], pred.depth)
        np.testing.assert_allclose(z["range"][1], pred.pairs[1].range)
        assert ((z["precision"] >= 0) & (z["precision"] <= 1)).all() and (z["precision"][z["range"] == 0] == 0).all()
    net = load_fusion_net(result.weights)
    assert net.config.head == "select" and net.config.channels == (8, 16, 32) and net.config.n_pairs == 3
    assert net.config.residual == 0.5
    assert {"absrel", "delta1"} <= set(result.history[-1]) and np.isfinite(result.history[-1]["absrel"])


def test_fusion_cache_matcher_flip_average(tmp_path):
    """model.flip_average: the cache's stereo predictions average the pair and its mirror, as predict's flag."""
    from mcpdepth.matching.network import NetworkMatcher
    from mcpdepth.stereo import create_model, save_model
    from mcpdepth.training.fusion import Matcher

    torch.manual_seed(0)
    model = create_model("mcp-lite", max_disparity=16, stem_channels=8, layer_channels=[8, 8, 16, 16],
                         layer_blocks=[1, 1, 1, 1], spp_channels=4, feature_channels=16, volume_channels=4,
                         attention_heads=2)
    weights, _ = save_model(model, tmp_path / "micro.safetensors")
    left, right = torch.rand(3, 32, 16), torch.rand(3, 32, 16)
    outs = {}
    for flip in (False, True):
        cfg = load_config("fusion", None, [f"model.stereo_weights={weights}", "model.max_disp=16",
                                           f"model.flip_average={str(flip).lower()}"])
        outs[flip] = Matcher(cfg, torch.device("cpu"))(left, right)
    direct = NetworkMatcher(model.eval()).match(left[None], right[None], 16)
    mirrored = NetworkMatcher(model.eval()).match(left[None].flip(-2), right[None].flip(-2), 16)
    torch.testing.assert_close(outs[False][0], direct[0][0])
    torch.testing.assert_close(outs[True][0], 0.5 * (direct[0][0] + mirrored[0][0].flip(-2)))
    assert not torch.allclose(outs[True][0], outs[False][0])
