"""SGBM matcher: analytic shifts, sub-pixel refinement, ring seam, confidence behaviour, torch interface."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from mcpdepth.matching import Matcher, SGBMConfig, SGBMMatcher, disparity_search_range
from mcpdepth.matching.sgbm import lr_discrepancy, refine_subpixel, texture_strength

H, W, MARGIN = 192, 160, 40


def _texture(seed: int, h: int, w: int, sigma: float = 1.5) -> np.ndarray:
    """Smooth noise, periodic along the rows (the ring), gray levels 10..245."""
    noise = np.random.default_rng(seed).uniform(0, 255, (h, w)).astype(np.float32)
    t = cv2.GaussianBlur(np.concatenate([noise] * 3), (0, 0), sigma)[h:2 * h]
    return cv2.normalize(t, None, 10, 245, cv2.NORM_MINMAX)


def _pair(disparity: np.ndarray, seed: int = 0, sigma: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """Right = texture, left(u) = right(u - d(u)), float32 gray; the texture extends MARGIN px to the left."""
    h, w = disparity.shape
    tex = _texture(seed, h, w + MARGIN, sigma)
    right = tex[:, MARGIN:].copy()
    cols = np.arange(w, dtype=np.float32)[None]
    rows = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)).copy()
    left = cv2.remap(tex, (cols + MARGIN - disparity).astype(np.float32), rows, cv2.INTER_CUBIC)
    return left, right


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def _smooth_disparity() -> np.ndarray:
    rows = np.arange(H)[:, None]
    cols = np.arange(W)[None]
    return (9.3 + 1.5 * np.sin(rows * 2 * math.pi / H) + 0.01 * cols + 0 * rows).astype(np.float32)


def test_search_range_is_rounded_up_to_16():
    r = 1024 / (2 * math.pi)
    assert disparity_search_range(0.26, r, 0.3) == 144  # 163.0 * 0.26 / 0.3 = 141.2
    assert disparity_search_range(1.0, r, 0.3) == 544
    assert disparity_search_range(0.001, r, 0.3) == 16
    with pytest.raises(ValueError):
        disparity_search_range(0.0, r)


def test_protocol():
    assert isinstance(SGBMMatcher(), Matcher)


def test_recovers_smooth_disparity_with_subpixel_accuracy():
    d_true = _smooth_disparity()
    left, right = _pair(d_true)
    refined, _ = SGBMMatcher(SGBMConfig(refine_iterations=3)).match_numpy(_u8(left), _u8(right), 32)
    raw, _ = SGBMMatcher().match_numpy(_u8(left), _u8(right), 32)  # default: SGBM's own 1/16 px
    ok = (refined > 0) & (np.arange(W)[None] >= MARGIN)
    assert ok.mean() > 0.6
    err = refined[ok] - d_true[ok]
    err_raw = raw[ok] - d_true[ok]
    assert np.abs(err).mean() < 0.09
    # SGBM's 1/16 px disparities are pulled toward integers; the refinement removes most of that bias
    assert np.abs(err).mean() < 0.75 * np.abs(err_raw).mean()
    assert abs(err.mean()) < 0.02
    assert np.abs(err_raw).mean() < 0.15


def test_refine_subpixel_from_rounded_start():
    d_true = np.full((64, 96), 6.37, np.float32)
    left, right = _pair(d_true, seed=3, sigma=2.0)
    start = np.full_like(d_true, 6.0)
    refined, residual = refine_subpixel(left, right, start, window=7, iterations=4)
    inner = refined[8:-8, 16:-8]
    assert np.abs(inner - 6.37).mean() < 0.03
    assert np.nanmean(residual[8:-8, 16:-8]) < 2.0
    none = refine_subpixel(left, right, np.full_like(d_true, np.nan), 7, 2)[0]
    assert np.isnan(none).all()


def test_lr_discrepancy_analytic():
    dl = np.full((4, 20), 5.0, np.float32)
    assert np.allclose(lr_discrepancy(dl, np.full((4, 20), 5.0, np.float32))[:, 5:], 0)
    assert np.allclose(lr_discrepancy(dl, np.full((4, 20), 7.0, np.float32))[:, 5:], 2)
    e = lr_discrepancy(dl, dl)
    assert np.isnan(e[:, :5]).all()  # u - d falls off the right image
    dl[0, 10] = np.nan
    assert np.isnan(lr_discrepancy(dl, dl)[0, 10])


def test_ring_seam_matches_like_the_middle():
    """The ring is circular: rolling both images by half a turn rolls the result.

    Without the circular pad the rows at the seam (and those rolled there) come out differently.
    """
    d_true = _smooth_disparity()
    left, right = _pair(d_true, seed=5)

    def rolled_difference(config):
        m = SGBMMatcher(config)
        d0, _ = m.match_numpy(_u8(left), _u8(right), 32)
        d1, _ = m.match_numpy(_u8(np.roll(left, H // 2, 0)), _u8(np.roll(right, H // 2, 0)), 32)
        d1 = np.roll(d1, -H // 2, 0)
        both = (d0 > 0) & (d1 > 0)
        rows = np.r_[0:3, H // 2 - 3:H // 2 + 3, H - 3:H]
        return d0, np.abs(d0 - d1)[rows][both[rows]].mean()

    d0, diff = rolled_difference(SGBMConfig())
    _, diff_unpadded = rolled_difference(SGBMConfig(ring_pad=0))
    assert diff < 0.005
    assert diff_unpadded > 5 * diff + 0.01
    ok = d0 > 0
    seam_err = np.abs(d0 - d_true)[np.r_[0:3, H - 3:H]][ok[np.r_[0:3, H - 3:H]]].mean()
    assert seam_err < 1.5 * np.abs(d0 - d_true)[ok].mean()


def test_confidence_low_on_flat_and_occluded_high_on_texture():
    d_true = np.full((H, W), 8.0, np.float32)
    left, right = _pair(d_true, seed=7)
    left[:, 100:140] = 128.0  # flat band, identical in both images -> ambiguous
    right[:, 92:132] = 128.0
    d, c = SGBMMatcher().match_numpy(_u8(left), _u8(right), 32)
    assert c.dtype == np.float32 and c.min() >= 0 and c.max() <= 1
    assert np.all(c[d == 0] == 0)
    textured = c[:, MARGIN:90]
    flat = c[:, 110:130]
    assert np.median(textured) > 0.7
    assert np.median(flat) < 0.2
    # left columns whose match lies off the right image have no estimate at all
    assert (d[:, :6] == 0).all()


def test_torch_interface_shapes_and_device():
    d_true = _smooth_disparity()
    left, right = _pair(d_true)
    to_t = lambda g: torch.from_numpy(np.repeat(_u8(g)[None, None], 3, 1).astype(np.float32) / 255.0)
    lt, rt = torch.cat([to_t(left)] * 2), torch.cat([to_t(right)] * 2)
    disp, conf = SGBMMatcher().match(lt, rt, max_disparity=20.0)
    assert disp.shape == conf.shape == (2, H, W)
    assert disp.dtype == conf.dtype == torch.float32 and disp.device == lt.device
    assert torch.equal(disp[0], disp[1])
    ok = disp[0].numpy() > 0
    assert np.abs(disp[0].numpy() - d_true)[ok].mean() < 0.15
    with pytest.raises(ValueError):
        SGBMMatcher().match(lt, rt[:, :, :-1], 20.0)


def test_texture_strength_is_zero_on_flat_and_grows_with_contrast():
    flat = np.full((20, 20), 100, np.float32)
    ramp = np.tile(np.arange(20, dtype=np.float32) * 3, (20, 1))
    assert np.allclose(texture_strength(flat, 5), 0)
    assert np.allclose(texture_strength(ramp, 5)[5:-5, 5:-5], 3.0, atol=1e-4)  # 3 gray levels per px


def test_two_sided_texture_leaves_out_the_plain_pixels_beside_a_lone_edge():
    step = np.zeros((20, 40), np.float32)
    step[:, 20:] = 50  # the central difference is 25 at columns 19 and 20
    one, two = texture_strength(step, 7), texture_strength(step, 7, sides=True)
    assert one[10, 17] > 10 and one[10, 22] > 10  # the edge is inside their windows
    assert np.allclose(two[10, :19], 0) and np.allclose(two[10, 21:], 0)  # but on one side only
    assert np.all(two[10, 19:21] > 10)  # the edge's own pixels see it on both sides
    ramp = np.tile(np.arange(40, dtype=np.float32) * 3, (20, 1))
    assert np.allclose(texture_strength(ramp, 7, sides=True)[5:-5, 5:-5], 3.0, atol=1e-4)  # texture everywhere


def _far_pair(shift: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left(u) = right(u - shift) for a whole-pixel ``shift``, textured far enough left for every match."""
    h, w = 96, 160
    tex = _u8(_texture(11, h, w + shift, sigma=2.0))
    return tex[:, :w].copy(), tex[:, shift:].copy(), np.full((h, w), float(shift), np.float32)


