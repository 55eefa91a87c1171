"""The fusion stage's training losses: MODE's scale-invariant log loss (the paper's), and a log-L1 loss (~AbsRel)."""

from __future__ import annotations

import torch


def silog_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None,
               variance_focus: float = 0.5) -> torch.Tensor:
    """``mean(g²) - variance_focus · mean(g)²`` with ``g = log pred - log target`` over the valid pixels.

    Args:
        pred: predicted range (m), any shape, > 0 (FusionNet's sigmoid output is).
        target: ground-truth range of the same shape; pixels with ``target <= 0`` or non-finite are ignored.
        mask: optional boolean mask of the same shape (e.g. ``target <= max_depth``).
        variance_focus: 0.5 as in the paper; 1 gives the pure scale-invariant loss, 0 the log-MSE.

    Returns:
        a scalar tensor; 0 (still attached to ``pred``'s graph) when no pixel is valid. The loss is
        non-negative for ``variance_focus <= 1`` (it is ``var(g) + (1 - variance_focus) mean(g)²``).
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} differ in shape")
    g = _log_ratio(pred, target, mask)
    if g is None:
        return pred.sum() * 0.0
    return (g * g).mean() - variance_focus * g.mean() ** 2


def log_l1_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """``mean |log pred - log target|`` over the valid pixels (as :func:`silog_loss`); ~AbsRel for small errors."""
    g = _log_ratio(pred, target, mask)
    if g is None:
        return pred.sum() * 0.0
    return g.abs().mean()


def _log_ratio(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor | None:
    """``log pred - log target`` on the pixels where both are finite and > 0 (and ``mask``); None if there is none."""
    valid = torch.isfinite(target) & (target > 0) & torch.isfinite(pred) & (pred > 0)
    if mask is not None:
        valid = valid & mask.bool()
    if not bool(valid.any()):
        return None
    return torch.log(pred[valid]) - torch.log(target[valid])
