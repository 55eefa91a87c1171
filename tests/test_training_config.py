"""Training config: the paper's defaults, JSON file + key=value overrides, and clear errors."""

import json

import pytest

from mcpdepth.errors import InputError
from mcpdepth.training.config import config_from_dict, config_to_dict, config_to_json, default_config, load_config
from mcpdepth.training.loop import lr_factor


def test_paper_defaults():
    s, f = default_config("stereo"), default_config("fusion")
    assert (s.optim.lr, s.optim.milestones, s.optim.gamma, s.optim.epochs, s.optim.batch_size) == (1e-3, [45], 0.1, 55, 4)
    assert s.optim.loss_weights == [0.5, 0.7, 1.0]
    assert (f.optim.lr, f.optim.epochs, f.optim.milestones) == (1e-4, 150, [])
    lr = lr_factor(s.optim.milestones, s.optim.gamma)
    assert [lr(e) for e in (0, 44, 45, 54)] == [1.0, 1.0, pytest.approx(0.1), pytest.approx(0.1)]


def test_file_then_overrides(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"stage": "stereo", "optim": {"lr": 0.01, "epochs": 3}, "data": {"kind": "3d60"}}))
    cfg = load_config("stereo", path, ["optim.lr=2e-4", "data.root=/x/y", "run.amp=false", "optim.milestones=[1,2]"])
    assert cfg.optim.lr == 2e-4 and cfg.optim.epochs == 3 and cfg.data.kind == "3d60"
    assert cfg.data.root == "/x/y" and cfg.run.amp is False and cfg.optim.milestones == [1, 2]
    # the saved JSON reproduces the config
    assert config_to_dict(config_from_dict(json.loads(config_to_json(cfg)))) == config_to_dict(cfg)


def test_overrides_into_model_options_set_one_key_each(tmp_path):
    """``model.options.X=...`` sets X and keeps the file's other options (it used to replace the whole dict)."""
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"stage": "stereo", "model": {"name": "igev-lite",
                                                             "options": {"iters": 12, "nested": {"a": 1, "b": 2}}}}))
    cfg = load_config("stereo", path, ["model.options.attention=false", "model.options.circular_padding=false",
                                       "model.options.nested.b=3"])
    assert cfg.model.options == {"iters": 12, "attention": False, "circular_padding": False,
                                 "nested": {"a": 1, "b": 3}}


@pytest.mark.parametrize("override, match", [
    ("optim.lrr=1", "unknown config key"), ("optim.lr=abc", "must be a float"), ("optim.epochs=1.5", "must be a int"),
    ("nokey", "key=value"), ("run.batchnorm=magic", "batchnorm"), ("optim.batch_size=0", "batch_size"),
    ("model.fusion_residual=-1", "fusion_residual")])
def test_bad_overrides(override, match):
    with pytest.raises(InputError, match=match):
        load_config("stereo", None, [override])


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_config("stereo", tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{oops")
    with pytest.raises(InputError, match="not valid JSON") as e:
        load_config("stereo", tmp_path / "bad.json")
    assert "bad.json" in str(e.value)
    (tmp_path / "f.json").write_text(json.dumps({"stage": "fusion"}))
    with pytest.raises(InputError, match="stage"):
        load_config("stereo", tmp_path / "f.json")
    with pytest.raises(InputError, match="unknown training stage"):
        default_config("stage3")


def test_shipped_configs_load():
    from pathlib import Path

    files = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.json"))
    assert len(files) >= 4
    for f in files:
        stage = json.loads(f.read_text())["stage"]
        cfg = load_config(stage, f)
        assert cfg.stage == stage and cfg.optim.epochs > 0
        if f.name.startswith(("deep360_", "3d60_")):  # the paper's recipes; lite_* are the CPU-scale runs
            assert cfg.optim.lr == (1e-3 if stage == "stereo" else 1e-4)


def test_flip_average_needs_the_network():
    assert load_config("fusion", None, ["model.flip_average=true"]).model.flip_average is True
    with pytest.raises(InputError, match="flip_average needs model.matcher=net"):
        load_config("fusion", None, ["model.matcher=sgbm", "model.flip_average=true"])
