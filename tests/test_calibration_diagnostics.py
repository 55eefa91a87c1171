"""Row error by angle off the optical axis: analytic bands, argument checks, and a rendered fisheye rig whose
rig file has the wrong lens toward the rim (the error grows there) against the exact lens (it does not)."""

import math

import numpy as np
import pytest

from mcpdepth.calibration.diagnostics import row_error_by_off_axis_angle
from mcpdepth.calibration.refine import PairMatches


def _rays_at(angles_deg: np.ndarray) -> np.ndarray:
    """Unit rays at the given angles from +z, at azimuths spread around the axis."""
    t = np.radians(angles_deg)
    phi = np.linspace(0, 2 * math.pi, t.size, endpoint=False)
    return np.stack([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)], axis=1)


def _pixels(dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    left = np.stack([np.full(dy.size, 50.0), np.full(dy.size, 100.0)], axis=1)
    return left, left - np.stack([np.zeros(dy.size), dy], axis=1)


def test_each_match_counts_for_the_camera_that_saw_it_farther_off_axis():
    # a sees 20 matches at 80° (row error 0.2 px) and 10 at 100° (2.0 px, one of them -2.0), b all of them at
    # 70°: a is the farther camera for all 30; a second pair of matches is 20° off a's axis and 90° off b's
    dy = np.r_[np.full(20, 0.2), np.full(9, 2.0), -2.0]
    m = PairMatches("a-b", "a", "b", _rays_at(np.r_[np.full(20, 80.0), np.full(10, 100.0)]),
                    _rays_at(np.full(30, 70.0)), *_pixels(dy), 256)
    m2 = PairMatches("a-b", "a", "b", _rays_at(np.full(5, 20.0)), _rays_at(np.full(5, 90.0)),
                     *_pixels(np.full(5, 0.5)), 256)
    bands = row_error_by_off_axis_angle([m, m2])
    a = {(b.low_deg, b.high_deg): b for b in bands["a"]}
    assert set(a) == {(60.0, 85.0), (95.0, 180.0)}
    assert a[(60.0, 85.0)].count == 20 and a[(60.0, 85.0)].median_px == pytest.approx(0.2)
    assert a[(60.0, 85.0)].within_1px == 1.0
    assert a[(95.0, 180.0)].count == 10 and a[(95.0, 180.0)].median_px == pytest.approx(2.0)
    assert a[(95.0, 180.0)].within_1px == 0.0
    (b,) = bands["b"]
    assert (b.low_deg, b.high_deg, b.count, b.median_px) == (85.0, 95.0, 5, pytest.approx(0.5))
    # a match straight behind a camera (180°) falls in the last band, not outside every band
    back = PairMatches("a-b", "a", "b", np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 0.0, 1.0]]),
                       *_pixels(np.ones(1)), 256)
    out = row_error_by_off_axis_angle([back])
    assert out["a"][-1].count == 1 and out["b"] == []


@pytest.mark.parametrize("edges", [(0, 90, 60), (10,), (-5, 90), (0, 200)])
def test_band_edges_must_increase_within_a_half_turn(edges):
    with pytest.raises(ValueError, match="edges_deg"):
        row_error_by_off_axis_angle([], edges)


SIZE = 320


def _fisheye_ring(k4: float):
    """Four 220° fisheyes 0.2 m from the centre, 90° apart, looking outward (SweepNet-like). The true lens is
    equidistant; ``k4`` (Kannala-Brandt) puts the rig file's angle off by about k4 θ^9: 0.007° at 57°, 0.5° at
    85°, 2° at 100° for 2.4e-4: a lens model fitted where the checkerboards were, wrong toward the rim."""
    from mcpdepth.rig import rig_from_json

    f = (SIZE / 2) / math.radians(110)
    cams = []
    for i, deg in enumerate((0, 90, 180, 270)):
        a = math.radians(deg)
        c, s = math.cos(a), math.sin(a)
        entry = {"name": f"cam{i + 1}", "position": [0.2 * s, 0.0, 0.2 * c], "rotation": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
                 "fx": f, "fy": f, "cx": SIZE / 2 - 0.5, "cy": SIZE / 2 - 0.5, "fov_deg": 220.0,
                 "image_size": [SIZE, SIZE]}
        entry.update({"model": "opencv_fisheye", "k": [0.0, 0.0, 0.0, k4]} if k4 else {"model": "equidistant"})
        cams.append(entry)
    return rig_from_json({"reference": "cam1", "cameras": cams})


def _inner_and_rim(matches) -> tuple[float, float]:
    bands = [b for bs in row_error_by_off_axis_angle(matches).values() for b in bs]
    inner = [b for b in bands if b.high_deg <= 85]
    rim = [b for b in bands if b.low_deg >= 85]
    weighted = lambda bs: sum(b.median_px * b.count for b in bs) / sum(b.count for b in bs)  # noqa: E731
    assert sum(b.count for b in inner) > 50 and sum(b.count for b in rim) > 50
    return weighted(inner), weighted(rim)


def test_a_lens_model_wrong_toward_the_rim_shows_as_a_row_error_that_grows_there():
    from mcpdepth.calibration.refine import pair_feature_matches
    from mcpdepth.cameras import camera_projection
    from mcpdepth.synth import make_scene
    from mcpdepth.synth.render import render_camera

    true = _fisheye_ring(0.0)
    scene = make_scene(3, "indoor", rig=true)
    images = {c.name: render_camera(scene, c, camera_projection(c, SIZE, SIZE))[0] for c in true.cameras}
    inner, rim = _inner_and_rim(pair_feature_matches(true, images, 256))
    assert rim < 1.5 * inner, (inner, rim)  # the exact lens: flat
    inner_off, rim_off = _inner_and_rim(pair_feature_matches(_fisheye_ring(2.4e-4), images, 256))
    assert rim_off > 2.0 * inner_off and rim_off > 2.0 * rim, (inner_off, rim_off, rim)


def test_rig_check_prints_each_fisheyes_row_error_by_angle_and_says_when_it_grows_toward_the_rim(tmp_path, capsys):
    from mcpdepth.cameras import camera_projection
    from mcpdepth.cli import main
    from mcpdepth.io.images import write_image
    from mcpdepth.synth import make_scene
    from mcpdepth.synth.render import render_camera

    true = _fisheye_ring(0.0)
    scene = make_scene(3, "indoor", rig=true)
    off = _fisheye_ring(2.4e-4).to_json()
    for cam, entry in zip(true.cameras, off["cameras"]):
        write_image(tmp_path / f"{cam.name}.png", render_camera(scene, cam, camera_projection(cam, SIZE, SIZE))[0])
        entry["image"] = f"{cam.name}.png"
    (tmp_path / "rig.json").write_text(__import__("json").dumps(off))
    code = main(["rig", "check", str(tmp_path / "rig.json"), "--out", str(tmp_path / "check"), "--pair-height", "256"])
    out, err = capsys.readouterr()
    assert code == 0, err
    lines = [s for s in out.splitlines() if "row error by angle off its axis" in s]
    assert len(lines) == 4 and all("(opencv_fisheye)" in s and "85-95°" in s for s in lines), out
    assert sum("grows toward the rim" in s for s in lines) >= 2, out
