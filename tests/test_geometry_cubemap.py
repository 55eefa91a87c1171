"""Cubemap layouts and faces, and a cross-check against py360convert (a test-only dependency).

py360convert's conventions, mapped explicitly here:
- its 3D frame has y up (x right, z forward): ``xyz_py = (x, -y, z)`` of ours;
- its ERP pixels are ours: ``coor_x = (lon / 2π + 0.5) W - 0.5``, ``coor_y = (-lat / π + 0.5) H - 0.5``;
- its faces are ours in order (F R B L U D) and orientation, and its dice is ours; but it spreads a face's
  S samples edge to edge (``linspace(-0.5, 0.5, S)``), so its sample ``a`` is our fractional face
  coordinate ``a S / (S - 1) - 0.5``.
"""

from dataclasses import dataclass

import numpy as np
import pytest

from mcpdepth.geometry import ERP, Cubemap, build_map, remap
from mcpdepth.geometry.base import Projection
from mcpdepth.geometry.cubemap import FACE_NAMES



@pytest.fixture
def py360():
    """py360convert, for the cross-checks only: without it they skip (reason printed) and the rest still run."""
    return pytest.importorskip("py360convert", reason="py360convert (a test dependency: pip install -e .[test]) "
                                                      "is not installed")

PY_TO_OURS = np.diag([1.0, -1.0, 1.0])


def smooth_erp(height: int, channels: int = 3) -> np.ndarray:
    """A float32 ERP image that is a smooth function of the ray (no seam, no pole singularity), in [0, 1]."""
    rays, _ = ERP(height, 2 * height).rays()
    x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
    chans = [0.5 + 0.3 * x + 0.15 * y * z, 0.5 + 0.25 * y - 0.2 * x * x, 0.5 + 0.3 * z + 0.1 * x * y][:channels]
    return np.stack(chans, -1).astype(np.float32)


def test_layout_sizes_and_empty_cells():
    dice = Cubemap.from_face_size(5, "dice")
    hor = Cubemap.from_face_size(5, "horizontal")
    assert dice.shape == (15, 20) and hor.shape == (5, 30) and dice.face_size == hor.face_size == 5
    _, valid = dice.rays()
    cells = valid.reshape(3, 5, 4, 5).all(axis=(1, 3))
    expected = np.array([[0, 1, 0, 0], [1, 1, 1, 1], [0, 1, 0, 0]], bool)
    assert np.array_equal(cells, expected)
    assert not valid.reshape(3, 5, 4, 5).any(axis=(1, 3))[~expected].any()  # empty cells wholly invalid
    assert hor.rays()[1].all()
    with pytest.raises(ValueError):
        Cubemap(15, 21, "dice")
    with pytest.raises(ValueError):
        Cubemap(5, 30, "cross")


def test_each_face_sees_its_own_sixth_of_the_sphere():
    cube = Cubemap.from_face_size(8, "dice")
    axes = {"F": (2, 1), "R": (0, 1), "B": (2, -1), "L": (0, -1), "U": (1, -1), "D": (1, 1)}
    rays, valid = cube.rays()
    for name, (axis, sign) in axes.items():
        r0, c0 = cube.face_origin(name)
        face = rays[r0:r0 + 8, c0:c0 + 8]
        assert valid[r0:r0 + 8, c0:c0 + 8].all()
        # the face's axis dominates every ray of the face
        assert (sign * face[..., axis] > np.abs(np.delete(face, axis, -1)).max(-1)).all()
    assert FACE_NAMES == ("F", "R", "B", "L", "U", "D")


def test_dice_faces_meet_their_neighbours():
    """Across every shared edge of the dice, the two boundary pixels' rays are one pixel apart."""
    s = 16
    cube = Cubemap.from_face_size(s, "dice")
    rays, _ = cube.rays()
    step = 2 * np.arctan(1 / s)  # angle of one pixel at a face edge center, roughly
    edges = [(rays[s - 1, s:2 * s], rays[s, s:2 * s]),  # U | F
             (rays[2 * s - 1, s:2 * s], rays[2 * s, s:2 * s]),  # F | D
             (rays[s:2 * s, s - 1], rays[s:2 * s, s]),  # L | F
             (rays[s:2 * s, 2 * s - 1], rays[s:2 * s, 2 * s]),  # F | R
             (rays[s:2 * s, 3 * s - 1], rays[s:2 * s, 3 * s]),  # R | B
             (rays[s:2 * s, 4 * s - 1], rays[s:2 * s, 0])]  # B | L across the image edge
    for a, b in edges:
        ang = np.arccos(np.clip((a * b).sum(-1), -1, 1))
        assert ang.max() < 1.01 * step


def test_erp_cubemap_erp_round_trip_on_a_smooth_image():
    img = smooth_erp(64)
    erp = ERP(64, 128)
    for layout in ("dice", "horizontal"):
        cube = Cubemap.from_face_size(32, layout)
        c = remap(img, build_map(erp, cube))
        back = remap(c, build_map(cube, erp))
        # exact values on the cubemap, and back on the ERP grid
        rays, valid = cube.rays()
        x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
        truth = 0.5 + 0.3 * x + 0.15 * y * z
        assert np.abs(c[..., 0] - truth)[valid].max() < 4e-3
        assert (c[~valid] == 0).all()
        err = np.abs(back - img)
        # bilinear twice plus the half-pixel clamp at face edges: < 1 % of the range, mean far smaller
        assert err.max() < 1e-2 and err.mean() < 1e-3


