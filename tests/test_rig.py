"""Rig files: every validation error (one line, naming the file), re-orthonormalization, pair frames."""

import itertools
import json
import math

import numpy as np
import pytest

from mcpdepth.errors import InputError
from mcpdepth.rig import load_rig, make_rig, pair_rotation


def cam(name, position, rotation=None, **extra):
    return {"name": name, "model": "erp", "position": list(position),
            "rotation": (np.eye(3) if rotation is None else np.asarray(rotation)).tolist(), **extra}


def write(tmp_path, data, name="rig.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_valid_rig_round_trips(tmp_path):
    data = {"reference": "b", "cameras": [cam("a", (0, 0, 0), image="a.png"), cam("b", (0.5, 0, 0), rot_z(0.3))]}
    rig = load_rig(write(tmp_path, data))
    assert rig.names == ["a", "b"] and rig.reference == "b" and rig.reference_camera.name == "b"
    np.testing.assert_allclose(rig.camera("b").rotation, rot_z(0.3), atol=1e-15)
    assert rig.image_path(rig.camera("a")) == tmp_path / "a.png" and rig.image_path(rig.camera("b")) is None
    assert load_rig(write(tmp_path, rig.to_json(), "again.json")).to_json() == rig.to_json()
    # the reference defaults to the first camera
    assert load_rig(write(tmp_path, {"cameras": data["cameras"]}, "noref.json")).reference == "a"


BAD = {
    "one camera": ({"cameras": [cam("a", (0, 0, 0))]}, "at least 2 cameras"),
    "no cameras": ({"cameras": []}, "at least 2 cameras"),
    "cameras not a list": ({"cameras": {"a": 1}}, "missing field: cameras"),
    "not an object": ([1, 2], "JSON object"),
    "duplicate names": ({"cameras": [cam("a", (0, 0, 0)), cam("a", (1, 0, 0))]}, "duplicate camera name"),
    "too close": ({"cameras": [cam("a", (0, 0, 0)), cam("b", (0.0005, 0, 0))]}, "< 1 mm"),
    "reflection": ({"cameras": [cam("a", (0, 0, 0)), cam("b", (1, 0, 0), np.diag([1, 1, -1]))]}, "determinant -1"),
    "scaled": ({"cameras": [cam("a", (0, 0, 0)), cam("b", (1, 0, 0), 1.1 * np.eye(3))]}, "not a rotation"),
    "singular": ({"cameras": [cam("a", (0, 0, 0)), cam("b", (1, 0, 0), np.zeros((3, 3)))]}, "not a rotation"),
    "sheared": ({"cameras": [cam("a", (0, 0, 0)), cam("b", (1, 0, 0), [[1, 0.01, 0], [0, 1, 0], [0, 0, 1]])]},
                "not a rotation"),
    "nan position": ({"cameras": [cam("a", (0, 0, 0)), cam("b", (float("nan"), 0, 0))]}, "NaN or infinity"),
    "inf rotation": ({"cameras": [cam("a", (0, 0, 0)),
                                  cam("b", (1, 0, 0), [[float("inf"), 0, 0], [0, 1, 0], [0, 0, 1]])]}, "NaN or infinity"),
    "short position": ({"cameras": [cam("a", (0, 0)), cam("b", (1, 0, 0))]}, "shape (3,)"),
    "text position": ({"cameras": [cam("a", ("x", 0, 0)), cam("b", (1, 0, 0))]}, "must be numbers"),
    "missing rotation": ({"cameras": [{"name": "a", "model": "erp", "position": [0, 0, 0]}, cam("b", (1, 0, 0))]},
                         "missing field(s): rotation"),
    "missing name and model": ({"cameras": [{"position": [0, 0, 0], "rotation": np.eye(3).tolist()},
                                            cam("b", (1, 0, 0))]}, "missing field(s): name, model"),
    "unknown model": ({"cameras": [cam("a", (0, 0, 0)), {**cam("b", (1, 0, 0)), "model": "kannala"}]},
                      "unknown camera model 'kannala'"),
    "empty name": ({"cameras": [cam("", (0, 0, 0)), cam("b", (1, 0, 0))]}, "non-empty string"),
    "image not a string": ({"cameras": [cam("a", (0, 0, 0), image=3), cam("b", (1, 0, 0))]}, "path string"),
    "camera not an object": ({"cameras": [3, cam("b", (1, 0, 0))]}, "must be an object"),
    "reference not in rig": ({"reference": "zz", "cameras": [cam("a", (0, 0, 0)), cam("b", (1, 0, 0))]},
                             "reference camera 'zz' is not in the rig"),
    "reference not a name": ({"reference": 3, "cameras": [cam("a", (0, 0, 0)), cam("b", (1, 0, 0))]},
                             "reference must be a camera name"),
    "bad json": ('{"cameras": [', "not valid JSON (line 1"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_validation_errors_are_one_line_naming_the_file(tmp_path, case):
    data, message = BAD[case]
    path = write(tmp_path, data)
    with pytest.raises(InputError) as err:
        load_rig(path)
    text = str(err.value)
    assert message in text and text.startswith(f"{path}: ") and "\n" not in text
    assert err.value.path == str(path)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(InputError, match="rig file not found") as err:
        load_rig(tmp_path / "nope.json")
    assert err.value.path == str(tmp_path / "nope.json")
    with pytest.raises(InputError, match="cannot read rig file"):
        load_rig(tmp_path)  # a folder
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="cannot read rig file"):
        load_rig(binary)


def test_unknown_camera_names():
    rig = make_rig({"a": (0, 0, 0), "b": (1, 0, 0)})
    with pytest.raises(InputError, match="no camera named 'c'"):
        rig.camera("c")
    with pytest.raises(InputError, match="two different cameras"):
        rig.pair("a", "a")


def test_rounded_rotations_are_reorthonormalized(tmp_path):
    exact = rot_z(0.7) @ np.array([[1, 0, 0], [0, 0.6, -0.8], [0, 0.8, 0.6]])
    rounded = np.round(exact, 4)  # what a hand-written file holds: |R^T R - I| ~ 1e-4
    assert np.abs(rounded.T @ rounded - np.eye(3)).max() > 1e-6
    rig = load_rig(write(tmp_path, {"cameras": [cam("a", (0, 0, 0)), cam("b", (1, 0, 0), rounded)]}))
    r = rig.camera("b").rotation
    assert np.abs(r.T @ r - np.eye(3)).max() < 1e-12 and np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    assert np.abs(r - exact).max() < 1e-4  # the nearest rotation, not some other one
    # an exact rotation is kept as is
    exact_rig = load_rig(write(tmp_path, {"cameras": [cam("a", (0, 0, 0)), cam("b", (1, 0, 0), exact)]}, "e.json"))
    np.testing.assert_array_equal(exact_rig.camera("b").rotation, exact)


def test_camera_arrays_are_frozen_copies():
    pos = np.array([1.0, 0.0, 0.0])
    rig = make_rig({"a": (0, 0, 0), "b": pos})
    assert not rig.camera("b").position.flags.writeable
    pos[0] = 5.0  # the caller's array stays writable and the rig is unaffected
    assert rig.camera("b").position[0] == 1.0


# ------------------------------------------------------------------ pair frames

def assert_rotation(r):
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


def test_all_pairs_in_file_order():
    names = ["c0", "c1", "c2", "c3", "c4"]
    gen = np.random.default_rng(0)
    rig = make_rig({n: gen.normal(size=3) for n in names})
    pairs = rig.pairs()
    assert len(pairs) == len(names) * (len(names) - 1) // 2
    assert [(p.left.name, p.right.name) for p in pairs] == list(itertools.combinations(names, 2))
    assert [p.index for p in pairs] == list(range(len(pairs)))
    for p in pairs:
        b = p.right.position - p.left.position
        assert p.baseline == pytest.approx(np.linalg.norm(b))
        assert p.name == f"{p.left.name}-{p.right.name}"


def test_baseline_is_the_pair_x_axis_and_right_is_at_plus_x():
    gen = np.random.default_rng(1)
    for _ in range(20):
        rots = {n: _random_rotation(gen) for n in "ab"}
        rig = make_rig({"a": gen.normal(size=3), "b": gen.normal(size=3)}, rotations=rots)
        pair = rig.pairs()[0]
        assert_rotation(pair.rotation)
        b = pair.right.position - pair.left.position
        np.testing.assert_allclose(pair.rotation[:, 0], b / np.linalg.norm(b), atol=1e-12)
        # in the pair frame, R sits at +baseline on x
        np.testing.assert_allclose(pair.rotation.T @ b, [pair.baseline, 0, 0], atol=1e-12)
        # camera_to_pair composes camera-to-rig and rig-to-pair
        ray = gen.normal(size=3)
        np.testing.assert_allclose(pair.left_to_pair @ ray, pair.rotation.T @ (pair.left.rotation @ ray), atol=1e-12)
        np.testing.assert_allclose(pair.right_to_pair @ ray, pair.rotation.T @ (pair.right.rotation @ ray), atol=1e-12)
        # the reversed pair has the opposite x axis
        np.testing.assert_allclose(rig.pair("b", "a").rotation[:, 0], -pair.rotation[:, 0], atol=1e-12)


def test_roll_follows_the_left_cameras_down_axis():
    # a level pair: y is L's down axis, z = x × y; the pair image is upright in its middle
    r = pair_rotation((0, 0, 0), (1, 0, 0), np.eye(3))
    np.testing.assert_allclose(r, np.eye(3), atol=1e-15)
    r = pair_rotation((0, 0, 0), (0, 0, 2), np.eye(3))  # baseline forward
    np.testing.assert_allclose(r[:, 1], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(r[:, 2], [-1, 0, 0], atol=1e-15)
    # a tilted baseline (40° from down): y is down made perpendicular to it
    b = np.array([math.sin(math.radians(40)), math.cos(math.radians(40)), 0])
    r = pair_rotation((0, 0, 0), b, np.eye(3))
    down = np.array([0, 1, 0]) - b[1] * b
    np.testing.assert_allclose(r[:, 1], down / np.linalg.norm(down), atol=1e-12)
    assert_rotation(r)
    # L's own orientation decides: a camera rolled by 90° about z has "down" along -x
    rolled = rot_z(math.pi / 2)
    r = pair_rotation((0, 0, 0), (0, 0, 1), rolled)
    np.testing.assert_allclose(r[:, 1], rolled[:, 1], atol=1e-12)


def test_roll_of_top_bottom_pairs_uses_the_forward_axis():
    # baseline within 30° of L's down (or up) axis: z is L's forward made perpendicular, y = z × x
    for b in ([0, 1, 0], [0, -1, 0], [math.sin(math.radians(25)), math.cos(math.radians(25)), 0]):
        b = np.asarray(b, float)
        r = pair_rotation((0, 0, 0), b, np.eye(3))
        assert_rotation(r)
        fwd = np.array([0, 0, 1.0]) - b[2] * b
        np.testing.assert_allclose(r[:, 2], fwd / np.linalg.norm(fwd), atol=1e-12)
    r = pair_rotation((0, 0, 0), (0, 1, 0), np.eye(3))  # 360SD-Net style: down
    np.testing.assert_allclose(r, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    # just outside 30° the down axis is used again
    b = np.array([math.sin(math.radians(31)), math.cos(math.radians(31)), 0])
    r = pair_rotation((0, 0, 0), b, np.eye(3))
    down = np.array([0, 1, 0]) - b[1] * b
    np.testing.assert_allclose(r[:, 1], down / np.linalg.norm(down), atol=1e-12)


def _random_rotation(gen):
    q, r = np.linalg.qr(gen.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q
