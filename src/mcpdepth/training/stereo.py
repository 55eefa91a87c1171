"""Stage 1: the stereo network on cylindrical pairs (the paper's training recipe).

Loss: ``sum_k w_k smooth_l1(d_k, gt)`` over the three hourglass outputs (``w = 0.5, 0.7, 1.0``) on the
pixels with valid disparity ``0 < gt < max_disp``; the loop normalizes by the valid-pixel count of
the global batch. IGEV-Stereo models (``model.name=igev-*``) use IGEV's sequence loss instead
(:func:`sequence_loss_terms`: smooth-L1 of the GEV's initial disparity plus L1 of every update, weighted
``gamma^(n - i)`` with ``optim.loss_gamma``). Validation follows the paper: the predicted cylindrical disparity is taken into the
Cassini domain of the same pair frame and compared with the Cassini ground truth on the central
columns the cylinder covers (FoV ``2 atan(W / 2R)``, ≈115° for W = H/2), with
:func:`mcpdepth.metrics.disparity_metrics` averaged over the images.
"""

from __future__ import annotations

import dataclasses

import math
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from ..datasets.base import cassini_of, target_projection
from ..errors import InputError
from ..geometry.cylindrical import Cylindrical
from ..geometry.stereo import cylindrical_to_cassini_disparity
from ..metrics import disparity_metrics, mean_metrics
from .config import TrainConfig
from .data import make_pair_dataset


def central_columns(cas_width: int, cyl: Cylindrical) -> torch.Tensor:
    """``(W_cas,)`` bool: the Cassini columns whose direction the cylinder ``cyl`` covers."""
    cas = cassini_of(cyl.height, cas_width)
    phi = cas.column_to_phi(torch.arange(cas_width, dtype=torch.float64))
    return phi.abs() <= math.atan(cyl.width / 2 / cyl.radius)


def to_cassini(disp: torch.Tensor, projection: str, cas_width: int) -> torch.Tensor:
    """Pair disparity ``(B, H, W)`` -> the Cassini domain ``(B, H, W_cas)`` (identity for Cassini pairs)."""
    if projection == "cassini":
        return disp
    cyl = target_projection("cylindrical", disp.shape[-2], disp.shape[-1])
    return cylindrical_to_cassini_disparity(disp, cyl, cassini_of(disp.shape[-2], cas_width))


