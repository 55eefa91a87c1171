"""Self-calibration: recovers a known rotation and baseline error from exact rays, keeps what rays cannot fix,
and improves a rendered rig whose file is slightly off."""

import math

import numpy as np
import pytest

from mcpdepth.calibration.refine import (PairMatches, pair_feature_matches, refine_rig, rotation_angle_deg,
                                         row_residuals)
from mcpdepth.rig import make_rig
from mcpdepth.synth.capture import CaptureEffects, calibration_error

TRIANGLE = {"a": (0.0, 0.0, 0.0), "b": (0.3, 0.0, 0.0), "c": (0.0, -0.3, 0.0)}


def _matches(true_rig, points: np.ndarray, noise_rad: float = 0.0, seed: int = 0) -> list[PairMatches]:
    """Exact (or noisy) rays of ``points`` in every pair's two cameras' own frames."""
    rng = np.random.default_rng(seed)
    out = []
    for pair in true_rig.pairs():
        rays = []
        for cam in (pair.left, pair.right):
            v = (points - cam.position) @ cam.rotation  # rig -> camera frame: R^T (X - p)
            v = v + noise_rad * np.linalg.norm(v, axis=1, keepdims=True) * rng.normal(size=v.shape)
            rays.append(v / np.linalg.norm(v, axis=1, keepdims=True))
        zeros = np.zeros((len(points), 2))
        out.append(PairMatches(pair.name, pair.left.name, pair.right.name, rays[0], rays[1], zeros, zeros, 512))
    return out


def _room_points(n: int = 600, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(1.0, 8.0, size=(n, 1))


def _rotation_errors(refined, true) -> dict[str, float]:
    return {c.name: rotation_angle_deg(refined.camera(c.name).rotation @ c.rotation.T) for c in true.cameras}


def test_row_residuals_vanish_for_the_true_rig_and_not_for_a_rotated_camera():
    true = make_rig(TRIANGLE)
    m = _matches(true, _room_points())
    rot = {c.name: c.rotation for c in true.cameras}
    pos = {c.name: c.position for c in true.cameras}
    assert np.abs(row_residuals(rot, pos, m)).max() < 1e-12
    # a 0.2° roll of b about its baseline to a shifts every a-b match's row by 0.2°
    import cv2

    rot["b"] = cv2.Rodrigues(np.array([[math.radians(0.2)], [0.0], [0.0]]))[0] @ rot["b"]
    ab = row_residuals(rot, pos, [m[0]])
    np.testing.assert_allclose(np.abs(ab), math.radians(0.2), rtol=1e-6)


def test_exact_rays_recover_the_rotations_and_keep_the_scale():
    true = make_rig(TRIANGLE)
    given = calibration_error(true, seed=3)
    before = _rotation_errors(given, true)
    assert min(v for k, v in before.items() if k != "a") > 0.1
    res = refine_rig(given, {}, matches=_matches(true, _room_points()))
    assert res.applied, res.notes
    after = _rotation_errors(res.rig, true)
    assert max(after.values()) < 0.002, after  # exact rays: only the position prior's pull is left
    for c in true.cameras:  # lengths to the reference stay as given (the prior), to a fraction of a mm
        d_given = np.linalg.norm(given.camera(c.name).position - given.reference_camera.position)
        d_refined = np.linalg.norm(res.rig.camera(c.name).position - res.rig.reference_camera.position)
        assert abs(d_refined - d_given) < 1e-3
    assert "a" not in res.rotation_deg and "self-calibration: b " in res.summary()


def test_noisy_rays_give_a_correction_within_its_stated_error():
    true = make_rig(TRIANGLE)
    given = calibration_error(true, seed=4)
    noise = math.radians(0.1)  # ~0.15 px of a 512-row pair per ray
    res = refine_rig(given, {}, matches=_matches(true, _room_points(1500), noise, seed=2))
    after = _rotation_errors(res.rig, true)
    for name in ("b", "c"):
        assert after[name] < 4 * res.rotation_std_deg[name] + 1e-3, (after, res.rotation_std_deg)


def test_too_few_matches_keep_the_given_calibration():
    true = make_rig(TRIANGLE)
    given = calibration_error(true, seed=5)
    res = refine_rig(given, {}, matches=_matches(true, _room_points(12)), min_matches=40)
    assert not res.applied and res.rig is given
    assert "kept the given calibration" in res.summary() and "matches (< 40)" in res.summary()


def test_the_exact_rig_is_left_alone():
    true = make_rig(TRIANGLE)
    res = refine_rig(true, {}, matches=_matches(true, _room_points()))
    assert all(v < 1e-4 for v in _rotation_errors(res.rig, true).values())  # nothing invented
    # noisy matches of the exact rig: the least-squares optimum is a small random correction, which the
    # chi-square test does not take (control: without the test it is applied)
    noisy = _matches(true, _room_points(1500), math.radians(0.1), seed=3)
    kept = refine_rig(true, {}, matches=noisy)
    assert not kept.applied and kept.rig is true and "no significant correction" in kept.summary()
    forced = refine_rig(true, {}, matches=noisy, evidence_factor=0.0)
    assert forced.applied and max(forced.rotation_deg.values()) > 0


@pytest.mark.slow
def test_rendered_rig_with_a_calibration_error_is_refined_from_its_images():
    from mcpdepth.synth import builtin_rig, make_scene, render_rig

    true = builtin_rig("triangle", seed=91003)
    views = render_rig(make_scene(91003, "outdoor", true), true, 256)
    images = {n: v[0] for n, v in views.items()}
    given = calibration_error(true, 91003, CaptureEffects.only("calibration"))
    matches = pair_feature_matches(given, images, 512)
    assert min(len(m.rays_left) for m in matches) > 200
    res = refine_rig(given, images, matches=matches)
    before, after = _rotation_errors(given, true), _rotation_errors(res.rig, true)
    assert res.applied
    for name in ("right", "up"):
        assert after[name] < before[name] / 3, (before, after)
    for pair, ((med0, _), (med1, _)) in res.row_error_px.items():
        assert med1 < med0, pair


def test_tracking_at_the_pairs_own_resolution_takes_the_bias_out_of_the_rows():
    # exact rig: every row residual is a measurement error; 512-column ERP images matched on 256-row pairs,
    # tracked once more on 512-row pairs (their own resolution)
    from mcpdepth.synth import builtin_rig, make_scene, render_rig

    true = builtin_rig("square", seed=91004, rotate=True)
    views = render_rig(make_scene(91004, "indoor", true), true, 256)
    images = {n: v[0] for n, v in views.items()}
    rot = {c.name: np.asarray(c.rotation) for c in true.cameras}
    pos = {c.name: np.asarray(c.position) for c in true.cameras}
    rows = {}
    for sub in (None, 512):
        matches = pair_feature_matches(true, images, 256, subpixel_height=sub)
        assert all(m.pair_height == 256 and (m.pixels_left[:, 1] < 256).all() for m in matches)
        rows[sub] = row_residuals(rot, pos, matches) * 256 / (2 * np.pi)
    assert len(rows[512]) > 0.8 * len(rows[None]) > 200
    # measured: median |row error| 0.052 -> 0.046 px, mean 0.023 -> 0.004 px
    assert np.median(np.abs(rows[512])) < np.median(np.abs(rows[None]))
    assert abs(rows[512].mean()) < 0.5 * abs(rows[None].mean())
