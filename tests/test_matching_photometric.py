"""Photometric alignment of a pair: histogram maps are monotone, recover tone differences, respect masks,
leave identical cameras alone, and make SGBM match a low-contrast pair across an exposure difference."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mcpdepth.matching import SGBMMatcher
from mcpdepth.matching.photometric import histogram_lut, match_histograms


def _image(seed: int = 0, h: int = 96, w: int = 128) -> np.ndarray:
    noise = np.random.default_rng(seed).uniform(0, 255, (h, w, 3)).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), 2.0)
    return np.clip(cv2.normalize(img, None, 20, 230, cv2.NORM_MINMAX), 0, 255).astype(np.uint8)


def _tone(image: np.ndarray, gain, gamma: float) -> np.ndarray:
    x = (image.astype(np.float64) / 255.0) ** gamma * np.asarray(gain, np.float64)
    return np.clip(np.rint(x * 255.0), 0, 255).astype(np.uint8)


def test_lut_is_monotone_and_identity_on_equal_samples():
    img = _image()
    lut = histogram_lut(img[..., 0].ravel(), img[..., 0].ravel())
    assert np.all(np.diff(lut.astype(int)) >= 0)
    present = np.unique(img[..., 0])
    np.testing.assert_array_equal(lut[present], present)


def test_lut_of_a_constant_offset_is_that_offset():
    src = np.arange(50, 150, dtype=np.uint8).repeat(3)
    lut = histogram_lut(src, src + 20)
    np.testing.assert_array_equal(lut[50:150], np.arange(70, 170))


def test_identical_images_are_unchanged():
    img = _image()
    np.testing.assert_array_equal(match_histograms(img, img), img)


def test_recovers_gain_gamma_and_white_balance():
    ref = _image(1)
    src = _tone(ref, gain=[1.2, 1.1, 1.05], gamma=1.1)
    before = np.abs(src.astype(int) - ref).mean()
    out = match_histograms(src, ref)
    after = np.abs(out.astype(int) - ref).mean()
    assert before > 5 and after < 1.0, (before, after)


def test_masks_keep_unseen_pixels_out_of_the_histograms():
    ref = _image(2)
    src = _tone(ref, gain=1.2, gamma=1.0)
    src_black = src.copy()
    src_black[:, :40] = 0  # a fisheye's unseen part: no content, must not drag the map
    mask = np.ones(src.shape[:2], bool)
    mask[:, :40] = False
    masked = match_histograms(src_black, ref, source_mask=mask, reference_mask=mask)
    unmasked = match_histograms(src_black, ref)
    err_masked = np.abs(masked[:, 40:].astype(int) - ref[:, 40:]).mean()
    err_unmasked = np.abs(unmasked[:, 40:].astype(int) - ref[:, 40:]).mean()
    assert err_masked < 1.0 < err_unmasked, (err_masked, err_unmasked)


def test_too_few_pixels_leave_the_image_unchanged():
    ref, src = _image(3), _tone(_image(3), 1.2, 1.0)
    mask = np.zeros(src.shape[:2], bool)
    mask[:2, :2] = True
    np.testing.assert_array_equal(match_histograms(src, ref, source_mask=mask), src)


def test_gray_images_and_different_sizes():
    ref = _image(4)[..., 0]
    src = _tone(ref[:80, :100], 0.8, 1.0)
    out = match_histograms(src, ref)
    assert out.shape == src.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - ref[:80, :100]).mean() < 3.0


@pytest.mark.parametrize("bad, match", [
    (lambda a: (a.astype(np.float32), a), "uint8"),
    (lambda a: (a, a[..., 0]), "same channels"),
    (lambda a: (a, a[..., :2]), "same channels"),
])
def test_bad_inputs(bad, match):
    with pytest.raises((TypeError, ValueError), match=match):
        match_histograms(*bad(_image()))


def test_bad_mask_shape():
    img = _image()
    with pytest.raises(ValueError, match="masks"):
        match_histograms(img, img, source_mask=np.ones((3, 3), bool))


def test_empty_samples():
    with pytest.raises(ValueError, match="at least one"):
        histogram_lut(np.zeros(0, np.uint8), np.zeros(3, np.uint8))


def test_sgbm_matches_a_low_contrast_pair_across_an_exposure_difference():
    # a plain wall: weak texture (a few gray levels) on a shading ramp, seen by cameras 25 % apart in gain
    h, w, d = 128, 160, 12
    rng = np.random.default_rng(5)
    tex = cv2.GaussianBlur(rng.normal(0, 1, (h, w + d)).astype(np.float32), (0, 0), 1.5)
    tex = 120 + 40 * np.linspace(-1, 1, w + d)[None] + 3 * tex / tex.std()
    left_f, right_f = tex[:, :w], tex[:, d:]  # left(u) = right(u - d)
    left = np.clip(np.rint(left_f), 0, 255).astype(np.uint8)
    right = np.clip(np.rint(right_f * 1.25), 0, 255).astype(np.uint8)
    sgbm = SGBMMatcher()
    inner = (slice(8, -8), slice(d + 16, -16))

    def confident_and_right(r):
        disp, conf = sgbm.match_numpy(left, r, 32)
        return float(((np.abs(disp[inner] - d) < 1.0) & (conf[inner] > 0.2)).mean())

    # the disparity survives the gain (SGBM's Sobel prefilter), but the photometric residual after it does
    # not: the raw pair's matches are right and unconfident, which the pipeline then drops (the map is not
    # perfect here: the right image sees the ramp 12 columns further on, which the histograms take as tone)
    raw, matched = confident_and_right(right), confident_and_right(match_histograms(right, left))
    assert matched > 0.9 and raw < 0.1, (raw, matched)
