"""The stage-1 contract: a matcher turns a rectified pair into disparity and confidence.

Every backend (the classical :class:`~mcpdepth.matching.sgbm.SGBMMatcher`, the stereo network, the
ONNX export) implements :class:`Matcher`, so the pipeline does not care which one runs.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class Matcher(Protocol):
    """Stage 1 of the method on cylindrical pair images.

    ``match(left, right, max_disparity)`` takes ``(B, 3, H, W)`` float images in [0, 1] (H is the
    360° ring, columns increase toward the right camera) and returns ``(disparity, confidence)``,
    each ``(B, H, W)`` float32 on the inputs' device: disparity in pixels (>= 0; a point at column u
    in L is at u - d in R; 0 = no match) and confidence in [0, 1] (0 where there is no match).
    ``max_disparity`` is the largest disparity the caller cares about; a backend may search further.
    ``dense`` (optional, default False) says the backend gives a disparity for every pixel, which changes
    the pipeline's fusion defaults. ``disparity_precision(pair_height)`` (optional) is the backend's
    sub-pixel precision in pixels of ``pair_height``-row pairs (default :data:`DISPARITY_PRECISION`); the
    pipeline drops disparities too small to be resolved at it (:func:`min_resolvable_disparity`).
    ``takes_columns`` (optional, default False) says ``match`` also takes ``columns=(start, stop)``, the left
    columns the caller keeps (the pipeline crops its widened pairs), and may leave the others unmatched.
    ``concurrent`` (optional, default False) says ``match`` may run in several threads at once and leaves
    cores idle while it does (the pipeline then matches two pairs at a time, :func:`mcpdepth.pipeline.pair_threads`).
    """

    name: str

    def match(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float) -> tuple[torch.Tensor, torch.Tensor]:
        ...


def disparity_search_range(baseline: float, radius: float, min_depth: float = 0.3, multiple: int = 16) -> int:
    """Disparities (pixels, a multiple of ``multiple``) that reach ``min_depth`` meters: ``ceil(R B / min_depth)``.

    ``R B / rho`` is the cylindrical disparity of a point at distance ``rho`` from the baseline line, so
    this range sees every point at least ``min_depth`` from the baseline.
    """
    if not (baseline > 0 and radius > 0 and min_depth > 0):
        raise ValueError(f"baseline, radius and min_depth must be positive, got {baseline}, {radius}, {min_depth}")
    d = radius * baseline / min_depth
    return max(multiple, int(math.ceil(d / multiple)) * multiple)


#: disparity precision (px at the pair size matched) of a backend that states none: SGBM's per-pair Cassini
#: disparity MAE on the clean demo scenes is 0.25-0.37 px (README), so a quarter pixel is its sub-pixel floor
DISPARITY_PRECISION = 0.25


def min_resolvable_disparity(matcher, pair_height: int, max_range_error: float = 0.25) -> float:
    """Smallest disparity (px of ``pair_height``-row pairs) whose range ``matcher`` resolves to ``max_range_error``.

    Cylindrical range goes as ``1 / d`` (``rho = R B / d``), so a disparity error ``s`` moves the range by
    ``s / d`` of itself: ranges of ``d < s / max_range_error`` are not measurements (a near-zero disparity
    is kilometres away) and the pipeline leaves them unknown. The farthest range kept is then
    ``R B max_range_error / s`` from the baseline line: set by the baseline and the precision.
    """
    if not max_range_error > 0:
        return 0.0
    precision = getattr(matcher, "disparity_precision", None)
    s = float(precision(pair_height)) if callable(precision) else DISPARITY_PRECISION
    return s / max_range_error
