"""Training-free stage 1: OpenCV's semi-global block matching on cylindrical pair images.

The paper's point is that cylindrical pairs keep the perspective disparity (``d = R B / rho``), so a
perspective matcher works on them unchanged. Three things make it work on a 360° pair:

- the ring axis (rows) is padded circularly before matching, so SGBM's vertical and diagonal cost
  paths run across the seam and the first and last rows match as well as the middle ones;
- the disparity SGBM returns (1/16 px, but biased toward integers, "pixel locking") is refined by a
  few Lucas-Kanade steps along the epipolar rows on the bilinearly warped right image;
- a smooth confidence in [0, 1] is the product of a left-right consistency term (matching R -> L by
  flipping both images), a texture term (horizontal gradient energy: SGBM guesses on flat regions)
  and a photometric term (the residual after refinement);
- SGBM's cost grows with the number of disparities, so a search beyond ``fine_disparities`` runs at full
  resolution up to that limit and at half resolution over the whole range (a quarter of the pixels and
  half the disparities: about 1/8 of the cost per disparity). A point nearer than the full-resolution
  reach has no right answer there, and SGBM then returns some wrong, often confident, match: the
  half-resolution pass says where that is (its disparity lies beyond the reach, or disagrees), and gives
  the answer there instead. Matches within ``limit_guard`` px of a pass's search limit are dropped: a
  disparity that piles up at the limit is usually a point beyond it;
- a caller that keeps only some columns (the pipeline crops its widened pairs) says which, and SGBM runs
  only on the columns those and their left-right check need, plus some context.

Everything is vectorized per image (OpenCV and numpy); there is no loop over pixels or disparities.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import torch

from .base import disparity_search_range

__all__ = ["SGBMConfig", "SGBMMatcher", "sgbm_disparity", "lr_discrepancy", "refine_subpixel",
           "texture_strength", "window_ncc", "ncc_weight", "disparity_search_range"]

#: what a consistent match at disparity 0 is returned as (px): half SGBM's 1/16 px step, below any resolvable range
ZERO_DISPARITY = 1.0 / 32.0

_MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "hh": cv2.STEREO_SGBM_MODE_HH,
          "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "hh4": cv2.STEREO_SGBM_MODE_HH4}


@dataclass(frozen=True)
class SGBMConfig:
    """Parameters of :class:`SGBMMatcher` (gray levels are 0..255; lengths in pixels)."""

    block_size: int = 5
    #: SGBM smoothness penalties, multiplied by ``block_size**2``
    p1: int = 8
    p2: int = 48
    uniqueness_ratio: int = 5
    speckle_window: int = 100
    #: maximum disparity change inside a speckle component (pixels)
    speckle_range: int = 2
    pre_filter_cap: int = 31
    mode: Literal["sgbm", "hh", "3way", "hh4"] = "3way"
    #: rows added on each side of the ring (circularly) before matching
    ring_pad: int = 48
    #: Lucas-Kanade refinement: iterations and (odd) window size; 0 iterations keeps SGBM's 1/16 px
    refine_iterations: int = 0
    refine_window: int = 7
    #: Gaussian blur (sigma, px) of the images the refinement and the confidence look at
    refine_blur: float = 0.8
    #: left-right check: discrepancies beyond ``lr_max`` px are rejected; ``lr_scale`` sets the falloff
    lr_max: float = 1.5
    lr_scale: float = 0.6
    #: texture term 1 - exp(-(g / texture_scale)^2), g the RMS horizontal gradient (gray levels / px)
    texture_scale: float = 0.8
    #: the texture term asks for texture on both sides of the pixel along the epipolar line
    #: (:func:`texture_strength`'s ``sides``)
    texture_sides: bool = False
    #: photometric term exp(-(e / photo_scale)^2), e the mean absolute residual (gray levels)
    photo_scale: float = 8.0
    #: correlation term clip((z - ncc_floor) / (1 - ncc_floor), 0, 1), z the zero-mean normalized cross
    #: correlation of the matched windows (``refine_window``); 0 = off. Sensor noise is texture to the
    #: gradient term but does not correlate between two cameras
    ncc_floor: float = 0.0
    #: largest search (px) run at full resolution; a longer one adds a half-resolution pass over it all
    fine_disparities: int = 256
    #: matches within this many px of a pass's search limit are dropped (points beyond it pile up there)
    limit_guard: float = 3.0
    #: a full-resolution match is kept where the half-resolution one differs by at most this (px, full res)
    coarse_tolerance: float = 3.0
    #: radius (full-res px) around a pixel without a coarse answer searched for coarse answers beyond the reach
    coarse_neighbourhood: int = 8


def to_gray(image: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` RGB or ``(H, W)`` uint8 (or float in [0, 1]) -> ``(H, W)`` uint8 gray."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img.astype(np.float32) * 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def _wrap_rows(image: np.ndarray, pad: int) -> np.ndarray:
    """Pad the ring axis circularly (``pad`` rows each side; the ring is the full 360°)."""
    if pad <= 0:
        return image
    reps = -(-pad // image.shape[0])  # a ring shorter than the pad repeats
    ring = np.concatenate([image] * (2 * reps + 1), axis=0)
    start = reps * image.shape[0] - pad
    return np.ascontiguousarray(ring[start:start + image.shape[0] + 2 * pad])


def _box(x: np.ndarray, window: int) -> np.ndarray:
    return cv2.boxFilter(x, cv2.CV_32F, (window, window), borderType=cv2.BORDER_REFLECT)


def _sample_rows(image: np.ndarray, u: np.ndarray, interpolation: int) -> np.ndarray:
    """``image`` sampled at column ``u`` (float32 ``(H, W)``) of each pixel's own row; NaN off the image."""
    h, w = image.shape
    rows = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    out = cv2.remap(image, u.astype(np.float32), np.ascontiguousarray(rows), interpolation,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    inside = (u >= 0) & (u <= w - 1)
    return np.where(inside, out, np.nan).astype(np.float32)


def _disparity_count(n: float) -> int:
    """``n`` disparities rounded up to SGBM's multiple of 16 (at least 16)."""
    return max(16, int(-(-n // 16) * 16))


def sgbm_disparity(left: np.ndarray, right: np.ndarray, num_disparities: int, config: SGBMConfig,
                   front_pad: int | None = None) -> np.ndarray:
    """Raw SGBM disparity of ``left`` (gray uint8 ``(H, W)``) against ``right``: float32 px, NaN = no match.

    ``num_disparities`` is rounded up to a multiple of 16. Rows are matched as given (pad the ring first).
    Left pixels whose match would lie left of the right image still get a (meaningless) disparity.
    ``front_pad``: columns padded in front (default: the rounded ``num_disparities``, so that every column
    is matched); fewer leave the first ``num - front_pad`` columns unmatched (NaN).
    """
    num = _disparity_count(int(num_disparities))
    fill = num if front_pad is None else max(0, min(num, int(front_pad)))
    bs = config.block_size
    cn = 1 if left.ndim == 2 else left.shape[2]
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num, blockSize=bs,
                                 P1=config.p1 * cn * bs * bs, P2=config.p2 * cn * bs * bs,
                                 disp12MaxDiff=-1, preFilterCap=config.pre_filter_cap,
                                 uniquenessRatio=config.uniqueness_ratio,
                                 speckleWindowSize=config.speckle_window, speckleRange=config.speckle_range,
                                 mode=_MODES[config.mode])
    # SGBM leaves the first ``num`` columns unmatched (their full range is not searchable): pad them in
    # front, so that every real column gets a disparity (the LR check rejects matches into the pad)
    if fill:
        pad = ((0, 0), (fill, 0)) + ((0, 0),) * (left.ndim - 2)
        left, right = np.pad(left, pad, mode="edge"), np.pad(right, pad, mode="edge")
    raw = sgbm.compute(left, right)[:, fill:]
    d = raw.astype(np.float32) / 16.0
    return np.where(raw >= 0, d, np.nan).astype(np.float32)


def lr_discrepancy(disp_left: np.ndarray, disp_right: np.ndarray) -> np.ndarray:
    """``|d_L(u) - d_R(u - d_L(u))|`` (px) per left pixel; NaN where either side has no match.

    ``disp_right`` is the right image's disparity (its point at u is at u + d in L); it is sampled at
    the nearest pixel so that disparities are never blended across a depth edge.
    """
    u = np.arange(disp_left.shape[1], dtype=np.float32)[None, :] - np.nan_to_num(disp_left, nan=-1e4)
    d_r = _sample_rows(disp_right, np.rint(u), cv2.INTER_NEAREST)
    return np.abs(disp_left - d_r)


def texture_strength(gray: np.ndarray, window: int, sides: bool = False) -> np.ndarray:
    """RMS horizontal (epipolar) gradient over a ``window`` box, gray levels per pixel, ``(H, W)`` float32.

    ``sides``: the smaller of the RMS over the box's left and right halves (each with the centre column).
    A pixel of a plain surface a few pixels beside a lone edge has the edge in its window, and SGBM gives it
    the edge's disparity: that of the occluding side. Texture on both sides of it says its window matched
    its own surface.
    """
    gx = cv2.Sobel(gray.astype(np.float32), cv2.CV_32F, 1, 0, ksize=1) * 0.5  # central difference
    e = gx * gx
    if not sides:
        return np.sqrt(np.maximum(_box(e, window), 0.0))  # the box sum can round below 0
    r = window // 2
    half = {a: cv2.boxFilter(e, cv2.CV_32F, (r + 1, window), anchor=(a, r), borderType=cv2.BORDER_REFLECT)
            for a in (r, 0)}  # anchor r: columns x - r .. x; anchor 0: x .. x + r
    return np.sqrt(np.maximum(np.minimum(half[r], half[0]), 0.0))


_FLAT_VARIANCE = 0.1  # gray levels squared


def window_ncc(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, window: int) -> np.ndarray:
    """Zero-mean normalized cross-correlation of ``left`` and ``right`` warped by ``disparity`` (``L(u) ~ R(u - d)``).

    ``left``/``right`` float32 gray ``(H, W)``, ``disparity`` px (NaN = none); a ``window`` box around each
    pixel, over its pixels whose match lies inside R. Returns ``(H, W)`` float32 in [-1, 1], NaN where there is
    no disparity, and 0 where either window is flat (no shared signal to correlate).
    """
    cols = np.arange(left.shape[1], dtype=np.float32)[None, :]
    warped = _sample_rows(right, cols - np.nan_to_num(disparity, nan=-1e4), cv2.INTER_CUBIC)
    seen = np.isfinite(warped)
    if not seen.any():
        return np.where(np.isfinite(disparity), 0.0, np.nan).astype(np.float32)
    # centred first: the window moments are differences of large float32 sums otherwise
    r = np.where(seen, warped - np.mean(warped[seen]), 0.0).astype(np.float32)
    l_ = np.where(seen, left - np.mean(left[seen]), 0.0).astype(np.float32)
    n = np.maximum(_box(seen.astype(np.float32), window), 1e-6)
    ml, mr = _box(l_, window) / n, _box(r, window) / n
    vl = _box(l_ * l_, window) / n - ml * ml
    vr = _box(r * r, window) / n - mr * mr
    cov = _box(l_ * r, window) / n - ml * mr
    # a window varying by less than 8-bit quantization (variance 1/12) has no signal to correlate
    flat = (vl < _FLAT_VARIANCE) | (vr < _FLAT_VARIANCE)
    ncc = np.where(flat, 0.0, cov / np.sqrt(np.maximum(vl * vr, 1e-12)))
    return np.where(np.isfinite(disparity), np.clip(ncc, -1.0, 1.0), np.nan).astype(np.float32)


def ncc_weight(ncc: np.ndarray, floor: float) -> np.ndarray:
    """A match's correlation as a confidence factor: ``clip((ncc - floor) / (1 - floor), 0, 1)``, 0 where NaN."""
    if not 0.0 <= floor < 1.0:
        raise ValueError(f"floor must be in [0, 1), got {floor}")
    return np.nan_to_num(np.clip((ncc - floor) / (1.0 - floor), 0.0, 1.0), nan=0.0).astype(np.float32)


def refine_subpixel(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, window: int = 7,
                    iterations: int = 3, max_step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Refine ``disparity`` (px, NaN = none) by Gauss-Newton steps on ``L(u) = R(u - d)`` along the rows.

    ``left``/``right`` are float32 gray ``(H, W)``. Each step warps R bilinearly at ``u - d`` and moves
    ``d`` by ``-sum(g r) / sum(g^2)`` over a ``window`` box (g the warped horizontal gradient of R,
    r = L - R_warped), clipped to ``max_step`` px in total. Returns the refined disparity and the mean
    absolute residual (gray levels) after the last step; both NaN where there was no disparity.
    """
    gx = cv2.Sobel(right, cv2.CV_32F, 1, 0, ksize=1) * 0.5  # central difference
    cols = np.arange(left.shape[1], dtype=np.float32)[None, :]
    d0 = disparity
    d = disparity.copy()
    for _ in range(iterations):
        x = cols - np.nan_to_num(d, nan=-1e4)
        r = left - _sample_rows(right, x, cv2.INTER_CUBIC)
        g = _sample_rows(gx, x, cv2.INTER_CUBIC)
        ok = np.isfinite(r) & np.isfinite(g)
        r, g = np.where(ok, r, 0), np.where(ok, g, 0)
        step = -_box(g * r, window) / (_box(g * g, window) + 1e-3)
        d = np.clip(d + step, d0 - max_step, d0 + max_step)
    x = cols - np.nan_to_num(d, nan=-1e4)
    res = np.abs(left - _sample_rows(right, x, cv2.INTER_CUBIC))
    seen = np.isfinite(res)
    # mean over the window's pixels that have a match (holes must not inflate their neighbours' residual)
    res = _box(np.where(seen, res, 0), window) / np.maximum(_box(seen.astype(np.float32), window), 1e-6)
    return d.astype(np.float32), np.where(np.isfinite(d), res, np.nan).astype(np.float32)


def _channels_last(images: torch.Tensor) -> np.ndarray:
    return images.detach().float().permute(0, 2, 3, 1).cpu().numpy()


class SGBMMatcher:
    """The classical :class:`~mcpdepth.matching.base.Matcher`: SGBM with a circular ring and LR confidence.

    It needs no weights and runs on the CPU whatever the inputs' device (results return to it).
    """

    name = "sgbm"
    #: the left-right check leaves holes (see ``pipeline.FUSION_DEFAULTS``)
    dense = False

    def __init__(self, config: SGBMConfig | None = None):
        self.config = config or SGBMConfig()

    #: ``match`` takes ``columns``: it matches only what the left columns kept need (see :func:`_match_level`)
    takes_columns = True
    #: ``match`` may run in several threads at once (it holds no state; OpenCV and numpy release the GIL)
    concurrent = True

    def match(self, left: torch.Tensor, right: torch.Tensor, max_disparity: float,
              columns: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 3, H, W)`` float images in [0, 1] -> disparity, confidence ``(B, H, W)`` float32.

        ``columns=(start, stop)``: only the left columns ``start:stop`` are wanted; the others may come back
        unmatched (0), and SGBM runs only on the columns those need (the pipeline's pairs are widened by a
        matching margin on both sides that is cropped afterwards).
        """
        if left.shape != right.shape or left.ndim != 4:
            raise ValueError(f"left and right must both be (B, C, H, W), got {tuple(left.shape)} and {tuple(right.shape)}")
        outs = [self.match_numpy(a, b, max_disparity, columns)
                for a, b in zip(_channels_last(left), _channels_last(right))]
        disp = torch.from_numpy(np.stack([o[0] for o in outs])).to(left.device)
        conf = torch.from_numpy(np.stack([o[1] for o in outs])).to(left.device)
        return disp, conf

    def match_numpy(self, left: np.ndarray, right: np.ndarray, max_disparity: float,
                    columns: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One pair: ``(H, W, 3)`` or ``(H, W)`` images (uint8, or float in [0, 1]) -> float32 ``(H, W)`` maps.

        Disparity in pixels (0 = no match), confidence in [0, 1] (0 = no match); ``columns`` as in :meth:`match`.
        """
        c = self.config
        gl, gr = to_gray(left), to_gray(right)
        columns = _checked_columns(columns, gl.shape[1])
        num = _disparity_count(float(max_disparity))
        fine = max(16, int(c.fine_disparities) // 16 * 16)
        if num <= fine or min(gl.shape) < 32:
            return _match_level(gl, gr, num, c, min(c.ring_pad, gl.shape[0]), columns)
        d_f, c_f = _match_level(gl, gr, fine, c, min(c.ring_pad, gl.shape[0]), columns)
        d_c, c_c = _coarse_match(gl, gr, num, c, columns)
        # the levels are combined on their real matches; a zero-disparity one fills in only where neither has one
        zero_f, zero_c = d_f == ZERO_DISPARITY, d_c == ZERO_DISPARITY
        d_f, d_c = np.where(zero_f, 0.0, d_f), np.where(zero_c, 0.0, d_c)
        reach = fine - c.limit_guard
        # beyond the full-resolution reach only the coarse pass can be right; within it the fine match is
        # kept unless the coarse pass, where it has an answer, contradicts it
        beyond = (d_c > 0) & (d_c >= reach)
        # where the coarse pass has no answer, a nearby coarse answer beyond the reach makes the fine one
        # suspect (the fine search had no right answer to find there)
        k = 2 * int(c.coarse_neighbourhood) + 1
        near_beyond = cv2.dilate(d_c, np.ones((k, k), np.uint8)) >= reach
        agrees = np.where(d_c > 0, np.abs(d_f - d_c) <= c.coarse_tolerance, ~near_beyond)
        use_fine = (d_f > 0) & ~beyond & agrees
        use_coarse = beyond | ((d_f <= 0) & (d_c > 0))
        disp = np.where(use_fine, d_f, np.where(use_coarse, d_c, 0.0)).astype(np.float32)
        conf = np.where(use_fine, c_f, np.where(use_coarse, c_c, 0.0)).astype(np.float32)
        none = disp <= 0
        disp = np.where(none & (zero_f | zero_c), ZERO_DISPARITY, disp).astype(np.float32)
        conf = np.where(none & zero_f, c_f, np.where(none & zero_c, c_c, conf)).astype(np.float32)
        return disp, conf


#: columns (px) matched on each side of the wanted ones (``columns``): SGBM's horizontal cost paths carry a
#: disparity far along plain rows, and with less context the results on plain surfaces drift (measured at 64
#: and 128 in docs/results.md section s)
COLUMN_CONTEXT = 128


def _checked_columns(columns: tuple[int, int] | None, width: int) -> tuple[int, int] | None:
    if columns is None:
        return None
    start, stop = int(columns[0]), int(columns[1])
    if not 0 <= start < stop <= width:
        raise ValueError(f"columns must satisfy 0 <= start < stop <= {width}, got {columns}")
    return None if (start, stop) == (0, width) else (start, stop)


def _sgbm_columns(gl: np.ndarray, gr: np.ndarray, num: int, c: SGBMConfig, columns: tuple[int, int] | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Raw left and right SGBM disparities (the right one by mirroring), NaN where not matched.

    With ``columns=(a, b)`` only what the left columns ``a:b`` and their left-right check need is matched:
    the left image over ``a - num .. b`` (each left column's candidates lie up to ``num`` px to its left in
    R), the right one over ``a - num .. b + num`` (the right columns those matches land on, with their own
    candidates up to ``num`` px to their right in L); both with :data:`COLUMN_CONTEXT` more on each side.
    The pipeline widens each pair by its search range on both sides, so most of the rest is margin that
    nothing kept needs (the time saved and the effect on the results: docs/results.md section s).
    """
    w = gl.shape[1]
    if columns is None:
        return (sgbm_disparity(gl, gr, num, c),
                np.ascontiguousarray(sgbm_disparity(gr[:, ::-1], gl[:, ::-1], num, c)[:, ::-1]))
    num = _disparity_count(int(num))  # as sgbm_disparity rounds it: the pads below depend on it
    a, b = columns
    d_l = np.full(gl.shape, np.nan, np.float32)
    d_r = np.full(gl.shape, np.nan, np.float32)
    # the real columns in front of the first one needed stand in for SGBM's front pad (which only the
    # image's own edge needs)
    first = max(0, a - COLUMN_CONTEXT)
    s0, e0 = max(0, first - num), min(w, b + COLUMN_CONTEXT)
    d_l[:, s0:e0] = sgbm_disparity(np.ascontiguousarray(gl[:, s0:e0]), np.ascontiguousarray(gr[:, s0:e0]), num, c,
                                   front_pad=num - (first - s0))
    last = min(w, b + COLUMN_CONTEXT)  # mirrored, the right image is matched from its right end
    s1, e1 = max(0, a - num - COLUMN_CONTEXT), min(w, last + num)
    mirrored = sgbm_disparity(np.ascontiguousarray(gr[:, s1:e1][:, ::-1]), np.ascontiguousarray(gl[:, s1:e1][:, ::-1]),
                              num, c, front_pad=num - (e1 - last))
    d_r[:, s1:e1] = mirrored[:, ::-1]
    return d_l, d_r


def _match_level(gl: np.ndarray, gr: np.ndarray, num: int, c: SGBMConfig, pad: int,
                 columns: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SGBM with LR check, optional refinement and confidence on gray uint8 ``(H, W)``; ``num`` disparities.

    ``columns=(a, b)``: only the left columns ``a:b`` are wanted (:func:`_sgbm_columns`); the rest may be 0.
    """
    h = gl.shape[0]
    gl, gr = _wrap_rows(gl, pad), _wrap_rows(gr, pad)
    d_l, d_r = _sgbm_columns(gl, gr, num, c, columns)
    e_lr = lr_discrepancy(d_l, d_r)
    keep = np.isfinite(e_lr) & (e_lr <= c.lr_max) & (d_l < num - c.limit_guard)
    d_l = np.where(keep, d_l, np.nan)

    fl, fr = gl.astype(np.float32), gr.astype(np.float32)
    if c.refine_blur > 0:
        fl = cv2.GaussianBlur(fl, (0, 0), c.refine_blur)
        fr = cv2.GaussianBlur(fr, (0, 0), c.refine_blur)
    if c.refine_iterations > 0:
        d_l, res = refine_subpixel(fl, fr, d_l, c.refine_window, c.refine_iterations)
    else:
        _, res = refine_subpixel(fl, fr, d_l, c.refine_window, 0)
    tex = texture_strength(fl, c.refine_window, c.texture_sides)
    conf = (np.exp(-np.square(e_lr / c.lr_scale)) * (1.0 - np.exp(-np.square(tex / c.texture_scale)))
            * np.exp(-np.square(res / c.photo_scale)))
    if c.ncc_floor > 0:
        conf = conf * ncc_weight(window_ncc(fl, fr, d_l, c.refine_window), c.ncc_floor)
    # a consistent match at disparity 0 is a point too far to resolve (the sky), not a failure: it is returned
    # as ZERO_DISPARITY (0 means no match), for the pipeline's far evidence (:mod:`mcpdepth.fusion.far`)
    ok = np.isfinite(d_l) & (d_l >= 0) & np.isfinite(conf)
    disp = np.where(ok, np.maximum(d_l, ZERO_DISPARITY), 0.0)[pad:pad + h].astype(np.float32)
    conf = np.clip(np.where(ok, conf, 0.0), 0.0, 1.0)[pad:pad + h].astype(np.float32)
    return disp, conf


def _coarse_match(gl: np.ndarray, gr: np.ndarray, num: int, c: SGBMConfig, columns: tuple[int, int] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_match_level` at half resolution over ``num`` (full-resolution) px, back at full size (px).

    Halving maps a full-resolution column ``u`` to ``(u + 0.5) / 2 - 0.5``, so disparities scale by 2
    exactly; each half-resolution pixel's answer is repeated over the 2x2 pixels it covers.
    """
    h, w = gl.shape
    hc, wc = (h + 1) // 2, (w + 1) // 2
    small = [cv2.resize(g, (wc, hc), interpolation=cv2.INTER_AREA) for g in (gl, gr)]
    num_c = max(16, int(-(-num // 32)) * 16)
    if columns is not None:
        columns = (columns[0] // 2, min(wc, -(-columns[1] // 2)))
    d, conf = _match_level(small[0], small[1], num_c, c, min(c.ring_pad // 2, hc), columns)
    zero = cv2.resize((d == ZERO_DISPARITY).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST) * (w / wc)
    d = np.where(zero, ZERO_DISPARITY, d)  # a marker, not a disparity: not scaled
    conf = cv2.resize(conf, (w, h), interpolation=cv2.INTER_NEAREST)
    return d.astype(np.float32), conf.astype(np.float32)
