"""far_outliers: unconfirmed matches far behind every measurement of their segment around them."""

import numpy as np
import pytest

from mcpdepth.fusion.far_outliers import far_outliers


def _face(h=40, w=80):
    """One segment at 1 m: every other column measured, the rest unconfirmed matches."""
    depth = np.ones((h, w), np.float32)
    labels = np.zeros((h, w), np.int32)
    measured = np.zeros((h, w), bool)
    measured[:, ::2] = True
    return depth, measured, labels


def test_alias_behind_the_face_is_flagged_and_the_face_is_not():
    depth, measured, labels = _face()
    depth[10:20, 31:50:2] = 4.0  # a wrong period: the wall behind
    depth[25:30, 31:50:2] = 1.2  # the face's own slant: within the ratio
    out = far_outliers(depth, measured, labels, ~measured, radius=6)
    assert out[10:20, 31:50:2].all()
    assert not out[25:30].any()
    assert not out[measured].any()
    assert out.sum() == 10 * 10


def test_nearer_matches_are_never_flagged():
    depth, measured, labels = _face()
    depth[10:20, 31:50:2] = 0.25
    assert not far_outliers(depth, measured, labels, ~measured, radius=6).any()


def test_only_the_segments_own_measurements_count():
    depth, measured, labels = _face()
    labels[:, 40:] = 1
    depth[:, 40:] = 4.0  # another surface, behind, measured at 4 m on its own columns
    depth[:, 41] = 4.0
    out = far_outliers(depth, measured, labels, ~measured, radius=6)
    assert not out.any()
    # the same pixels judged against segment 0's measurements alone are far behind them
    labels[:, 41] = 0
    out = far_outliers(depth, measured, labels, ~measured, radius=6, min_count=5)
    assert out[:, 41].all() and out.sum() == depth.shape[0]


def test_too_few_measurements_say_nothing():
    depth, measured, labels = _face()
    depth[10:20, 31:50:2] = 4.0
    sparse = np.zeros_like(measured)
    sparse[15, 30] = sparse[15, 32] = True
    assert not far_outliers(depth, sparse, labels, ~measured, radius=6, min_count=3).any()
    assert far_outliers(depth, sparse, labels, ~measured, radius=6, min_count=2)[15, 31]


def test_window_wraps_around_the_seam():
    depth, measured, labels = _face()
    measured[:] = False
    measured[:, -4:] = True  # the face measured only just left of the seam
    depth[:, 1] = 4.0
    judged = np.zeros_like(measured)
    judged[:, 1] = True
    out = far_outliers(depth, measured, labels, judged, radius=6, min_count=5)
    assert out[:, 1].all() and out.sum() == depth.shape[0]
    out = far_outliers(depth, measured, labels, judged, radius=1, min_count=1)  # column 79 is 2 away
    assert not out.any()


def test_dtype_and_shape():
    depth, measured, labels = _face(8, 16)
    out = far_outliers(depth, measured, labels, ~measured, radius=2)
    assert out.dtype == bool and out.shape == depth.shape and not out.any()


@pytest.mark.parametrize("kw", [dict(radius=0), dict(radius=3, ratio=1.0), dict(radius=3, min_count=0)])
def test_bad_parameters(kw):
    depth, measured, labels = _face(8, 16)
    with pytest.raises(ValueError):
        far_outliers(depth, measured, labels, ~measured, **kw)


def test_shape_mismatch():
    depth, measured, labels = _face(8, 16)
    with pytest.raises(ValueError, match="one \\(H, W\\) shape"):
        far_outliers(depth, measured[:, :8], labels, ~measured, radius=2)


def test_in_the_completion_an_aliased_face_is_filled_from_its_measurements():
    """A textured face 1 m away before a plain wall at 4 m. Two pairs agree on a tenth of the face; one pair alone
    matched most of the rest a few periods off, at the wall's range. With the rule the face's unconfirmed pixels
    are filled from its measurements; without it the alias fills them, 4x too far (the face has no plane here: the
    plane passes are off, as where a face's measurements do not agree on one)."""
    from mcpdepth.geometry.erp import ERP
    from mcpdepth.pipeline import PipelineConfig, complete_prediction

    h, w = 64, 128
    grid = ERP(h, w)
    rng = np.random.default_rng(0)
    image = np.full((h, w, 3), 90, np.uint8)
    face = np.zeros((h, w), bool)
    face[20:44, 40:80] = True
    image[face] = rng.integers(120, 140, size=(face.sum(), 3))
    truth = np.where(face, 1.0, 4.0).astype(np.float32)
    draw = rng.random((h, w))
    confirmed = np.where(face, draw < 0.1, draw < 0.5)
    alias = face & (draw >= 0.1) & (draw < 0.95)
    pairs = np.zeros((3, h, w), np.float32)
    pairs[0] = np.where(alias, 4.0, np.where(confirmed, truth, 0.0))
    pairs[1] = pairs[2] = np.where(confirmed, truth * 1.002, 0.0)
    fused = np.where(confirmed, truth, np.where(alias, 4.0, 0.0)).astype(np.float32)
    conf = np.where(fused > 0, 0.8, 0.0).astype(np.float32)
    rules = dict(segment_planes=False, edge_band=0, rim_front=0.0, plane_unmeasured=0.0, footing_bound=0.0, skyline_extrusion=0.0,
                 far_outlier_deg=24.0)
    on, _, measured = complete_prediction(fused, conf, pairs, image, grid, PipelineConfig(**rules))
    off, _, _ = complete_prediction(fused, conf, pairs, image, grid, PipelineConfig(**{**rules, "far_outlier_ratio": 0}))
    hole = face & ~measured
    assert hole.sum() > 500 and (on[hole] > 0).mean() > 0.8 and (off[hole] > 0).mean() > 0.9
    filled = hole & (on > 0)
    assert np.median(np.abs(on[filled] / truth[filled] - 1)) < 0.05
    assert np.median(off[hole & (off > 0)] / truth[hole & (off > 0)]) > 2.0
    np.testing.assert_array_equal(on[measured], off[measured])


@pytest.mark.parametrize("kw", [dict(far_outlier_ratio=1.0), dict(far_outlier_deg=0.0), dict(far_outlier_count=0)])
def test_pipeline_config_checks_the_rule(kw):
    from mcpdepth.pipeline import PipelineConfig

    with pytest.raises(ValueError, match="far_outlier"):
        PipelineConfig(**kw)
    PipelineConfig(far_outlier_ratio=0.0, far_outlier_deg=0.0)  # off: the others are not looked at
