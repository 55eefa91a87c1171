"""``--temporal`` for a moving rig (issue 19 item 2): the ego-motion between frames from the fused range maps
(ICP, :mod:`mcpdepth.egomotion`), the history warped into the current view, ``synth --motion rig`` with its
true poses; a failure drops the history and passes the frame through; the CLI option end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.egomotion import estimate_motion, prepare_cloud, rotation_angle_deg, warp_range
from mcpdepth.rig import Camera, load_rig
from mcpdepth.synth import make_scene
from mcpdepth.synth.rigs import builtin_rig
from mcpdepth.temporal import TemporalFilter


def _rotation(axis, degrees: float) -> np.ndarray:
    import cv2

    a = np.asarray(axis, np.float64)
    return cv2.Rodrigues(a / np.linalg.norm(a) * np.radians(degrees))[0]


def _errors(estimate, rotation, translation) -> tuple[float, float]:
    """(rotation error in degrees, translation error in m) of an estimate against the truth."""
    return (rotation_angle_deg(estimate.rotation @ np.asarray(rotation).T),
            float(np.linalg.norm(estimate.translation - np.asarray(translation))))


def _range_at(scene, rotation, position, height: int) -> np.ndarray:
    """An ERP camera's ground-truth range with camera-to-scene ``rotation`` at ``position``."""
    from mcpdepth.cameras import camera_projection
    from mcpdepth.synth.render import render_range

    cam = Camera("c", "erp", np.asarray(position, np.float64), np.asarray(rotation, np.float64))
    return render_range(scene, cam, camera_projection(cam, height, 2 * height))


def test_icp_recovers_a_known_motion_in_a_synthetic_room():
    rig = builtin_rig("square", baseline=0.5)
    scene = make_scene(11, "indoor", rig)
    h = 64
    # frame k-1 at the rig origin; frame k turned 2.5 deg about a tilted axis and moved 7 cm
    turn, centre = _rotation([0.2, 1.0, -0.3], 2.5), np.array([0.05, -0.02, 0.045])
    prev, cur = _range_at(scene, np.eye(3), np.zeros(3), h), _range_at(scene, turn, centre, h)
    true_r, true_t = turn.T, -turn.T @ centre  # X_cur = turn^T (X_prev - centre)
    rng = np.random.default_rng(0)
    noisy = [(d * (1 + 0.005 * rng.standard_normal(d.shape))).astype(np.float32) for d in (prev, cur)]
    for a, b in ((prev, cur), noisy):
        est = estimate_motion(prepare_cloud(a, np.ones_like(a)), prepare_cloud(b, np.ones_like(b)))
        assert est.ok, est.reason
        rot_err, t_err = _errors(est, true_r, true_t)
        assert rot_err < 0.2 and t_err < 0.01, (rot_err, t_err)
    # the warped previous frame is the current one where it sees the same surfaces
    warped, _ = warp_range(prepare_cloud(prev, np.ones_like(prev)), (true_r, true_t))
    both = warped > 0
    assert both.mean() > 0.9
    assert np.median(np.abs(warped[both] - cur[both]) / cur[both]) < 0.002


#: the recording's ERP height: at 64 rows the fused range maps are too coarse for a centimetre motion (off by 4 cm)
MOVING_HEIGHT = 128


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    root = tmp_path_factory.mktemp("rig")
    assert main(["synth", "--frames", "3", "--motion", "rig", "--height", str(MOVING_HEIGHT), "--kind", "indoor",
                 "--seed", "4", "--out", str(root)]) == 0
    return root


