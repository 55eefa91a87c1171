"""The official IGEV-Stereo checkpoints (gangweiX/IGEV, e.g. ``sceneflow.pth``) as :class:`IGEVStereo` weights.

The official ``train_stereo.py`` saves ``nn.DataParallel(IGEVStereo(args)).state_dict()`` with ``torch.save``:
a flat dict of tensors whose keys carry the ``module.`` prefix. It is read with ``torch.load(weights_only=True)``
(:func:`mcpdepth.stereo.weights.read_checkpoint_state`) and mapped by name; :class:`IGEVStereo` keeps the
official module names, so the mapping is the identity after the prefix except for:

- ``cost_agg.conv1_up.bn.*``: the official ``BasicConv`` creates a BatchNorm even with ``bn=False``, and its
  forward never uses it: dropped;
- ``cnet.*.norm3.*``: the official ``ResidualBlock`` registers its projection's BatchNorm twice, as ``norm3``
  and as ``downsample.1`` (the same tensors): only ``downsample.1`` is kept;
- ``feature.*``: the official encoder is timm's ``mobilenetv2_100`` (ImageNet weights, then trained on Scene
  Flow), sliced into ``conv_stem, bn1, block0..block4``; the encoder here is a MobileNetV2 with the same
  module names (timm's ``conv_pw/bn1/conv_dw/bn2/conv_pwl/bn3``) and shapes at the official channels, so
  these map too. A checkpoint whose encoder differs (another timm version's names, another backbone) has
  those keys reported as skipped and the encoder stays randomly initialized;
- ``attention.*`` exists only here (the project's circular attention): it keeps its initialization.

Everything else (stems, descriptors, correlation stem, hourglass, classifier, the ``spx`` up-sampling, the
context network ``cnet``, ``context_zqr_convs`` and the ``update_block``) maps one to one; none of the
official tensors depends on ``max_disparity`` or the image size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import torch

from ..errors import InputError

#: checkpoint key prefixes / fragments with no counterpart here, and why
OFFICIAL_UNUSED = {
    "cost_agg.conv1_up.bn.": "unused by the official forward (BasicConv with bn=False still creates its BatchNorm)",
}
NORM3_ALIAS = "alias of the same block's downsample.1 (the official registers that BatchNorm twice)"


@dataclass
class IGEVImport:
    """What :func:`load_official_igev_checkpoint` did.

    Attributes:
        loaded: model keys set from the checkpoint.
        skipped: checkpoint key (without ``module.``) -> why it was not used.
        kept: model keys the checkpoint had nothing for (left at their initialization), without BN counters.
    """

    loaded: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    kept: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One paragraph: counts, the skipped keys by module, the kept ones by their first two name parts."""
        def groups(keys, module=False):
            out: dict[str, int] = {}
            for k in keys:
                g = ".".join(k.split(".")[:-1] if module else k.split(".")[:2])
                out[g] = out.get(g, 0) + 1
            return ", ".join(f"{g}.* ({n})" for g, n in sorted(out.items())) or "none"

        reasons: dict[str, list[str]] = {}
        for k, why in self.skipped.items():
            reasons.setdefault(why, []).append(k)
        skipped = "; ".join(f"{groups(ks, module=True)}: {why}" for why, ks in reasons.items()) or "none"
        return (f"{len(self.loaded)} tensors loaded; skipped from the checkpoint: {skipped}; kept at their "
                f"initialization: {groups(self.kept)}")


def strip_prefix(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Keys without DataParallel's ``module.`` prefix."""
    return {(k[len("module."):] if k.startswith("module.") else k): v for k, v in state.items()}


def is_official_igev_state(state: Mapping[str, torch.Tensor]) -> bool:
    """True for an IGEV-Stereo state dict (it has the update block's 1/4 GRU and the 3D ``cost_agg``)."""
    names = strip_prefix(state)
    return any(n.startswith("update_block.gru04.") for n in names) and any(n.startswith("cost_agg.") for n in names)


def map_official_igev_state_dict(state: Mapping[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """The official keys renamed to this package's (see the module docstring).

    Returns:
        ``(mapped, skipped)``: tensors by model key, and the checkpoint keys dropped with the reason.
    """
    mapped, skipped = {}, {}
    for key, value in strip_prefix(state).items():
        unused = [why for prefix, why in OFFICIAL_UNUSED.items() if key.startswith(prefix)]
        if unused:
            skipped[key] = unused[0]
        elif key.startswith("cnet.") and ".norm3." in key:
            skipped[key] = NORM3_ALIAS
        else:
            mapped[key] = value
    return mapped, skipped


def load_official_igev_checkpoint(model: torch.nn.Module, path: str | Path | Mapping[str, torch.Tensor]
                                  ) -> IGEVImport:
    """Load an official IGEV-Stereo checkpoint (a ``.pth`` path or its state dict) into ``model``, in place.

    Every mapped tensor whose name and shape the model has is copied; the others are reported in
    :attr:`IGEVImport.skipped` (no counterpart, or another shape: e.g. a lite model), and the model's tensors
    the checkpoint lacks in :attr:`IGEVImport.kept`. InputError (naming the file) when it is not an IGEV-Stereo
    checkpoint or nothing matches.
    """
    from .weights import read_checkpoint_state

    where = str(path) if not isinstance(path, Mapping) else "state dict"
    state = path if isinstance(path, Mapping) else read_checkpoint_state(path)
    if not is_official_igev_state(state):
        raise InputError("not an IGEV-Stereo checkpoint (no update_block.gru04.* and cost_agg.* keys)", where)
    mapped, skipped = map_official_igev_state_dict(state)
    own = model.state_dict()
    report = IGEVImport(skipped=skipped)
    loaded = {}
    for key, value in mapped.items():
        if key not in own:
            report.skipped[key] = "no counterpart in this model"
        elif tuple(value.shape) != tuple(own[key].shape):
            report.skipped[key] = "another shape in this model"
        else:
            loaded[key] = value
    if not any(not k.endswith("num_batches_tracked") for k in loaded):
        raise InputError("no tensor of this IGEV-Stereo checkpoint fits the model (another configuration?)", where)
    with torch.no_grad():
        for key, value in loaded.items():
            own[key].copy_(value)
    report.loaded = sorted(loaded)
    report.kept = sorted(k for k in own if k not in loaded and not k.endswith("num_batches_tracked"))
    return report
