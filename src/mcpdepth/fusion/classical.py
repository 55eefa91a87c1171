"""Training-free fusion of any number of aligned range maps: the nearest well-supported surface, robustly.

At every pixel each aligned pair gives a candidate range ``r_i`` with confidence ``c_i`` (0 = none).
Candidates *agree* when they differ by at most ``rel_tolerance`` of the smaller one; a candidate's
*support* is the confidence summed over the candidates that agree with it (itself included).

- The anchor is the nearest candidate whose support reaches ``min_support``: along the reference ray the
  visible surface is the first one, and a pair that sees a farther surface there (because the near one is
  hidden from it) must not outvote it. When no candidate is supported enough, the best-supported one is
  the anchor.
- The fused range is the confidence-weighted median of the candidates that agree with the anchor; with
  ``precision`` (e.g. the squared baseline of each pair: a pair's range noise at a given range goes as
  ``1 / B``) the weights are ``c_i * precision_i``, so a short baseline does not pull a long one's
  estimate toward its noise. Precision only weighs the median; support and confidence do not use it.
- The fused confidence is ``S / (S + W_near) · (1 - Π (1 - c_j))``: ``S`` the anchor's support, ``W_near`` the
  confidence of nearer candidates that disagree (they claim the ray is blocked before the anchor), and the
  product over the agreeing candidates (the chance that at least one of them is right). Farther
  disagreeing candidates are consistent with occlusion and do not lower it. One candidate of confidence
  c gives c; pixels with no candidate give range 0 and confidence 0.

Vectorized over pairs and pixels (an ``N x N`` agreement tensor per pixel; N is the number of pairs).
"""

from __future__ import annotations

import torch

#: weight given to a candidate of confidence 0, so that such a candidate still counts (weakly)
MIN_WEIGHT = 1e-6


def fuse_classical(ranges: torch.Tensor, confidences: torch.Tensor, rel_tolerance: float = 0.05,
                   min_support: float = 1.0, precision: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Fuse aligned range maps ``(B, N, H, W)`` (m, 0 = none) and their confidences ``(B, N, H, W)`` in [0, 1].

    Args:
        rel_tolerance: relative range difference within which two candidates agree (0.05 = 5 %).
        min_support: summed confidence a candidate needs to be preferred for being nearest (1.0: one fully
            confident pair, or two fairly confident ones).
        precision: optional relative precision of the candidates (> 0), broadcastable to ``(B, N, H, W)``
            or one value per map ``(N,)``; weighs the median only (None: all equal).

    Returns:
        range ``(B, H, W)`` in meters (0 where no pair gives a candidate) and confidence ``(B, H, W)`` in [0, 1].
    """
    if ranges.ndim != 4 or ranges.shape != confidences.shape:
        raise ValueError(f"ranges {tuple(ranges.shape)} and confidences {tuple(confidences.shape)} must both be (B, N, H, W)")
    r = ranges if ranges.is_floating_point() else ranges.float()
    valid = torch.isfinite(r) & (r > 0)
    # float 0/1 masks and products instead of ``where``, and ``min``/``max`` with indices instead of
    # ``argmin``/``argmax`` along the pair axis: both run several times faster on CPU
    vf = valid.to(r.dtype)
    r = torch.nan_to_num(r, nan=0.0, posinf=0.0, neginf=0.0) * vf
    c = confidences.to(r.dtype).nan_to_num(0.0).clamp(0, 1) * vf
    w = c.clamp_min(MIN_WEIGHT) * vf

    ri, rj = r[:, :, None], r[:, None, :]  # (B, N, 1, H, W) against (B, 1, N, H, W)
    agree = valid[:, :, None] & valid[:, None, :] & ((ri - rj).abs() <= rel_tolerance * torch.minimum(ri, rj))
    support = (agree * w[:, None]).sum(2)  # (B, N, H, W)

    ok = valid & (support >= min_support)
    nearest_ok = torch.where(ok, r, torch.inf).min(1, keepdim=True).indices
    has_ok = ok.any(1, keepdim=True)
    # fallback: the best-supported candidate (nearest among ties, via a tiny range penalty)
    best = torch.where(valid, support - 1e-9 * r, -1.0).max(1, keepdim=True).indices
    anchor = torch.where(has_ok, nearest_ok, best)  # (B, 1, H, W)

    members = agree.gather(1, anchor[:, :, None].expand(-1, 1, r.shape[1], -1, -1))[:, 0]  # (B, N, H, W)
    mf = members.to(r.dtype)
    w_med = w
    if precision is not None:
        prec = torch.as_tensor(precision, dtype=r.dtype, device=r.device)
        if prec.ndim == 1:
            prec = prec.reshape(1, -1, 1, 1)
        w_med = w * prec.clamp_min(MIN_WEIGHT)
    w_m = w_med * mf
    order = torch.where(members, r, torch.inf).argsort(1)
    r_sorted, w_sorted = r.gather(1, order), w_m.gather(1, order)
    cum = w_sorted.cumsum(1)
    total = cum[:, -1:]
    median_idx = (cum < 0.5 * total).sum(1, keepdim=True).clamp(max=r.shape[1] - 1)
    fused = r_sorted.gather(1, median_idx)[:, 0]

    r_anchor = r.gather(1, anchor)
    s_anchor = support.gather(1, anchor)[:, 0]
    w_near = (w * (vf - mf) * (r < r_anchor)).sum(1)  # members are valid: vf - mf marks the others
    agreement = s_anchor / (s_anchor + w_near).clamp_min(MIN_WEIGHT)
    quality = 1 - (1 - c * mf).prod(1)
    any_valid = valid.any(1).to(r.dtype)
    return fused * any_valid, (agreement * quality).clamp(0, 1) * any_valid
