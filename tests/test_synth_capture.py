"""Capture mode: each effect alone, seeded, in the spec's ranges; plain surfaces keep their shading; the synth
CLI writes the erroneous rig next to the exact one."""

import json

import numpy as np
import pytest

from mcpdepth.calibration.refine import rotation_angle_deg
from mcpdepth.cli import main
from mcpdepth.synth import builtin_rig, make_scene, render_rig
from mcpdepth.synth.capture import CaptureEffects, calibration_error, parse_effects, photometric, plain_scene


def test_calibration_error_is_in_the_spec_ranges_seeded_and_spares_the_reference():
    rig = builtin_rig("square")
    off = calibration_error(rig, seed=11)
    again = calibration_error(rig, seed=11)
    other = calibration_error(rig, seed=12)
    for c in rig.cameras:
        a, b = off.camera(c.name), again.camera(c.name)
        assert np.array_equal(a.rotation, b.rotation) and np.array_equal(a.position, b.position)
        angle = rotation_angle_deg(a.rotation @ c.rotation.T)
        moved = 1e3 * np.linalg.norm(a.position - c.position)
        if c.name == rig.reference:
            assert angle == 0 and moved == 0
        else:
            assert 0.1 <= angle <= 0.2 + 1e-9 and 2.0 <= moved <= 4.0 + 1e-9
            assert not np.array_equal(other.camera(c.name).rotation, a.rotation)
    assert calibration_error(rig, 11, CaptureEffects.only("noise")) is rig


def test_photometric_effects_switch_on_alone():
    rng = np.random.default_rng(0)
    img = rng.integers(40, 200, size=(32, 64, 3), dtype=np.uint8)
    assert np.array_equal(photometric(img, 1, 0, CaptureEffects.only()), img)  # nothing on: unchanged
    gain = photometric(img, 1, 0, CaptureEffects.only("exposure")).astype(float) / img
    assert 0.75 - 0.01 <= np.median(gain) <= 1.25 + 0.01 and np.std(gain) < 0.02  # one gain per camera
    noisy = photometric(img, 1, 0, CaptureEffects.only("noise")).astype(float) - img
    assert abs(noisy.std() - 2.5) < 0.2  # sigma 2.5 gray levels
    assert np.array_equal(photometric(img, 1, 0, CaptureEffects.only("noise")),
                          photometric(img, 1, 0, CaptureEffects.only("noise")))
    assert not np.array_equal(photometric(img, 1, 0, CaptureEffects.only("noise")),
                              photometric(img, 1, 1, CaptureEffects.only("noise")))  # per camera
    with pytest.raises(ValueError, match="bogus"):
        parse_effects("noise,bogus")
    assert parse_effects("") is None and parse_effects("all").plain and parse_effects("photometric").plain is False
    for name in ("plain", "exposure", "white_balance", "gamma", "noise", "jpeg", "calibration"):
        assert CaptureEffects.only(name).names() == [name]  # names() inverts only()
    assert len(parse_effects("all").names()) == 7 and "plain" not in parse_effects("photometric").names()


def test_plain_walls_lose_their_texture_but_keep_their_shading():
    rig = builtin_rig("triangle")
    scene = make_scene(5, "indoor", rig)
    plain = plain_scene(scene, 5, CaptureEffects.only("plain"))
    assert plain.primitives == scene.primitives  # geometry unchanged
    walls = [int(m) for m in np.atleast_1d(scene.primitives[0].materials)]
    assert all(plain.materials[m].contrast == pytest.approx(0.04) for i, m in enumerate(walls) if i != 3)
    assert plain.materials[walls[3]].contrast == 1.0  # the floor keeps its texture
    objects = {int(m) for p in scene.primitives[1:] for m in np.atleast_1d(getattr(p, "materials", getattr(p, "material", [])))}
    changed = sum(plain.materials[m].contrast != 1.0 for m in objects - set(walls))
    assert changed == round(len(objects - set(walls)) / 3)
    a = render_rig(scene, rig, 64)[rig.reference][0].astype(float).mean(-1)
    b = render_rig(plain, rig, 64)[rig.reference][0].astype(float).mean(-1)
    # pixel-to-pixel texture drops; the smooth shading stays (the plain image is far from flat)
    rough = lambda x: np.abs(np.diff(x, axis=1)).mean()  # noqa: E731
    assert rough(b) < 0.7 * rough(a) and b.std() > 0.5 * a.std()


def test_synth_cli_writes_the_rig_file_with_the_error_and_the_exact_one(tmp_path, capsys):
    assert main(["synth", "--rig", "triangle", "--scenes", "1", "--height", "16", "--out", str(tmp_path),
                 "--capture", "calibration,noise", "--kind", "indoor"]) == 0
    folder = next((tmp_path / "train").iterdir())
    written, exact = (json.loads((folder / f).read_text()) for f in ("rig.json", "rig_exact.json"))
    rot = {c["name"]: np.array(c["rotation"]) for c in written["cameras"]}
    rot0 = {c["name"]: np.array(c["rotation"]) for c in exact["cameras"]}
    angles = [rotation_angle_deg(rot[n] @ rot0[n].T) for n in rot]
    assert sorted(a > 0.05 for a in angles) == [False, True, True]
    assert main(["synth", "--rig", "triangle", "--out", str(tmp_path / "x"), "--capture", "bogus"]) == 2
    assert "--capture" in capsys.readouterr().err


def test_frames_of_a_recording_share_the_tones_and_not_the_noise():
    import numpy as np

    from mcpdepth.synth.capture import CaptureEffects, photometric

    img = np.full((16, 32, 3), 120, np.uint8)
    fx = CaptureEffects(jpeg_quality=None)
    a0, a1, a2 = (photometric(img, 7, 1, fx, frame=f).astype(float) for f in (0, 1, 2))
    assert np.array_equal(photometric(img, 7, 1, fx), a0.astype(np.uint8))  # frame 0 is the single capture
    assert abs(a0.mean() - a1.mean()) < 0.5 and abs(a1.mean() - a2.mean()) < 0.5  # same gain and tone curve
    assert 2.0 < np.std(a1 - a2) / np.sqrt(2) < 3.0  # fresh noise of sigma 2.5 in each frame
