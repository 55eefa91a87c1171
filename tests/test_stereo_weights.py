"""Stereo weights: safetensors + JSON round trip, and the legacy PSMNet / reference MCPDepth key layouts."""

import argparse
import json

import pytest
import torch

from mcpdepth.errors import InputError
from mcpdepth.stereo import create_model, load_model, load_reference_checkpoint, save_model


def _bn(prefix: str, c: int) -> dict[str, tuple[int, ...]]:
    return {f"{prefix}.weight": (c,), f"{prefix}.bias": (c,), f"{prefix}.running_mean": (c,),
            f"{prefix}.running_var": (c,)}


def _psmnet_3d_layout() -> dict[str, tuple[int, ...]]:
    """Key -> shape of PSMNet's stackhourglass 3D part (dres0..4, classif1..3), 32 channels."""
    k: dict[str, tuple[int, ...]] = {}
    k["dres0.0.0.weight"] = (32, 64, 3, 3, 3); k.update(_bn("dres0.0.1", 32))
    for seq in ("dres0.2", "dres1.0", "dres1.2"):
        k[f"{seq}.0.weight"] = (32, 32, 3, 3, 3); k.update(_bn(f"{seq}.1", 32))
    for h in ("dres2", "dres3", "dres4"):
        k[f"{h}.conv1.0.0.weight"] = (64, 32, 3, 3, 3); k.update(_bn(f"{h}.conv1.0.1", 64))
        k[f"{h}.conv2.0.weight"] = (64, 64, 3, 3, 3); k.update(_bn(f"{h}.conv2.1", 64))
        k[f"{h}.conv3.0.0.weight"] = (64, 64, 3, 3, 3); k.update(_bn(f"{h}.conv3.0.1", 64))
        k[f"{h}.conv4.0.0.weight"] = (64, 64, 3, 3, 3); k.update(_bn(f"{h}.conv4.0.1", 64))
        k[f"{h}.conv5.0.weight"] = (64, 64, 3, 3, 3); k.update(_bn(f"{h}.conv5.1", 64))     # ConvTranspose: (in, out)
        k[f"{h}.conv6.0.weight"] = (64, 32, 3, 3, 3); k.update(_bn(f"{h}.conv6.1", 32))
    for c in ("classif1", "classif2", "classif3"):
        k[f"{c}.0.0.weight"] = (32, 32, 3, 3, 3); k.update(_bn(f"{c}.0.1", 32))
        k[f"{c}.2.weight"] = (1, 32, 3, 3, 3)
    return k


def _psmnet_feature_layout() -> dict[str, tuple[int, ...]]:
    """Key -> shape of PSMNet's feature_extraction (as in the reference MCPDepth 'Regular' network)."""
    k: dict[str, tuple[int, ...]] = {}
    p = "feature_extraction"
    for i, cin in zip((0, 2, 4), (3, 32, 32)):
        k[f"{p}.firstconv.{i}.0.weight"] = (32, cin, 3, 3); k.update(_bn(f"{p}.firstconv.{i}.1", 32))
    cin = 32
    for layer, (cout, n) in enumerate([(32, 3), (64, 16), (128, 3), (128, 3)], start=1):
        for b in range(n):
            q = f"{p}.layer{layer}.{b}"
            k[f"{q}.conv1.0.0.weight"] = (cout, cin if b == 0 else cout, 3, 3); k.update(_bn(f"{q}.conv1.0.1", cout))
            k[f"{q}.conv2.0.weight"] = (cout, cout, 3, 3); k.update(_bn(f"{q}.conv2.1", cout))
            if b == 0 and (layer == 2 or cin != cout):
                k[f"{q}.downsample.0.weight"] = (cout, cin, 1, 1); k.update(_bn(f"{q}.downsample.1", cout))
        cin = cout
    for br in range(1, 5):
        k[f"{p}.branch{br}.1.0.weight"] = (32, 128, 1, 1); k.update(_bn(f"{p}.branch{br}.1.1", 32))
    k[f"{p}.lastconv.0.0.weight"] = (128, 320, 3, 3); k.update(_bn(f"{p}.lastconv.0.1", 128))
    k[f"{p}.lastconv.2.weight"] = (32, 128, 1, 1)
    return k