def test_search_beyond_the_fine_limit_uses_the_coarse_pass():
    """fine_disparities=16 and a true disparity of 40: the half-resolution pass must find it."""
    left, right, d_true = _far_pair(40)
    config = SGBMConfig(fine_disparities=16)
    d, c = SGBMMatcher(config).match_numpy(left, right, 64)
    ok = d > 0
    assert ok.mean() > 0.8
    assert np.median(np.abs(d - d_true)[ok]) < 1.0
    # a search that stops at 16 has no right answer: nothing may come back within the guard of the limit
    d16, _ = SGBMMatcher(config).match_numpy(left, right, 16)
    assert np.all(d16[d16 > 0] < 16 - config.limit_guard)


def test_within_the_fine_limit_the_full_resolution_answer_is_kept():
    """Where the coarse pass agrees, the result is the fine one (sub-pixel accurate), not the coarse one."""
    d_true = _smooth_disparity()
    left, right = _pair(d_true)
    fine = SGBMMatcher(SGBMConfig(fine_disparities=64)).match_numpy(_u8(left), _u8(right), 32)[0]
    both = SGBMMatcher(SGBMConfig(fine_disparities=16)).match_numpy(_u8(left), _u8(right), 32)[0]
    ok = (fine > 0) & (both > 0)
    assert ok.mean() > 0.8
    assert np.mean(both[ok] == fine[ok]) > 0.95