def test_synth_rig_motion_moves_the_rig_and_writes_its_true_poses(moving, tmp_path):
    data = json.loads((moving / "rig.json").read_text())
    assert data["synth"]["motion"] == "rig"
    rig = load_rig(moving / "rig.json")  # the rig's own geometry, not a frame's pose
    square = builtin_rig("square")
    for a, b in zip(rig.cameras, square.cameras):
        np.testing.assert_allclose(a.position, b.position)
        np.testing.assert_allclose(a.rotation, b.rotation)
    poses = json.loads((moving / "poses.json").read_text())
    assert sorted(poses["frames"]) == ["000000", "000001", "000002"] and poses["reference"] == rig.reference
    first = poses["frames"]["000000"]["rig_to_scene"]
    np.testing.assert_allclose(first["rotation"], np.eye(3)) and np.testing.assert_allclose(first["translation"], 0)
    # frame 0 is the static recording's frame 0: the rig starts where the rig file puts it
    assert main(["synth", "--frames", "1", "--height", str(MOVING_HEIGHT), "--kind", "indoor", "--seed", "4",
                 "--out", str(tmp_path / "still")]) == 0
    for cam in rig.names:
        assert ((moving / "range" / cam / "000000.npy").read_bytes()
                == (tmp_path / "still" / "range" / cam / "000000.npy").read_bytes())
        assert not np.array_equal(np.load(moving / "range" / cam / "000000.npy"),
                                  np.load(moving / "range" / cam / "000001.npy"))
    # a path the scene has no room for: one line, exit 2
    assert main(["synth", "--frames", "400", "--motion", "rig", "--height", "16", "--kind", "indoor", "--seed", "4",
                 "--out", str(tmp_path / "long")]) == 2
    # the reference camera's true motion between frames is what ICP finds on the ground truth
    ref = rig.reference
    for k in (1, 2):
        truth = poses["frames"][f"{k:06d}"]["reference_motion"]
        angle = rotation_angle_deg(np.array(truth["rotation"]))
        assert 1.5 < angle < 3.0 and 0.03 < np.linalg.norm(truth["translation"]) < 0.1  # 6 cm, 2 deg per frame
        a, b = (np.load(moving / "range" / ref / f"{j:06d}.npy") for j in (k - 1, k))
        est = estimate_motion(prepare_cloud(a, np.ones_like(a)), prepare_cloud(b, np.ones_like(b)))
        rot_err, t_err = _errors(est, truth["rotation"], truth["translation"])
        assert est.ok and rot_err < 0.05 and t_err < 0.003, (est.reason, rot_err, t_err)


def test_a_degenerate_frame_is_reported_and_passes_through_unchanged():
    rig = builtin_rig("square", baseline=0.5)
    scene = make_scene(11, "indoor", rig)
    room = _range_at(scene, np.eye(3), np.zeros(3), 64)
    conf = np.full(room.shape, 0.8, np.float32)
    f = TemporalFilter(frames=3, motion="estimate")
    out, c = f.update(room, conf)
    assert f.last_motion is None and f.failures == 0  # the first frame: nothing to relate it to
    almost_unknown = np.zeros_like(room)
    almost_unknown[30:33, 60:64] = room[30:33, 60:64]  # 12 known pixels
    out, c = f.update(almost_unknown, conf)
    assert f.failures == 1 and not f.last_motion.ok and "too few" in f.last_motion.reason
    np.testing.assert_array_equal(out, almost_unknown)
    np.testing.assert_array_equal(c, conf)
    # a floor alone leaves the motion along it and about the vertical unconstrained: degenerate, not invented
    _, lat = np.meshgrid(np.zeros(128), np.pi / 2 - (np.arange(64) + 0.5) * np.pi / 64)
    floor = np.where(lat < -0.3, 1.4 / np.sin(-lat), 0.0).astype(np.float32)
    f = TemporalFilter(frames=3, motion="estimate")
    f.update(floor, conf)
    out, c = f.update(floor, conf)
    assert f.failures == 1 and "degenerate" in f.last_motion.reason, f.last_motion
    np.testing.assert_array_equal(out, floor)
    # after a failure the history restarts at the failed frame: the next one is related to it (and fails
    # again, against a floor), the one after to that one
    f.update(room, conf)
    assert f.failures == 2 and not f.last_motion.ok
    out, c = f.update(room, conf)
    assert f.failures == 2 and f.last_motion.ok
    assert rotation_angle_deg(f.last_motion.rotation) < 1e-3 and np.linalg.norm(f.last_motion.translation) < 1e-4
    known = room > 0
    np.testing.assert_allclose(out[known], room[known], rtol=1e-5)  # the same frame twice: its own average
    with pytest.raises(ValueError, match="motion"):
        TemporalFilter(frames=3, motion="moving")


def _flicker(outs, truths) -> float:
    """Mean |change of the error| between consecutive frames (m) over the pixels both know: on a static scene
    seen by a moving rig the true range changes, the error of a steady estimate does not."""
    steps = []
    for k in range(1, len(outs)):
        both = (outs[k] > 0) & (outs[k - 1] > 0)
        steps.append(np.abs((outs[k] - truths[k]) - (outs[k - 1] - truths[k - 1]))[both])
    return float(np.concatenate(steps).mean())


