"""Skyline extrusions: a plain facade whose inside matched too near is read from its roof line against the sky,
upright or tilted, about either sign of up; a measured pixel well in front ends its column; a roof line that is
not level, a roof too far to range, a textured segment and a scene without sky get nothing; the upright
resampling and its inverse; bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.fusion.skyline import skyline_extrusions, upright_resampling
from mcpdepth.geometry.erp import ERP

GRID = ERP(256, 512)
SKY, FACADE, GROUND = 0, 1, 2


def _rotation(axis, angle_deg: float) -> np.ndarray:
    """Rotation by ``angle_deg`` about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(angle_deg)
    return np.eye(3) + np.sin(a) * cross + (1 - np.cos(a)) * cross @ cross


def _street(rotation: np.ndarray | None = None, roof_slope: float = 0.0):
    """A facade z = 10 m (|x| <= 6 m, up to 8 m above the camera, plus ``roof_slope`` * x) over a ground 1.5 m
    below, the sky above, seen by a camera with camera-to-street ``rotation`` (street frame: y down).
    Returns ``(range, labels, up)``, ``up`` in the camera frame."""
    rot = np.eye(3) if rotation is None else np.asarray(rotation, float)
    rays = GRID.rays()[0] @ rot.T  # street frame
    x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = np.where(z > 1e-6, 10.0 / z, np.inf)
        t_ground = np.where(y > 1e-6, 1.5 / y, np.inf)
    hit = np.isfinite(t_wall)
    px, py = np.where(hit, t_wall * x, np.inf), np.where(hit, t_wall * y, np.inf)
    wall = hit & (np.abs(px) <= 6.0) & (py >= -8.0 - roof_slope * np.where(hit, px, 0.0)) & (t_wall < t_ground)
    labels = np.where(wall, FACADE, np.where(np.isfinite(t_ground), GROUND, SKY)).astype(np.int32)
    rng = np.where(wall, t_wall, np.where(labels == GROUND, t_ground, 0.0)).astype(np.float32)
    return rng, labels, rot.T @ np.array([0.0, -1.0, 0.0])


def _matched(rng: np.ndarray, labels: np.ndarray, near: float = 0.7):
    """What a window matcher gives: the facade's range right along its rim with the sky (and spread 2 px into
    the sky), ``near`` times it inside; the ground measured."""
    facade = labels == FACADE
    sky = labels == SKY
    rim = np.zeros_like(facade)
    for dy in range(-3, 4):  # within 3 rows of the sky (the roof line), either side
        for dx in (-1, 0, 1):
            rim |= np.roll(np.roll(sky, dy, axis=0), dx, axis=1)
    roof = facade & rim
    spread = sky & np.roll(facade, -2, axis=0)  # sky 2 rows above the facade: the roof's range carried into it
    depth = np.where(roof, rng, np.where(facade, near * rng, 0.0))
    depth = np.where(labels == GROUND, rng, depth)
    depth = np.where(spread, np.roll(rng, -2, axis=0), depth).astype(np.float32)  # the range 2 rows below
    measured = labels == GROUND
    return depth, measured


def _extrude(rng, labels, up, depth=None, measured=None, **kw):
    if depth is None:
        depth, measured = _matched(rng, labels)
    plain = labels == FACADE
    return skyline_extrusions(depth, measured, labels, GRID, plain, labels == SKY, up, **kw)


def _below_roof(labels: np.ndarray) -> np.ndarray:
    """The facade's pixels more than 4 px under its roof line (in the upright image)."""
    facade = labels == FACADE
    sky_near = np.zeros_like(facade)
    for dy in range(1, 5):
        sky_near |= np.roll(labels == SKY, dy, axis=0)
    return facade & ~sky_near


def test_a_facade_matched_too_near_inside_is_read_from_its_roof_line():
    rng, labels, up = _street()
    out = _extrude(rng, labels, up)
    assert out.shape == GRID.shape and out.dtype == np.float32
    inside = _below_roof(labels)
    filled = inside & (out > 0)
    assert filled.sum() > 0.85 * inside.sum()
    rel = np.abs(out[filled] / rng[filled] - 1)
    assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.03, (np.median(rel), np.percentile(rel, 95))
    assert not out[labels != FACADE].any()  # the sky and the ground get nothing
    np.testing.assert_allclose(_extrude(rng, labels, -up), out)  # up's sign: the sky's side is taken


