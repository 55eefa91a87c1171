"""The disparity range a network searches away from its trained size (mcpdepth.stereo.disparity_range)."""

import dataclasses

import pytest
import torch

from mcpdepth.matching.network import NetworkMatcher
from mcpdepth.stereo import create_model
from mcpdepth.stereo.disparity_range import disparity_range, scaled_disparity_range


def _config(name: str, **kw):
    return create_model(name, **kw).config


def test_scaled_range_grows_with_the_rows_and_keeps_the_family_multiple():
    psm = _config("mcp-lite", max_disparity=48, trained_pair_height=128)
    assert scaled_disparity_range(psm, 128) == 48
    assert scaled_disparity_range(psm, 256) == 96
    assert scaled_disparity_range(psm, 512) == 192
    assert scaled_disparity_range(psm, 200) == 80  # 75 rounded up to a multiple of 16
    assert scaled_disparity_range(psm, 64) == 48  # never below the trained range
    igev = _config("igev-lite", max_disparity=64, trained_pair_height=128)
    assert scaled_disparity_range(igev, 384) == 192
    assert scaled_disparity_range(igev, 160) == 96  # 80 rounded up to a multiple of 32


def test_without_a_trained_height_the_range_is_the_configs():
    cfg = _config("mcp-lite", max_disparity=48)
    cfg = dataclasses.replace(cfg, trained_pair_height=None)
    assert scaled_disparity_range(cfg, 1024) == 48


def test_context_swaps_the_range_and_restores_the_config_even_on_error():
    model = create_model("mcp-lite", max_disparity=32)
    original = model.config
    with disparity_range(model, 64):
        assert model.config.max_disparity == 64
        assert model.config.feature_channels == original.feature_channels
    assert model.config is original
    with pytest.raises(RuntimeError):
        with disparity_range(model, 96):
            raise RuntimeError("boom")
    assert model.config is original
    with pytest.raises(ValueError):  # not a multiple of 16: the config's own check
        with disparity_range(model, 40):
            pass
    assert model.config is original


def _recording(model):
    seen = []
    model.register_forward_pre_hook(lambda m, args: seen.append(int(m.config.max_disparity)))
    return seen


@pytest.mark.parametrize("name,trained,rows,expected", [("mcp-lite", 32, 64, 32), ("igev-lite", 32, 64, 64)])
def test_matcher_searches_the_scaled_range_only_away_from_the_trained_height(name, trained, rows, expected):
    torch.manual_seed(0)
    base = 16 if name == "mcp-lite" else 32
    model = create_model(name, max_disparity=base, trained_pair_height=trained).eval()
    seen = _recording(model)
    x = torch.rand(1, 3, rows, 32)
    NetworkMatcher(model).match(x, x, 10)
    NetworkMatcher(model, scale_range=False).match(x, x, 10)
    NetworkMatcher(model, match_height=trained).match(x, x, 10)
    assert seen == [expected, base, base]
    assert model.config.max_disparity == base


def test_auto_matches_as_given_up_to_four_times_the_trained_height():
    model = create_model("mcp-lite", max_disparity=16, trained_pair_height=32).eval()
    auto = NetworkMatcher(model, max_match_height=4 * 32)
    assert [auto.match_rows(h) for h in (32, 64, 128, 256)] == [32, 64, 128, 128]
    assert auto.scale(256) == 2.0 and auto.scale(64) == 1.0
    assert auto.search_range(auto.match_rows(256)) == 64
    seen = _recording(model)
    disp, _ = auto.match(torch.rand(1, 3, 256, 64), torch.rand(1, 3, 256, 64), 10)
    assert seen == [64] and disp.shape == (1, 256, 64)
    with pytest.raises(ValueError, match="max_match_height"):
        NetworkMatcher(model, max_match_height=40)