@pytest.mark.slow
def test_on_a_moving_rig_the_motion_aware_filter_steadies_without_losing_accuracy(tmp_path):
    from mcpdepth.metrics import depth_metrics

    rec, out = tmp_path / "rec", tmp_path / "out"
    assert main(["synth", "--frames", "6", "--motion", "rig", "--height", "128", "--kind", "indoor", "--seed", "4",
                 "--out", str(rec)]) == 0
    rig = load_rig(rec / "rig.json")
    assert main(["predict", "--rig", str(rec / "rig.json"), "--out", str(out), "--no-refine", "--quiet",
                 "--frames", *(str(rec / "frames" / c) for c in rig.names)]) == 0
    names = [f"{k:06d}" for k in range(6)]
    truths = [np.load(rec / "range" / rig.reference / f"{n}.npy") for n in names]
    frames = [(np.load(out / n / "depth.npy"), np.load(out / n / "confidence.npy")) for n in names]
    poses = json.loads((rec / "poses.json").read_text())["frames"]
    runs = {"plain": [d for d, _ in frames]}
    for motion in ("static", "estimate"):
        f = TemporalFilter(frames=5, motion=motion)
        runs[motion] = [f.update(d, c)[0] for d, c in frames]
        if motion == "estimate":
            assert f.failures == 0
    flicker = {k: _flicker(v, truths) for k, v in runs.items()}
    absrel = {k: float(np.mean([depth_metrics(d, t, max_depth=20.0)["absrel"] for d, t in zip(v, truths)]))
              for k, v in runs.items()}
    assert flicker["estimate"] < 0.95 * flicker["plain"], flicker
    assert absrel["estimate"] <= absrel["plain"], absrel
    # control: the static filter's assumption is wrong here; it averages other surfaces into each pixel
    assert absrel["static"] > absrel["estimate"] * 1.03, absrel
    assert absrel["static"] > absrel["plain"], absrel
    # and the motions it used are the true ones, within a few millimetres and tenths of a degree
    f = TemporalFilter(frames=2, motion="estimate")
    for k, (d, c) in enumerate(frames):
        f.update(d, c)
        if k:
            truth = poses[names[k]]["reference_motion"]
            rot_err, t_err = _errors(f.last_motion, truth["rotation"], truth["translation"])
            assert rot_err < 0.5 and t_err < 0.02, (k, rot_err, t_err)


def test_predict_frames_temporal_motion_estimate_end_to_end(moving, tmp_path, capsys):
    rig = load_rig(moving / "rig.json")
    folders = [str(moving / "frames" / c) for c in rig.names]
    base = ["predict", "--rig", str(moving / "rig.json"), "--no-refine", "--frames", *folders]
    assert main([*base, "--out", str(tmp_path / "plain")]) == 0
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "moving"), "--temporal", "3", "--temporal-motion", "estimate"]) == 0
    printed = capsys.readouterr()
    assert "ego-motion not estimated for 0 frame(s)" in printed.out, printed
    poses = json.loads((moving / "poses.json").read_text())["frames"]
    first = json.loads((tmp_path / "moving" / "000000" / "motion.json").read_text())
    assert first["ok"] is None and first["from"] is None
    # the first frame has no history: unchanged; the next ones are filtered, with the motion they used
    for name in ("depth.npy", "confidence.npy"):
        assert ((tmp_path / "moving" / "000000" / name).read_bytes()
                == (tmp_path / "plain" / "000000" / name).read_bytes())
    for k in (1, 2):
        name = f"{k:06d}"
        m = json.loads((tmp_path / "moving" / name / "motion.json").read_text())
        assert m["ok"] is True and m["from"] == f"{k - 1:06d}"
        truth = poses[name]["reference_motion"]
        assert rotation_angle_deg(np.array(m["rotation"]) @ np.array(truth["rotation"]).T) < 0.5
        assert np.linalg.norm(np.subtract(m["translation"], truth["translation"])) < 0.02
        d, p = np.load(tmp_path / "moving" / name / "depth.npy"), np.load(tmp_path / "plain" / name / "depth.npy")
        assert ((d > 0) == (p > 0)).all() and not np.array_equal(d, p)
    # bad values: one line, exit 2
    for extra, message in ((["--temporal", "3", "--temporal-motion", "walk"], "--temporal-motion must be static or estimate"),
                           (["--temporal-motion", "estimate"], "needs --temporal K")):
        assert main([*base, "--out", str(tmp_path / "bad"), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())
