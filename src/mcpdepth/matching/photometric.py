"""Photometric alignment of a rectified pair before matching: one camera's tones mapped onto the other's.

Two real cameras differ in exposure, white balance and tone curve. A matcher's cost (SGBM's
Birchfield-Tomasi on Sobel-filtered intensities, a network's features) compares intensities, so a gain of
1.2 between the cameras shifts every cost; on a plain wall, whose only signal is its shading, that is
enough to lose the match. The two images of a pair see nearly the same scene, so their histograms agree
up to the cameras' tone differences: :func:`match_histograms` maps the right image's channels onto the
left's through the monotone map that equalizes their cumulative histograms. It corrects any monotone
per-channel difference (gain, offset, gamma, white balance) and leaves identical cameras as they are.
"""

from __future__ import annotations

import numpy as np

__all__ = ["histogram_lut", "match_histograms"]


def histogram_lut(source: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The monotone 256-entry uint8 lookup table taking the values ``source`` to those of ``reference``.

    ``source`` and ``reference`` are 1-D uint8 samples (any lengths >= 1). Each source level goes to the
    reference level at the same mid-rank of the cumulative histograms (linearly interpolated), so a level
    shared by many pixels maps to the middle of the range they occupy. Levels the source does not have are
    interpolated between their neighbours, and the map is non-decreasing.
    """
    source, reference = np.asarray(source).ravel(), np.asarray(reference).ravel()
    if source.dtype != np.uint8 or reference.dtype != np.uint8:
        raise TypeError(f"histogram_lut takes uint8 samples, got {source.dtype} and {reference.dtype}")
    if source.size == 0 or reference.size == 0:
        raise ValueError("histogram_lut needs at least one sample of each image")

    def mid_ranks(values):
        h = np.bincount(values, minlength=256).astype(np.float64)
        return (np.cumsum(h) - h / 2) / h.sum(), h > 0

    rank_s, _ = mid_ranks(source)
    rank_r, present = mid_ranks(reference)
    # the reference's levels as a function of rank, from the levels it has (np.interp needs increasing x)
    lut = np.interp(rank_s, rank_r[present], np.arange(256)[present])
    return np.clip(np.rint(lut), 0, 255).astype(np.uint8)


def match_histograms(source: np.ndarray, reference: np.ndarray, source_mask: np.ndarray | None = None,
                     reference_mask: np.ndarray | None = None, min_pixels: int = 256) -> np.ndarray:
    """``source`` ``(H, W[, C])`` uint8 with each channel's tones mapped onto ``reference``'s (same channels).

    The histograms are taken over the masked pixels (``(H, W)`` bool, e.g. where a fisheye sees; default
    all); the map is applied to the whole image. With fewer than ``min_pixels`` masked pixels in either
    image the source is returned unchanged. The images may differ in size.
    """
    source, reference = np.asarray(source), np.asarray(reference)
    if source.dtype != np.uint8 or reference.dtype != np.uint8:
        raise TypeError(f"match_histograms takes uint8 images, got {source.dtype} and {reference.dtype}")
    if source.ndim != reference.ndim or (source.ndim == 3 and source.shape[2] != reference.shape[2]):
        raise ValueError(f"images must have the same channels, got {source.shape} and {reference.shape}")
    ms = np.ones(source.shape[:2], bool) if source_mask is None else np.asarray(source_mask, bool)
    mr = np.ones(reference.shape[:2], bool) if reference_mask is None else np.asarray(reference_mask, bool)
    if ms.shape != source.shape[:2] or mr.shape != reference.shape[:2]:
        raise ValueError(f"masks must be the images' (H, W): {ms.shape} vs {source.shape[:2]}, "
                         f"{mr.shape} vs {reference.shape[:2]}")
    if ms.sum() < min_pixels or mr.sum() < min_pixels:
        return source.copy()
    if source.ndim == 2:
        return histogram_lut(source[ms], reference[mr])[source]
    out = np.empty_like(source)
    for c in range(source.shape[2]):
        out[..., c] = histogram_lut(source[..., c][ms], reference[..., c][mr])[source[..., c]]
    return out