def _reference_attention_layout() -> dict[str, tuple[int, ...]]:
    """Key -> shape of the reference MCPDepth attention (AxialBottleneck with an Axial_Layer, span 256)."""
    k = {"attention.conv1.weight": (32, 32, 1, 1), "attention.conv3.weight": (32, 32, 1, 1),
         "attention.height_block.kqv_conv.weight": (64, 32, 1),
         "attention.height_block.rel_encoding": (8, 511),
         "attention.height_block.distance_matrix": (256 * 256,)}
    k.update(_bn("attention.bn1", 32)); k.update(_bn("attention.bn3", 32))
    k.update(_bn("attention.height_block.kqv_bn", 64)); k.update(_bn("attention.height_block.logits_bn", 24))
    return k


def _checkpoint(layout: dict[str, tuple[int, ...]], path, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    state = {}
    for key, shape in layout.items():
        if key.endswith("running_var"):
            state[key] = torch.rand(shape, generator=g) + 0.5
        elif key.endswith("distance_matrix"):
            state[key] = torch.zeros(shape, dtype=torch.long)
        else:
            state[key] = torch.randn(shape, generator=g) * 0.1
    torch.save({"epoch": 10, "state_dict": {"module." + k: v for k, v in state.items()}}, path)
    return state


def test_safetensors_round_trip(tmp_path):
    torch.manual_seed(0)
    model = create_model("mcp-lite", max_disparity=32, attention_wrap=False).eval()
    weights, config = save_model(model, tmp_path / "lite.safetensors")
    assert weights.is_file() and config.is_file()
    assert json.loads(config.read_text())["attention_wrap"] is False
    assert not list(tmp_path.glob(".*"))  # atomic writes leave no temporaries
    again = load_model(tmp_path / "lite.json")
    assert again.config == model.config and not again.training
    x, y = torch.rand(1, 3, 64, 32), torch.rand(1, 3, 64, 32)
    with torch.no_grad():
        for a, b in zip(model(x, y), again(x, y)):
            assert torch.equal(a, b)
    config.unlink()  # the config is also in the safetensors metadata
    assert load_model(weights).config == model.config


def test_load_model_bad_files_raise_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_model(tmp_path / "missing.safetensors")
    # random bytes: the message names the file given and says what it is not (not its config's name)
    (tmp_path / "junk.safetensors").write_bytes(bytes(range(256)) * 8)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(InputError, match=r"junk\.safetensors: not a safetensors file") as e:
        load_model(tmp_path / "junk.safetensors")
    assert "junk.json" not in str(e.value)
    # a pickle checkpoint is refused by its own name, never unpickled, never renamed to .safetensors
    (tmp_path / "evil.pth").write_bytes(b"\x80\x04pickle")
    with pytest.raises(InputError, match=r"evil\.pth: a legacy pickle checkpoint") as e:
        load_model(tmp_path / "evil.pth")
    assert "evil.safetensors" not in str(e.value)
    with pytest.raises(InputError, match=r"x\.onnx: not a weights file"):
        load_model(tmp_path / "x.onnx")
    model = create_model("mcp-lite", max_disparity=32)
    save_model(model, tmp_path / "m.safetensors")
    (tmp_path / "m.json").write_text("{not json")  # a readable safetensors file with a broken config
    with pytest.raises(InputError, match=r"m\.json: cannot read the stereo config"):
        load_model(tmp_path / "m.safetensors")
    (tmp_path / "m.json").write_text(json.dumps({**model.config.to_dict(), "volume_channels": 16}))
    with pytest.raises(InputError, match="do not match"):
        load_model(tmp_path / "m.safetensors")


def test_reference_mcpdepth_checkpoint_maps_every_key(tmp_path):
    layout = {**_psmnet_feature_layout(), **_reference_attention_layout(), **_psmnet_3d_layout()}
    state = _checkpoint(layout, tmp_path / "mcpdepth.tar")
    model = create_model("mcp-deep360", attention_wrap=False, circular_padding=False)
    loaded = load_reference_checkpoint(model, tmp_path / "mcpdepth.tar")
    own = model.state_dict()
    expected = [k for k in own if not k.endswith("num_batches_tracked")]
    assert sorted(loaded) == sorted(expected)
    torch.testing.assert_close(own["feature_extraction.layer2.0.downsample.0.weight"],
                               state["feature_extraction.layer2.0.downsample.0.weight"])
    torch.testing.assert_close(own["feature_extraction.branch1.1.0.weight"], state["feature_extraction.branch1.1.0.weight"])
    torch.testing.assert_close(own["volume.dres3.conv5.0.weight"], state["dres3.conv5.0.weight"])
    torch.testing.assert_close(own["volume.classif3.2.weight"], state["classif3.2.weight"])
    torch.testing.assert_close(own["attention.height_block.kqv_conv.weight"][..., 0],
                               state["attention.height_block.kqv_conv.weight"])
    torch.testing.assert_close(own["attention.height_block.rel_encoding"], state["attention.height_block.rel_encoding"])


def test_psmnet_sceneflow_3d_part_only(tmp_path):
    layout = {**_psmnet_feature_layout(), **_psmnet_3d_layout()}
    state = _checkpoint(layout, tmp_path / "pretrained_sceneflow.tar", seed=1)
    model = create_model("mcp-deep360")
    before = model.feature_extraction.firstconv[0][0].weight.clone()
    loaded = load_reference_checkpoint(model, tmp_path / "pretrained_sceneflow.tar", parts=("volume",))
    assert loaded and all(k.startswith("volume.") for k in loaded)
    assert torch.equal(model.feature_extraction.firstconv[0][0].weight, before)
    torch.testing.assert_close(model.volume.dres0[0][0].weight, state["dres0.0.0.weight"])
    torch.testing.assert_close(model.volume.dres4.conv1[0][1].running_var, state["dres4.conv1.0.1.running_var"])


def test_legacy_checkpoint_errors(tmp_path):
    model = create_model("mcp-lite", max_disparity=32)
    _checkpoint(_psmnet_3d_layout(), tmp_path / "psm.tar")
    with pytest.raises(InputError, match="shape"):  # 32-channel PSMNet into the 8-channel lite network
        load_reference_checkpoint(model, tmp_path / "psm.tar", parts=("volume",))
    with pytest.raises(InputError, match="not found"):
        load_reference_checkpoint(model, tmp_path / "nope.tar")
    (tmp_path / "junk.tar").write_bytes(b"junk")
    with pytest.raises(InputError, match="junk.tar"):
        load_reference_checkpoint(model, tmp_path / "junk.tar")

    # an arbitrary pickled object must be refused (weights_only=True), not executed or built
    torch.save({"state_dict": {}, "obj": argparse.Namespace(x=1)}, tmp_path / "pickled.tar")
    with pytest.raises(InputError, match="cannot read"):
        load_reference_checkpoint(model, tmp_path / "pickled.tar")
    big = create_model("mcp-deep360")
    _checkpoint(_psmnet_3d_layout(), tmp_path / "psm3d.tar")
    with pytest.raises(InputError, match="lacks feature_extraction"):
        load_reference_checkpoint(big, tmp_path / "psm3d.tar", parts=("features", "volume"))


def test_the_reference_input_shift_is_the_loaders_crop():
    """input_shift=3 gives exactly the disparity of the unshifted network on images cropped as MCPDepth's
    Deep360 loader crops them (PIL box (3, 0, W + 3, H): 3 columns gone on the left, black on the right)."""
    import torch

    from mcpdepth.stereo import create_model
    from mcpdepth.stereo.weights import REFERENCE_INPUT_SHIFT

    torch.manual_seed(0)
    plain = create_model("mcp-lite", max_disparity=16).eval()
    shifted = create_model("mcp-lite", max_disparity=16, input_shift=REFERENCE_INPUT_SHIFT).eval()
    shifted.load_state_dict(plain.state_dict())
    left, right = torch.rand(1, 3, 64, 32), torch.rand(1, 3, 64, 32)

    def crop(x, s=REFERENCE_INPUT_SHIFT):  # the loader's crop, written out
        out = torch.zeros_like(x)
        out[..., : x.shape[-1] - s] = x[..., s:]
        return out

    with torch.no_grad():
        want = plain(crop(left), crop(right))[0]
        got = shifted(left, right)[0]
        unshifted = plain(left, right)[0]
    torch.testing.assert_close(got, want)
    assert (got - unshifted).abs().mean() > 1e-3  # the shift changes the answer (the control)
