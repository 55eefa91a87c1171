"""Soft-argmin disparity regression and the three-hypothesis confidence, at full resolution, in tiles.

PSMNet up-samples the score volume ``(B, D, h, w)`` (1/4 resolution) trilinearly to
``(B, max_disp, H, W)``, takes a softmax over disparity and the expectation. The full volume is large
(272 x 1024 x 512 floats = 570 MB for Deep360), so this module computes the same numbers one band of
output rows at a time: the up-sampling is separable and each output row needs only two score rows.

Interpolation: disparity and W as the reference (``align_corners=True``); along H (the ring) either
the same (plain) or periodic (``circular=True``: output row ``r`` at score row ``(r + 0.5) h / H - 0.5``
modulo ``h``), which keeps the regression equivariant to rolls along the ring.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from .ring import upsample_linear

#: lowest logit (relative to the peak) whose exp is still a normal float32
EXP_FLOOR = -87.0


def confidence_from_probabilities(prob: torch.Tensor, disparity: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """Sum of the probabilities of the three hypotheses nearest to the estimate.

    The window is ``round(d) - 1 .. round(d) + 1`` moved inside ``[0, N-1]`` at the ends (so it always
    covers three distinct hypotheses: no double counting).

    Args:
        prob: probabilities over ``N >= 3`` hypotheses along ``dim``.
        disparity: the estimate, ``prob``'s shape without ``dim``, in hypothesis units.

    Returns:
        confidence in [0, 1], shape of ``disparity``.
    """
    n = int(prob.shape[dim])
    center = torch.round(disparity).clamp(1, n - 2).long().unsqueeze(dim)
    offsets = torch.arange(-1, 2, device=prob.device).view([3 if i == (dim % prob.dim()) else 1
                                                           for i in range(prob.dim())])
    return torch.gather(prob, dim, center + offsets).sum(dim)


def regress_disparity(score: torch.Tensor, max_disparity: int, height: int, width: int, circular: bool = False,
                      tile_rows: int = 32, with_confidence: bool = True
                      ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Up-sample scores, softmax over disparity, expectation (and confidence), band by band.

    Args:
        score: ``(B, D, h, w)`` logits over disparity levels at the cost-volume resolution.
        max_disparity: hypotheses ``0 .. max_disparity - 1`` at full resolution (input pixels).
        height, width: output size ``H x W``.
        circular: H is periodic (see module docstring).
        tile_rows: output rows per band; the result does not depend on it.
        with_confidence: also return the confidence.

    Returns:
        disparity ``(B, H, W)`` in input pixels (float32) and confidence ``(B, H, W)`` in [0, 1] (or None).
    """
    score = score.float()  # the softmax runs in fp32 whatever the network's precision
    values = torch.arange(max_disparity, device=score.device, dtype=score.dtype).view(1, 1, -1)
    disps, confs = [], []
    for r0 in range(0, height, tile_rows):
        r1 = min(r0 + tile_rows, height)
        band = upsample_linear(score, height, 2, align_corners=True, circular=circular, start=r0, stop=r1)
        t = r1 - r0
        # (B, D, t, w) -> (B, t, D, w) in channels-last memory (B, D, w, t): bilinear over (disparity, W) is
        # fastest there, and its output (B, max_disp, W, t) has the softmax axis outermost (contiguous rows)
        band = band.permute(0, 1, 3, 2).contiguous().permute(0, 3, 1, 2)
        band = F.interpolate(band, size=(max_disparity, width), mode="bilinear", align_corners=True)
        band = band.permute(0, 2, 3, 1)                                  # (B, max_disp, W, t), contiguous
        # softmax by hand: exp once, normalize the sums only; in place on the band (the largest tensor here)
        # unless autograd needs it
        # logits more than 87 below the peak are clamped there: their exp (< 1.2e-38, below float32's
        # normal range) cannot change a sum that is >= 1, but the CPU's exp takes ~10x longer on them
        peak = band.amax(dim=1, keepdim=True)
        band = (band - peak).clamp(min=EXP_FLOOR).exp() if band.requires_grad else band.sub_(peak).clamp_(min=EXP_FLOOR).exp_()
        total = band.sum(dim=1)                                          # (B, W, t)
        # expectation as one GEMV over the disparity axis (-1: the batch stays dynamic in an exported graph)
        disp = torch.matmul(values, band.reshape(-1, max_disparity, width * t)).view(-1, width, t) / total
        disps.append(disp.transpose(1, 2))
        if with_confidence:
            confs.append((confidence_from_probabilities(band, disp, dim=1) / total).transpose(1, 2))
    disparity = torch.cat(disps, dim=1)
    return disparity, (torch.cat(confs, dim=1) if with_confidence else None)
