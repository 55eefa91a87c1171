"""``mcpdepth synth --frames N --motion static|walk``: a recording of one scene with ground truth; the walker's
ground-truth range changes from frame to frame, the static background's does not; seeded; bad options one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.rig import load_rig
from mcpdepth.synth import make_scene
from mcpdepth.synth.motion import WALKER_RADIUS, plan_walk, scene_at
from mcpdepth.synth.rigs import builtin_rig


def _range(root, cam, k):
    return np.load(root / "range" / cam / f"{k:06d}.npy")


def _still_range(root, cam):
    """The scene without the walker, rendered from the rig file's seed (what every frame shows behind it)."""
    from mcpdepth.cameras import camera_projection
    from mcpdepth.synth.render import render_range

    data = json.loads((root / "rig.json").read_text())["synth"]
    rig = load_rig(root / "rig.json")
    scene = make_scene(data["seed"], data["kind"], rig)
    camera = next(c for c in rig.cameras if c.name == cam)
    return render_range(scene, camera, camera_projection(camera, data["height"], 2 * data["height"]))


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    root = tmp_path_factory.mktemp("walk")
    assert main(["synth", "--frames", "3", "--motion", "walk", "--height", "24", "--kind", "indoor",
                 "--seed", "2", "--out", str(root)]) == 0
    return root


def test_the_walker_moves_and_the_background_stays(walk):
    rig = load_rig(walk / "rig.json")
    assert json.loads((walk / "rig.json").read_text())["synth"]["motion"] == "walk"
    for cam in rig.names:
        still = _still_range(walk, cam)
        walker = []
        for k in range(3):
            rng = _range(walk, cam, k)
            assert rng.shape == (24, 48) and rng.dtype == np.float32
            changed = rng != still
            # the walker only hides what is behind it, and the rest of the room is exactly the still scene
            assert (rng[changed] < still[changed]).all()
            walker.append(changed)
        if cam == rig.reference:  # it sees the walker in every frame, and not in the same pixels: it moved
            assert all(0 < w.mean() < 0.15 for w in walker)
            assert not np.array_equal(walker[0], walker[2])
    ref = rig.reference
    r0, r2 = _range(walk, ref, 0), _range(walk, ref, 2)
    assert not np.array_equal(r0, r2)
    background = ~(_range(walk, ref, 0) != _still_range(walk, ref)) & ~(r2 != _still_range(walk, ref))
    np.testing.assert_array_equal(r0[background], r2[background])
    # the images show it too: frame 0 and frame 2 differ where the walker is, not elsewhere
    from mcpdepth.io.images import read_image

    i0, i2 = (read_image(walk / "frames" / ref / f"{k:06d}.png") for k in (0, 2))
    differ = (i0 != i2).any(axis=2)
    assert differ.any() and not differ[background].any()


def test_walker_json_gives_the_walkers_place_in_each_frame(walk):
    rig = load_rig(walk / "rig.json")
    centres = json.loads((walk / "walker.json").read_text())["centre"]
    assert sorted(centres) == ["000000", "000001", "000002"]
    steps = [np.linalg.norm(np.subtract(centres[f"{k + 1:06d}"], centres[f"{k:06d}"])) for k in range(2)]
    np.testing.assert_allclose(steps, 0.12, rtol=0.01)  # 1.2 m/s at 10 frames/s
    ref = next(c for c in rig.cameras if c.name == rig.reference)
    for k in range(3):
        c = np.array(centres[f"{k:06d}"])
        near = np.hypot(*(c - ref.position)[[0, 2]]) - WALKER_RADIUS  # horizontal distance to its surface
        rng, still = _range(walk, ref.name, k), _still_range(walk, ref.name)
        assert rng[rng != still].min() >= near - 1e-3


def test_static_recordings_do_not_move_and_runs_are_seeded(tmp_path):
    args = ["synth", "--frames", "2", "--motion", "static", "--height", "16", "--rig", "triangle", "--seed", "5"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    for cam in ("center", "right", "up"):
        np.testing.assert_array_equal(_range(tmp_path / "a", cam, 0), _range(tmp_path / "a", cam, 1))
        np.testing.assert_array_equal(_range(tmp_path / "a", cam, 0), _range(tmp_path / "b", cam, 0))
        assert ((tmp_path / "a" / "frames" / cam / "000001.png").read_bytes()
                == (tmp_path / "b" / "frames" / cam / "000001.png").read_bytes())
    assert not (tmp_path / "a" / "walker.json").exists()
    # with capture mode's noise, a static rig's frames differ in their images only
    assert main([*args, "--capture", "noise", "--out", str(tmp_path / "n")]) == 0
    from mcpdepth.io.images import read_image

    n0, n1 = (read_image(tmp_path / "n" / "frames" / "center" / f"{k:06d}.png") for k in (0, 1))
    assert not np.array_equal(n0, n1)
    np.testing.assert_array_equal(_range(tmp_path / "n", "center", 0), _range(tmp_path / "n", "center", 1))


def test_the_walk_keeps_clear_of_the_cameras():
    rig = builtin_rig("square")
    for seed in range(4):
        for kind in ("indoor", "outdoor"):
            scene = make_scene(seed, kind, rig)
            walk = plan_walk(scene, rig, 30, seed)
            cams = np.stack([c.position for c in rig.cameras])
            for k in range(30):
                walker = scene_at(scene, k, "walk", walk).primitives[-1]
                assert walker.sdf(cams).min() >= 0.3
                if kind == "indoor":  # inside the room
                    assert scene.primitives[0].sdf(walker.center[None])[0] >= WALKER_RADIUS


def test_bad_recording_options_are_one_line(tmp_path, capsys):
    assert main(["synth", "--frames", "0", "--out", str(tmp_path / "x")]) == 2
    assert "--frames must be >= 1" in capsys.readouterr().err
    assert main(["synth", "--frames", "2", "--layout", "deep360", "--out", str(tmp_path / "x")]) == 2
    assert "recording layout" in capsys.readouterr().err
    assert main(["synth", "--motion", "walk", "--out", str(tmp_path / "x")]) == 2
    assert "--motion is for --frames" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