def _plate_before_wall(d_wall: int = 4, d_plate: int = 16):
    """A fronto-parallel plate (constant disparity ``d_plate``, columns 70..119, rows 24..71 of the left image) in
    front of a far wall (``d_wall``), each with its own texture, rendered exactly (whole-pixel shifts).

    Returns left, right, the label of each left pixel (1: wall seen by both cameras; 2: wall hidden from the
    right camera by the plate, the ``d_plate - d_wall`` columns left of the plate; 3: plate) and the true disparity.
    """
    h, w, (a, b), (r0, r1) = 96, 160, (70, 120), (24, 72)
    wall, plate = _u8(_texture(21, h, w + d_plate)), _u8(_texture(22, h, w + d_plate))
    cols = np.arange(w)
    left, right = wall[:, cols + d_plate - d_wall].copy(), wall[:, cols + d_plate].copy()
    left[r0:r1, a:b] = plate[r0:r1, a:b]  # left(u) = right(u - d) on every pixel both see
    right[r0:r1, a - d_plate:b - d_plate] = plate[r0:r1, a:b]
    label = np.ones((h, w), np.uint8)
    label[r0:r1, a - (d_plate - d_wall):a] = 2
    label[r0:r1, a:b] = 3
    return left, right, label, np.where(label == 3, d_plate, d_wall).astype(np.float32)


def _occlusion_edge_errors(d: np.ndarray, label: np.ndarray, truth: np.ndarray, d_wall: float, d_plate: float,
                           reach: int) -> dict:
    """Counts of wrong estimates farther than ``reach`` px (Chebyshev) from any edge between the labels."""
    k = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
    far = cv2.dilate(label, k) == cv2.erode(label, k)
    far[:, :int(d_wall) + reach] = False  # the leftmost columns' matches lie off the right image
    seen, hidden = far & (label != 2), far & (label == 2)
    est = d > 0
    return {"right": int((seen & (np.abs(d - truth) <= 1)).sum()), "seen": int(seen.sum()),
            # a pixel both cameras see, estimated as the other surface or in between
            "wrong": int((seen & est & (np.abs(d - truth) > 1)).sum()),
            # a wall pixel the right camera cannot see has no match: only no estimate or the wall is right
            "hidden": int((hidden & est & (np.abs(d - d_wall) > 1)).sum()),
            "between": int((far & est & (np.abs(d - d_wall) > 1) & (np.abs(d - d_plate) > 1)).sum())}


