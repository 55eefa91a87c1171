"""OpenEXR through the OpenEXR package: round trips in every compression 3D60's files may use, half floats,
channel order, and 3D60 depth files as they may ship (compressed, half float, inf where invalid)."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.errors import InputError
from mcpdepth.io.exr import COMPRESSIONS, read_exr, write_exr


def _depth(h: int = 16, w: int = 32) -> np.ndarray:
    return np.random.default_rng(0).uniform(0.5, 19.0, (h, w)).astype(np.float32)


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_round_trip_is_exact_in_every_compression(tmp_path, compression):
    d = _depth()
    out = read_exr(write_exr(tmp_path / "d.exr", d, compression))
    assert out.dtype == np.float32 and out.shape == d.shape
    np.testing.assert_array_equal(out, d)


def test_half_float_is_read_as_float32_within_half_precision(tmp_path):
    d = _depth()
    out = read_exr(write_exr(tmp_path / "h.exr", d, "piz", half=True))
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, d, rtol=2 ** -10)  # half's 10-bit mantissa
    assert not np.array_equal(out, d)  # it really was stored as half


def test_rgb_channels_come_back_in_rgb_order(tmp_path):
    img = np.stack([np.full((4, 5), v, np.float32) for v in (1.0, 2.0, 3.0)], axis=-1)
    out = read_exr(write_exr(tmp_path / "n.exr", img))
    assert out.shape == (4, 5, 3) and out[0, 0].tolist() == [1.0, 2.0, 3.0]


def test_3d60_depth_compressed_half_float_with_invalid_pixels(tmp_path):
    from mcpdepth.datasets.threed60 import read_depth

    d = _depth()
    d[0, :4] = np.inf  # 3D60's invalid
    d[1, 0] = 25.0  # beyond its 20 m
    out = read_depth(write_exr(tmp_path / "0_x_depth_0_Left_Down_0.0.exr", d, "zip", half=True))
    assert (out[0, :4] == 0).all() and out[1, 0] == 0
    ok = np.isfinite(d) & (d <= 20)
    np.testing.assert_allclose(out[ok], d[ok], rtol=2 ** -10)


def test_bad_files_are_one_line_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_exr(tmp_path / "missing.exr")
    (tmp_path / "junk.exr").write_bytes(b"not an exr at all")
    with pytest.raises(InputError, match="not a readable OpenEXR file") as e:
        read_exr(tmp_path / "junk.exr")
    assert "\n" not in str(e.value)


def test_bad_arguments():
    with pytest.raises(ValueError, match="compression"):
        write_exr("/tmp/never.exr", _depth(), "lzw")
    with pytest.raises(ValueError, match="takes"):
        write_exr("/tmp/never.exr", np.zeros((2, 2, 2), np.float32))