@dataclass(frozen=True)
class Py360Horizon(Projection):
    """py360convert's horizontal cube (S rows x 6S columns) as a destination: its own sample rays."""

    def pixel_to_ray(self, u, v):
        from py360convert import utils

        xyz = np.asarray(utils.xyzcube(self.height), dtype=np.float64)
        rays = xyz[np.asarray(v, dtype=np.int64), np.asarray(u, dtype=np.int64)] @ PY_TO_OURS
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True), np.ones(np.shape(u), bool)


@pytest.mark.parametrize("s", [8, 15])
def test_py360_faces_land_on_our_faces(s, py360):
    """Its face k sample (row r, col c) is our face k at fractional (c S/(S-1) - 0.5, r S/(S-1) - 0.5)."""
    xyz = np.asarray(py360.utils.xyzcube(s), dtype=np.float64) @ PY_TO_OURS
    rays = xyz / np.linalg.norm(xyz, axis=-1, keepdims=True)
    ours = Cubemap.from_face_size(s, "horizontal")
    u, v, ok = ours.ray_to_pixel(rays)
    assert ok.all()
    r, c = np.meshgrid(np.arange(s), np.arange(6 * s), indexing="ij")
    k, cl = np.divmod(c, s)
    exp_u = k * s + np.clip(cl * s / (s - 1) - 0.5, 0, s - 1)  # ray_to_pixel clamps to the face's pixel centers
    exp_v = np.clip(r * s / (s - 1) - 0.5, 0, s - 1)
    interior = (cl > 0) & (cl < s - 1) & (r > 0) & (r < s - 1)  # edge samples lie on two faces at once
    np.testing.assert_allclose(u[interior], exp_u[interior], atol=1e-6)
    np.testing.assert_allclose(v[interior], exp_v[interior], atol=1e-6)
    # edge samples: on this face or the neighbouring one, but on an edge pixel of a face either way
    s_u, s_v = np.mod(u, s), np.mod(v, s)
    assert np.all(np.isclose(s_u, 0) | np.isclose(s_u, s - 1) | np.isclose(s_v, 0) | np.isclose(s_v, s - 1)
                  | interior)


def test_py360_erp_pixel_convention_is_ours(py360):
    s, h, w = 12, 24, 48
    xyz = np.asarray(py360.utils.xyzcube(s), dtype=np.float64)
    uv = py360.utils.xyz2uv(xyz)
    cx, cy = (c[..., 0] for c in py360.utils.uv2coor(*uv, h, w))
    u, v, ok = ERP(h, w).ray_to_pixel(xyz @ PY_TO_OURS)
    du = np.abs(u - cx)
    np.testing.assert_allclose(np.minimum(du, w - du), 0, atol=1e-5)
    np.testing.assert_allclose(v, cy, atol=1e-5)


@pytest.mark.parametrize("layout, py_format", [("dice", "dice"), ("horizontal", "horizon")])
def test_e2c_values_match_py360convert(layout, py_format, py360):
    """Our remap at py360convert's sample rays gives its e2c values; our own cubemap agrees in the face interiors."""
    s, h = 16, 48
    img = smooth_erp(h)
    theirs = py360.e2c(img, face_w=s, mode="bilinear", cube_format="horizon")
    mine = remap(img, build_map(ERP(h, 2 * h), Py360Horizon(s, 6 * s)))
    # py360convert converts its maps to OpenCV fixed point (1/32 pixel) where we keep float32 maps, and
    # pads the poles with the row rolled by half a turn where we replicate the edge row: small differences
    diff = np.abs(theirs - mine)
    away_from_poles = np.ones((s, 6 * s), bool)
    for k in (4, 5):  # U and D face centers look at the poles
        away_from_poles[s // 2 - 2:s // 2 + 2, k * s + s // 2 - 2:k * s + s // 2 + 2] = False
    assert diff[away_from_poles].max() < 6e-4
    assert diff.max() < 1e-3
    # our cubemap in the same layout: py360convert's dice places the faces where ours does (each cell's
    # mean matches the same cell of theirs and no other; samples differ by < 0.5 px, so means nearly agree)
    cube = Cubemap.from_face_size(s, layout)
    ours = remap(img, build_map(ERP(h, 2 * h), cube))
    theirs_layout = py360.e2c(img, face_w=s, mode="bilinear", cube_format=py_format)
    assert theirs_layout.shape == ours.shape
    cells = [cube.face_origin(k) for k in range(6)]
    mean_ours = np.array([ours[r:r + s, c:c + s].mean((0, 1)) for r, c in cells])
    mean_theirs = np.array([theirs_layout[r:r + s, c:c + s].mean((0, 1)) for r, c in cells])
    dist = np.abs(mean_ours[:, None] - mean_theirs[None]).sum(-1)
    off = dist + np.eye(6) * 1e9
    assert dist.diagonal().max() < 2e-2 and off.min() > 5 * dist.diagonal().max()