def test_occlusion_edge_is_the_plate_or_the_wall_not_a_smear():
    """At a depth edge each estimate must be one surface's disparity, the plate's or the wall's, except within a
    derived reach of the edge; the wall strip the plate hides from the right camera gets no match.

    The reach: SGBM scores a pixel over a block_size x block_size window of images its 3 x 3 Sobel prefilter
    has already spread by 1 px, so a pixel farther than block_size // 2 + 1 px from an edge is scored on one
    surface only; its sub-pixel fit (a parabola through integer costs) moves it by less than 1 px from that
    surface's whole-pixel disparity, hence the 1 px tolerance. The surfaces are 12 px apart: an in-between
    smear cannot hide in the tolerance.

    Measured when written: 12807 of 12864 pixels both cameras see right, none wrong, none in the hidden strip.
    Controls: the left-right check switched off (``lr_max`` 1e9) leaves 7 matches in the hidden strip, all in
    between; the default output smeared over 9 columns (normalized over the estimates, one column beyond the
    reach each side) gives 77 wrong, in-between pixels both cameras see (over 7 columns: 5). The reach is not
    slack: 1 px less (2) fails the real SGBM with 4 matches in the hidden strip.
    """
    d_wall, d_plate = 4, 16
    left, right, label, truth = _plate_before_wall(d_wall, d_plate)
    config = SGBMConfig()  # the pipeline's
    reach = config.block_size // 2 + 1
    d, _ = SGBMMatcher(config).match_numpy(left, right, 32)
    e = _occlusion_edge_errors(d, label, truth, d_wall, d_plate, reach)
    assert e["right"] > 0.95 * e["seen"], e
    assert e["wrong"] == 0 and e["hidden"] == 0 and e["between"] == 0, e
    # controls: the checks reject a matcher without its left-right check, and one that smears the edge
    no_lr, _ = SGBMMatcher(SGBMConfig(lr_max=1e9)).match_numpy(left, right, 32)
    assert _occlusion_edge_errors(no_lr, label, truth, d_wall, d_plate, reach)["hidden"] > 0
    valid = (d > 0).astype(np.float32)
    smeared = np.where(d > 0, cv2.blur(d, (2 * reach + 3, 1)) / np.maximum(cv2.blur(valid, (2 * reach + 3, 1)), 1e-6),
                       0.0)
    s = _occlusion_edge_errors(smeared, label, truth, d_wall, d_plate, reach)
    assert s["wrong"] > 0 and s["between"] > 0, s


@pytest.mark.parametrize("fine", [256, 16])  # one level; a fine and a half-resolution coarse level
def test_a_match_at_zero_disparity_is_returned_as_the_zero_marker_at_either_level(fine):
    """Identical images match at disparity 0 everywhere textured: a point too far to resolve, not a failure.
    It comes back as exactly ``ZERO_DISPARITY`` (0 means no match), also through the coarse level, whose
    disparities are scaled by 2 but whose marker is not."""
    from mcpdepth.matching.sgbm import ZERO_DISPARITY

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur((rng.random((128, 96)) * 255).astype(np.uint8), (0, 0), 1.0)
    disp, conf = SGBMMatcher(SGBMConfig(fine_disparities=fine)).match_numpy(img, img, 64)
    assert (disp > 0).mean() > 0.9
    np.testing.assert_array_equal(np.unique(disp[disp > 0]), [np.float32(ZERO_DISPARITY)])
    assert (conf[disp > 0] > 0).all()


