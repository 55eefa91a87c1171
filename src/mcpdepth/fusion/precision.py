"""How precisely a pair's disparity fixes a candidate range: per-pixel weights of the fused median.

A pair measures the cylindrical disparity ``d = R B / rho`` of a point (``rho``: its distance from the
baseline line, ``R``: the pair's cylinder radius) with roughly constant pixel noise ``s_d``, so
``s_rho = rho^2 s_d / (R B)``. Along the reference ray the candidate range ``r`` changes ``rho`` at the rate
``|ray . n|`` (``n``: the unit vector from the axis to the point), so ``s_r = rho^2 s_d / (R B |ray . n|)``.
The precision ``1 / s_r^2`` is ``(B |ray . n| / rho^2)^2`` times ``(R / s_d)^2``, a factor all pairs of one
prediction share (same pair height) and which cancels in a weighted median. Near points and long
baselines weigh most, as the relative range error is the relative disparity error.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from ..geometry.base import Projection, cached_rays
from ..rig import Camera, StereoPair

__all__ = ["range_precision", "relative_precision"]


def range_precision(ranges: torch.Tensor, pairs: Sequence[StereoPair], reference: Camera,
                    grid: Projection) -> torch.Tensor:
    """Relative precision ``(B |ray . n| / rho^2)^2`` (m^-2) of each pair's candidate ranges in the reference ``grid``.

    Args:
        ranges: ``(N, H, W)`` candidate ranges (m, 0 = none) along the rays of ``grid`` (the reference
            camera's frame), one map per pair, e.g. :func:`~mcpdepth.fusion.splat.splat_pair`'s outputs.
        pairs: the ``N`` pairs that measured them; ``reference``: the camera whose frame ``grid`` is in.

    Returns:
        ``(N, H, W)`` precision in ``ranges``' dtype and device; 0 where there is no candidate.
    """
    if ranges.dim() != 3 or ranges.shape[0] != len(pairs):
        raise ValueError(f"ranges {tuple(ranges.shape)} must be (N, H, W) with one map per pair ({len(pairs)})")
    dev, dtype = ranges.device, ranges.dtype
    rays, _ = cached_rays(grid)
    # the grid's rays in the rig frame, shared by every pair
    ray = torch.from_numpy(np.ascontiguousarray(rays @ np.asarray(reference.rotation, np.float64).T)).to(dev)
    center = torch.tensor(np.asarray(reference.position, np.float64), device=dev)
    out = []
    for pair, r in zip(pairs, ranges.to(torch.float64)):
        left = torch.tensor(np.asarray(pair.left.position, np.float64), device=dev)
        axis = (torch.tensor(np.asarray(pair.right.position, np.float64), device=dev) - left) / pair.baseline
        v = ray * r[..., None] + (center - left)
        radial = v - (v @ axis)[..., None] * axis
        rho = radial.norm(dim=-1).clamp_min(1e-9)
        rate = (ray * radial).sum(-1).abs() / rho
        precision = (pair.baseline * rate / rho.square()).square()
        out.append(torch.where(r > 0, precision, torch.zeros_like(precision)))
    return torch.stack(out).to(dtype)


def relative_precision(ranges: torch.Tensor, pairs: Sequence[StereoPair], reference: Camera,
                       grid: Projection) -> torch.Tensor:
    """Each candidate's :func:`range_precision` over the best at its pixel: ``(N, H, W)`` in [0, 1].

    0 where a pair gives no candidate; what the dense matchers' fused median and the "select" fusion head weigh.
    """
    precision = range_precision(ranges, list(pairs), reference, grid)
    return precision / precision.amax(0, keepdim=True).clamp_min(1e-30)