def stereo_loss_terms(outputs: list[torch.Tensor] | tuple[torch.Tensor, ...], gt: torch.Tensor, max_disp: float,
                      weights: list[float], relative_floor: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """``(sum_k w_k sum smooth_l1(outputs[k], gt), n_valid)`` on ``0 < gt < max_disp``; outputs ``(B, H, W)`` each.

    With ``relative_floor > 0`` each pixel's term is scaled by ``relative_floor / max(gt, relative_floor)``
    (1 for disparities up to the floor, falling as ``1 / gt`` beyond), so the loss follows the relative
    range error (the depth metrics' AbsRel) rather than the error in pixels.
    """
    if len(outputs) != len(weights):
        raise ValueError(f"{len(outputs)} outputs but {len(weights)} loss weights")
    mask = torch.isfinite(gt) & (gt > 0) & (gt < max_disp)
    target = gt[mask]
    if relative_floor > 0:
        scale = relative_floor / target.clamp_min(relative_floor)
        total = sum(w * (F.smooth_l1_loss(o.float()[mask], target, reduction="none") * scale).sum()
                    for w, o in zip(weights, outputs))
    else:
        total = sum(w * F.smooth_l1_loss(o.float()[mask], target, reduction="sum") for w, o in zip(weights, outputs))
    return total, mask.sum()


def sequence_loss_terms(outputs: list[torch.Tensor] | tuple[torch.Tensor, ...], gt: torch.Tensor, max_disp: float,
                        gamma: float = 0.9, relative_floor: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """IGEV's (RAFT's) sequence loss as ``(sum over valid pixels, n_valid)``; outputs ``(B, H, W)`` each, px.

    ``outputs = (initial, update_1, ..., update_n)`` (an :class:`~mcpdepth.stereo.igev.IGEVStereo` in train mode):
    ``1.0 x smooth_l1(initial) + sum_i g^(n - i) x |update_i - gt|`` with ``g = gamma^(15 / (n - 1))`` (the
    official's rescaling, so the first update's weight is ``gamma^15`` whatever ``n``; ``g = gamma`` for n = 1),
    on ``0 < gt < max_disp``. The per-term means of the official become sums here: the loop divides by the
    valid-pixel count. ``relative_floor`` as in :func:`stereo_loss_terms`.
    """
    if len(outputs) < 2:
        raise ValueError(f"the sequence loss needs the initial disparity and at least one update, got {len(outputs)}")
    n = len(outputs) - 1
    adjusted = gamma ** (15 / (n - 1)) if n > 1 else gamma
    mask = torch.isfinite(gt) & (gt > 0) & (gt < max_disp)
    target = gt[mask]
    scale = relative_floor / target.clamp_min(relative_floor) if relative_floor > 0 else torch.ones_like(target)
    total = (F.smooth_l1_loss(outputs[0].float()[mask], target, reduction="none") * scale).sum()
    for i, o in enumerate(outputs[1:]):
        total = total + adjusted ** (n - i - 1) * ((o.float()[mask] - target).abs() * scale).sum()
    return total, mask.sum()


def is_iterative(model: torch.nn.Module) -> bool:
    """True for an IGEV-Stereo model (wrapped in DDP or not): trained with :func:`sequence_loss_terms`."""
    return getattr(getattr(getattr(model, "module", model), "config", None), "arch", "psmnet") == "igev"


class StereoTask:
    """The :class:`~mcpdepth.training.loop.Task` of stage 1."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg

    def build_model(self) -> torch.nn.Module:
        from ..stereo import create_model

        try:
            model = create_model(self.cfg.model.name, **{"max_disparity": self.cfg.model.max_disp,
                                                         **self.cfg.model.options})
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"model.name={self.cfg.model.name!r}: {e}") from None
        if self.cfg.model.pretrained:
            load_pretrained(model, self.cfg.model.pretrained)
        return model

    def train_dataset(self) -> Dataset:
        return make_pair_dataset(self.cfg.data, self.cfg.data.train_split)

    def val_dataset(self) -> Dataset | None:
        """The validation split, each pair one way (as ``evaluate`` scores it) even with ``data.both_directions``."""
        if not self.cfg.data.val_split:
            return None
        return make_pair_dataset(dataclasses.replace(self.cfg.data, both_directions=False), self.cfg.data.val_split)

    def augment(self, sample: dict, generator: torch.Generator) -> dict:
        """A random roll along the ring (a rotation of the pair frame about its baseline), when enabled."""
        if not self.cfg.data.ring_shift:
            return sample
        k = int(torch.randint(0, sample["disp"].shape[0], (1,), generator=generator))
        out = dict(sample)
        for key in ("left", "right"):
            out[key] = torch.roll(sample[key], k, dims=-2)
        for key in ("disp", "disp_cassini"):
            out[key] = torch.roll(sample[key], k, dims=0)
        return out

    def loss_terms(self, model: torch.nn.Module, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        outputs = model(batch["left"], batch["right"])
        self.pair_height = int(batch["left"].shape[-2])  # recorded in the exported config
        if isinstance(outputs, torch.Tensor):
            outputs = [outputs]
        if is_iterative(model):
            return sequence_loss_terms(outputs, batch["disp"], self.cfg.model.max_disp, self.cfg.optim.loss_gamma,
                                       self.cfg.optim.relative_loss_floor)
        weights = self.cfg.optim.loss_weights[-len(outputs):]
        return stereo_loss_terms(outputs, batch["disp"], self.cfg.model.max_disp, weights,
                                 self.cfg.optim.relative_loss_floor)

    @torch.no_grad()
    def validate(self, model: torch.nn.Module, dataset: Dataset, device: torch.device) -> dict[str, float]:
        return validate_stereo(model, dataset, device, self.cfg.data.projection, self.cfg.model.max_disp)

    def export(self, model: torch.nn.Module, out: Path) -> Path | None:
        from ..stereo import save_model

        path = Path(out) / "stereo.safetensors"
        config = getattr(model, "module", model).config
        if getattr(self, "pair_height", None):
            config.trained_pair_height = self.pair_height
        save_model(model, path)
        return path


#: the Cassini columns MCPDepth's cylindrical test scores, of a 512-column Deep360 image (``dispMap[:, 93:419]``)
REFERENCE_COLUMNS = (93, 419, 512)


def reference_columns(cas_width: int) -> torch.Tensor:
    """``(W_cas,)`` bool: :data:`REFERENCE_COLUMNS` scaled to ``cas_width`` (the reference's fixed crop; the
    project's own :func:`central_columns` also keeps columns 92 and 419, whose centres the cylinder covers)."""
    lo, hi, width = REFERENCE_COLUMNS
    cols = torch.arange(cas_width)
    return (cols >= round(lo * cas_width / width)) & (cols < round(hi * cas_width / width))


@torch.no_grad()
def validate_stereo(model: torch.nn.Module, dataset: Dataset, device: torch.device, projection: str,
                    max_disp: float, limit: int = 0, columns: str = "central") -> dict[str, float]:
    """The paper's disparity metrics (Cassini domain, central columns), averaged over the items of ``dataset``.

    ``columns`` (cylindrical pairs only): ``"central"``, the Cassini columns the cylinder covers
    (:func:`central_columns`), or ``"reference"``, MCPDepth's test script's fixed crop (:func:`reference_columns`).
    """
    was_training = model.training
    model.eval()
    rows = []
    n = len(dataset) if not limit else min(limit, len(dataset))
    for i in range(n):
        s = dataset[i]
        out = model(s["left"][None].to(device), s["right"][None].to(device))
        disp = out[0] if isinstance(out, (tuple, list)) else out
        gt = s["disp_cassini"].to(device)
        pred = to_cassini(disp.float(), projection, gt.shape[-1])[0]
        mask = None
        if projection == "cylindrical":
            cyl = target_projection("cylindrical", disp.shape[-2], disp.shape[-1])
            keep = reference_columns(gt.shape[-1]) if columns == "reference" else central_columns(gt.shape[-1], cyl)
            mask = keep.to(device)[None, :].expand_as(gt)
        rows.append(disparity_metrics(pred, gt, max_disparity=max_disp, mask=mask))
    model.train(was_training)
    return {k: v for k, v in mean_metrics(rows).items() if k != "n"}


def load_pretrained(model: torch.nn.Module, path: str | Path) -> None:
    """Initialize from a PSMNet checkpoint (``.tar``/``.pth``, read with ``weights_only=True``) or our safetensors."""
    path = Path(path)
    if not path.is_file():
        raise InputError("pretrained weights not found", str(path))
    if path.suffix == ".safetensors":
        from .checkpoint import load_model_state

        missing, unexpected = model.load_state_dict(load_model_state(path), strict=False)
        if not set(model.state_dict()) - set(missing):
            raise InputError("no tensor of the file matches the model", str(path))
        return
    from ..stereo import load_reference_checkpoint

    load_reference_checkpoint(model, path)