def test_a_tilted_rig_reads_the_same_facade():
    rotation = _rotation([1.0, 0.3, 0.6], 150.0)  # nearly upside down: the sky lies below in the image
    rng, labels, up = _street(rotation)
    assert np.degrees(np.arccos(up @ [0.0, -1.0, 0.0])) > 120
    out = _extrude(rng, labels, up)
    facade = labels == FACADE
    filled = facade & (out > 0)
    assert filled.sum() > 0.75 * facade.sum()
    rel = np.abs(out[filled] / rng[filled] - 1)
    # the upright resampling is nearest-neighbour: a roof pixel may read its neighbour's row
    assert np.median(rel) < 0.02 and np.percentile(rel, 95) < 0.06, (np.median(rel), np.percentile(rel, 95))


def test_a_measured_pixel_well_in_front_ends_its_column():
    rng, labels, up = _street()
    depth, measured = _matched(rng, labels)
    el = np.degrees(np.arcsin(GRID.rays()[0] @ up))
    az = np.degrees(np.arctan2(GRID.rays()[0][..., 0], GRID.rays()[0][..., 2]))
    band = (labels == FACADE) & (np.abs(el - 10) < 0.5) & (np.abs(az) < 10)  # something in front, 10 deg up
    depth = np.where(band, 0.5 * rng, depth).astype(np.float32)
    out = _extrude(rng, labels, up, depth, measured | band)
    columns = band.any(axis=0)
    under = (labels == FACADE) & (el < 9) & columns[None, :]
    over = (labels == FACADE) & (el > 11) & columns[None, :] & _below_roof(labels)
    assert not out[under].any()
    assert (out[over] > 0).mean() > 0.95
    free = _extrude(rng, labels, up, depth, measured | band, stop=0)  # no stop: the extrusion runs on
    assert (free[under] > 0).mean() > 0.95


def test_a_roof_line_that_is_not_level_is_no_facade():
    rng, labels, up = _street(roof_slope=1.0)  # its top rises 6 m across it: a sphere's cap, a slope
    assert not _extrude(rng, labels, up).any()


def test_a_roof_too_far_to_range_a_textured_segment_or_no_sky_give_nothing():
    rng, labels, up = _street()
    depth, measured = _matched(rng, labels)
    assert not _extrude(rng, labels, up, max_range=5.0).any()  # the roof is 13 m away
    assert _extrude(rng, labels, up, max_range=50.0).any()
    textured = np.zeros(GRID.shape, bool)
    assert not skyline_extrusions(depth, measured, labels, GRID, textured, labels == SKY, up).any()
    assert not skyline_extrusions(depth, measured, labels, GRID, labels == FACADE, textured, up).any()


def test_upright_resampling_is_the_identity_when_upright_and_inverts_itself_when_tilted():
    same_f, same_b = upright_resampling(GRID, np.array([0.0, -1.0, 0.0]))
    np.testing.assert_array_equal(same_f, np.arange(GRID.height * GRID.width))
    np.testing.assert_array_equal(same_b, same_f)
    rotation = _rotation([0.2, 1.0, 0.9], 40.0)
    up = rotation.T @ np.array([0.0, -1.0, 0.0])
    forward, backward = upright_resampling(GRID, up)
    rays = GRID.rays()[0].reshape(-1, 3)
    # an upright pixel's camera pixel looks where the upright frame says: its up component is the row's elevation
    el_upright = np.arcsin(-rays[:, 1])
    el_camera = np.arcsin(np.clip(rays[forward] @ up, -1, 1))
    pixel = np.pi / GRID.height
    assert np.abs(el_camera - el_upright).max() < pixel
    # there and back lands within a pixel of the start (nearest neighbour both ways)
    back = rays[forward[backward]]
    assert np.degrees(np.arccos(np.clip((back * rays).sum(-1), -1, 1))).max() < 2 * np.degrees(pixel) + 1e-6


def test_bad_inputs_are_refused():
    rng, labels, up = _street()
    depth, measured = _matched(rng, labels)
    plain, sky = labels == FACADE, labels == SKY
    with pytest.raises(ValueError, match="must all be"):
        skyline_extrusions(depth[:-1], measured, labels, GRID, plain, sky, up)
    with pytest.raises(ValueError, match="plain and sky"):
        skyline_extrusions(depth, measured, labels, GRID, plain[:, :-1], sky, up)
    with pytest.raises(ValueError, match="level"):
        skyline_extrusions(depth, measured, labels, GRID, plain, sky, up, level=0)
    with pytest.raises(ValueError, match="reach"):
        skyline_extrusions(depth, measured, labels, GRID, plain, sky, up, reach=0)
    with pytest.raises(ValueError):
        skyline_extrusions(depth, measured, labels, GRID, plain, sky, np.zeros(3))