def _wide_pair(shift: int, w: int = 720, h: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """Left(u) = right(u - shift): a widened pair whose middle columns are the ones kept."""
    tex = _u8(_texture(12, h, w + shift, sigma=2.0))
    return tex[:, :w].copy(), tex[:, shift:].copy()


@pytest.mark.parametrize("fine", [256, 16])  # one level; a fine and a half-resolution coarse level
def test_matching_only_the_kept_columns_finds_the_same_disparity_there_and_skips_the_rest(fine):
    """``columns=(a, b)``: the disparity in ``a:b`` is the true one wherever the whole pair's is, and the left
    columns beyond ``b`` plus the context (which nothing kept needs) are not matched at all: the work is skipped."""
    from mcpdepth.matching.sgbm import COLUMN_CONTEXT

    shift, a, b = 24, 160, 320
    left, right = _wide_pair(shift)
    matcher = SGBMMatcher(SGBMConfig(fine_disparities=fine))
    whole, _ = matcher.match_numpy(left, right, 48)
    part, conf = matcher.match_numpy(left, right, 48, columns=(a, b))
    good_whole = np.abs(whole[:, a:b] - shift) < 1.0
    good_part = np.abs(part[:, a:b] - shift) < 1.0
    assert good_whole.mean() > 0.9
    assert good_part.mean() >= good_whole.mean() - 0.01
    stop = b + 2 * COLUMN_CONTEXT if fine == 16 else b + COLUMN_CONTEXT  # the coarse level works in 2-px columns
    assert (part[:, stop:] == 0).all() and (conf[:, stop:] == 0).all()
    assert (whole[:, stop:] > 0).mean() > 0.9  # the whole pair's are matched there


def test_kept_columns_must_lie_in_the_image():
    left, right = _wide_pair(8, w=64, h=32)
    for columns in [(10, 10), (-1, 20), (0, 65)]:
        with pytest.raises(ValueError, match="columns"):
            SGBMMatcher().match_numpy(left, right, 16, columns=columns)
    full, _ = SGBMMatcher().match_numpy(left, right, 16)
    same, _ = SGBMMatcher().match_numpy(left, right, 16, columns=(0, 64))  # all of them: the whole pair
    np.testing.assert_array_equal(full, same)


def test_window_ncc_is_one_on_the_true_shift_and_near_zero_on_unshared_noise():
    from mcpdepth.matching.sgbm import window_ncc

    d = np.full((H, W), 8.0, np.float32)
    left, right = _pair(d, seed=11)
    inner = (slice(4, -4), slice(MARGIN, W - 8))  # the cubic sampler has no rows beyond the image's edge rows
    assert np.nanmin(window_ncc(left, right, d, 7)[inner]) > 0.99
    assert np.nanmedian(window_ncc(left, right, d + 3.0, 7)[inner]) < 0.9  # a wrong shift correlates less
    rng = np.random.default_rng(0)
    noise = window_ncc(rng.normal(128, 3, (H, W)).astype(np.float32), rng.normal(128, 3, (H, W)).astype(np.float32), d, 7)
    assert abs(float(np.nanmedian(noise))) < 0.05
    flat = window_ncc(np.full((H, W), 90, np.float32), right, d, 7)
    assert np.all(flat[np.isfinite(flat)] == 0)  # nothing to correlate
    holes = d.copy()
    holes[:, :20] = np.nan
    out = window_ncc(left, right, holes, 7)
    assert np.isnan(out[:, :20]).all() and out.dtype == np.float32


def test_ncc_floor_lowers_confidence_where_the_images_share_no_signal():
    """Two cameras' independent noise on a plain surface looks like texture to the gradient term, not to the
    correlation term."""
    rng = np.random.default_rng(5)
    d_true = np.full((H, W), 8.0, np.float32)
    left, right = _pair(d_true, seed=7)
    left[:, 100:140] = 128.0 + rng.normal(0, 3, (H, 40))
    right[:, 92:132] = 128.0 + rng.normal(0, 3, (H, 40))
    _, c0 = SGBMMatcher().match_numpy(_u8(left), _u8(right), 32)
    _, c1 = SGBMMatcher(SGBMConfig(ncc_floor=0.3)).match_numpy(_u8(left), _u8(right), 32)
    band, textured = (slice(None), slice(110, 130)), (slice(None), slice(MARGIN, 90))
    assert np.mean(c1[band]) < 0.5 * np.mean(c0[band])
    assert np.median(c1[textured]) > 0.9 * np.median(c0[textured])
