"""PLY writer/reader: binary round trip, colors, non-finite points, atomic write, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.errors import InputError
from mcpdepth.io.ply import read_ply, write_ply


def test_round_trip_binary_with_colors(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)).astype(np.float32)
    cols = rng.integers(0, 256, (500, 3), dtype=np.uint8)
    path = write_ply(tmp_path / "a.ply", pts, cols)
    header = path.read_bytes()[:200]
    assert b"format binary_little_endian 1.0" in header and b"element vertex 500" in header
    p2, c2 = read_ply(path)
    assert np.array_equal(p2, pts) and np.array_equal(c2, cols)
    # 3 floats + 3 bytes per vertex after the header
    assert len(path.read_bytes()) == path.read_bytes().index(b"end_header\n") + 11 + 500 * 15


def test_drops_non_finite_points_and_their_colors(tmp_path):
    pts = np.array([[0, 0, 1], [np.nan, 0, 0], [1, 2, 3], [np.inf, 0, 0]], np.float64)
    cols = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12]], np.uint8)
    p, c = read_ply(write_ply(tmp_path / "b.ply", pts, cols))
    assert np.array_equal(p, [[0, 0, 1], [1, 2, 3]])
    assert np.array_equal(c, [[1, 2, 3], [7, 8, 9]])


def test_uncolored_and_ascii(tmp_path):
    p, c = read_ply(write_ply(tmp_path / "c.ply", np.eye(3)))
    assert c is None and np.array_equal(p, np.eye(3, dtype=np.float32))
    ascii_ply = tmp_path / "d.ply"
    ascii_ply.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                         "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
                         "end_header\n0 1 2 10 20 30\n3 4 5 40 50 60\n")
    p, c = read_ply(ascii_ply)
    assert np.array_equal(p, [[0, 1, 2], [3, 4, 5]]) and np.array_equal(c, [[10, 20, 30], [40, 50, 60]])


def test_mismatched_colors_and_bad_files(tmp_path):
    with pytest.raises(ValueError):
        write_ply(tmp_path / "e.ply", np.zeros((3, 3)), np.zeros((2, 3), np.uint8))
    assert not list(tmp_path.iterdir())  # nothing half-written
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a ply")
    with pytest.raises(InputError, match="bad.ply"):
        read_ply(bad)
    with pytest.raises(InputError, match="missing.ply"):
        read_ply(tmp_path / "missing.ply")


def test_unwritable_folder_is_an_input_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError):
        write_ply(blocker / "out.ply", np.zeros((1, 3)))
