"""The reference repository's released checkpoints as this project's weights (``mcpdepth weights import``).

MCPDepth releases ``MCPDepth_disparity_Deep360.tar`` (stage 1: PSMNet + its circular attention, trained on
Deep360's cylindrical pairs), ``MCPDepth_fusion_Deep360.tar`` (stage 2: MODE's ``ModeFusion``),
``ckpt_disp_ModeDisparity_Deep360.tar`` (MODE's stage 1, Cassini pairs) and ``pretrained_sceneflow_new.tar``
(PSMNet on Scene Flow). Each is a ``torch.save`` dict read here with ``weights_only=True``; what it is, is
read off its keys. The import writes safetensors plus the JSON config that carries everything the reference
implies, so that ``predict``, ``demo``, ``evaluate`` and ``export-onnx`` run the reference behaviour from the
one file:

- stage 1 (:func:`mcpdepth.stereo.create_model` ``"mcp-deep360"``): linear attention offsets and zero
  padding (``attention_wrap=False``, ``circular_padding=False``), the loader's 3-column shift
  (``input_shift=3``, docs/datasets.md), 272 disparities for the attention (cylindrical) checkpoint and 192
  for one without attention (MODE's Cassini network), the native 1024-row pairs (``trained_pair_height``);
  ImageNet normalization is the network's own;
- stage 2 (:class:`mcpdepth.fusion.mode.ModeFusionNet`): 1000 m maximum depth, zero padding, the fusion
  grid (pair 12's Cassini image) and the RGB's 3-column shift.

The official IGEV-Stereo checkpoints (gangweiX/IGEV's ``sceneflow.pth``, saved from ``nn.DataParallel``) are
recognised too (kind ``"igev"``): they become an ``igev-deep360-noattn`` network as the official runs it (zero
padding, no attention, 192 GEV disparities, 32 updates, no input shift), mapped by
:func:`mcpdepth.stereo.igev_weights.load_official_igev_checkpoint`, which says what it loaded and skipped.

    mcpdepth weights import sceneflow.pth --out weights/igev_sceneflow.safetensors
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .errors import InputError
from .stereo.weights import REFERENCE_INPUT_SHIFT, read_checkpoint_state

#: Deep360's maximum depth (MCPDepth's ``test_fusion.py --maxdepth`` default), metres
REFERENCE_MAX_DEPTH = 1000.0
#: disparity hypotheses of the reference's test scripts: cylindrical (with attention) and Cassini (MODE)
REFERENCE_MAX_DISPARITY = {"attention": 272, "plain": 192}
#: ring rows of Deep360's pairs, the size the reference trained at
REFERENCE_PAIR_HEIGHT = 1024
#: the official IGEV-Stereo's GEV range (``train_stereo.py --max_disp``)
OFFICIAL_IGEV_MAX_DISPARITY = 192


@dataclass(frozen=True)
class Imported:
    """What :func:`import_reference_checkpoint` wrote: ``kind`` is "stereo", "igev" or "fusion"."""

    kind: str
    weights: Path
    config: Path
    summary: str


def checkpoint_kind(state) -> str:
    """"fusion" for a ``ModeFusion`` state dict, "stereo" for PSMNet / MCPDepth / MODE stage 1, "igev" for the
    official IGEV-Stereo; else InputError."""
    from .fusion.mode import is_reference_fusion_state
    from .stereo.igev_weights import is_official_igev_state

    if is_reference_fusion_state(state):
        return "fusion"
    if is_official_igev_state(state):
        return "igev"
    names = {k[len("module."):] if k.startswith("module.") else k for k in state}
    if any(n.startswith("feature_extraction.firstconv") for n in names):
        return "stereo"
    raise InputError("neither a reference stage-1 (PSMNet feature_extraction.firstconv), an IGEV-Stereo "
                     "(update_block.gru04) nor a stage-2 (ModeFusion depth_layer1) checkpoint")


def import_reference_checkpoint(path: str | Path, out: str | Path, max_disparity: int | None = None,
                                input_shift: int | None = None,
                                max_depth: float = REFERENCE_MAX_DEPTH) -> Imported:
    """Convert a reference ``.tar``/``.pth`` into ``out`` (``.safetensors``) and its JSON config.

    Args:
        path: the reference checkpoint (read with ``torch.load(weights_only=True)``).
        out: the ``.safetensors`` to write (the ``.json`` goes beside it); both written atomically.
        max_disparity: stage 1 only: hypotheses (default 272 with attention, 192 without; IGEV: 192).
        input_shift: the reference loader's column shift (default 3; IGEV: 0); 0 for checkpoints not trained
            through it (PSMNet's Scene Flow weights).
        max_depth: stage 2 only: the sigmoid's scale in metres (Deep360: 1000).
    """
    path, out = Path(path), Path(out)
    if out.suffix != ".safetensors":
        raise InputError("the output must be a .safetensors file (its .json goes beside it)", str(out))
    state = read_checkpoint_state(path)
    try:
        kind = checkpoint_kind(state)
    except InputError as e:
        raise InputError(str(e), str(path)) from None
    if input_shift is None:
        input_shift = 0 if kind == "igev" else REFERENCE_INPUT_SHIFT
    if kind == "igev":
        return _import_igev(state, path, out, max_disparity, input_shift)
    origin = f"{path.name} (reference checkpoint, imported)"
    if kind == "fusion":
        from .fusion.mode import mode_fusion_from_state
        from .fusion.network import config_path, save_fusion_net

        net = mode_fusion_from_state(state, path, max_depth, image_shift=input_shift, grid="cassini", origin=origin)
        save_fusion_net(net, out)
        cfg = net.config
        summary = (f"stage 2, the reference ModeFusion: {cfg.n_pairs} pairs, {cfg.n_cameras} cameras, channels "
                   f"{list(cfg.channels)}, max depth {cfg.max_depth:g} m, fused in the first pair's Cassini grid, "
                   f"RGB shifted {cfg.image_shift} columns")
        return Imported(kind, out, config_path(out), summary)

    from .stereo import create_model, load_reference_checkpoint, save_model

    names = {k[len("module."):] if k.startswith("module.") else k for k in state}
    attention = any(n.startswith("attention.") for n in names)
    md = max_disparity or REFERENCE_MAX_DISPARITY["attention" if attention else "plain"]
    try:
        model = create_model("mcp-deep360" if attention else "mcp-deep360-noattn", max_disparity=md,
                             attention_wrap=False, circular_padding=False, input_shift=input_shift,
                             trained_pair_height=REFERENCE_PAIR_HEIGHT, origin=origin)
    except ValueError as e:
        raise InputError(str(e), str(path)) from None
    load_reference_checkpoint(model, state, source=str(path))  # the tensors read above, not the file again
    weights, config = save_model(model, out)
    summary = (f"stage 1, {'MCPDepth (circular attention, linear offsets)' if attention else 'PSMNet / MODE'}: "
               f"{sum(p.numel() for p in model.parameters()):,} parameters, {md} disparities, zero padding, "
               f"input shift {input_shift}, trained on {REFERENCE_PAIR_HEIGHT}-row pairs")
    return Imported(kind, weights, config, summary)


def _import_igev(state, path: Path, out: Path, max_disparity: int | None, input_shift: int) -> Imported:
    """An official IGEV-Stereo state dict as ``igev-deep360-noattn`` with the official's zero padding."""
    from .stereo import create_model, save_model
    from .stereo.igev_weights import load_official_igev_checkpoint

    md = max_disparity or OFFICIAL_IGEV_MAX_DISPARITY
    try:
        model = create_model("igev-deep360-noattn", max_disparity=md, circular_padding=False, input_shift=input_shift,
                             origin=f"{path.name} (official IGEV-Stereo checkpoint, imported)")
    except ValueError as e:
        raise InputError(str(e), str(path)) from None
    report = load_official_igev_checkpoint(model, state)
    weights, config = save_model(model, out)
    cfg = model.config
    summary = (f"stage 1, the official IGEV-Stereo ({sum(p.numel() for p in model.parameters()):,} parameters, no "
               f"attention, zero padding, {md} GEV disparities, {cfg.iters} updates, input shift {input_shift}): "
               f"{report.summary()}")
    return Imported("igev", weights, config, summary)
