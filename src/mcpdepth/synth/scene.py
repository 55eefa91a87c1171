"""Procedural scenes, deterministic by seed: indoor rooms with furniture-like primitives, outdoor streets.

A :class:`Scene` lives in the rig frame (m; x right, y down, z forward): its primitives, their materials,
the light and the sky. Rays that hit nothing (outdoor: the sky) get range ``max_range``
(1000 m outdoors, as Deep360's sky), and :func:`sky_mask` flags them so evaluation can leave them out.

- ``indoor``: a closed room (walls, floor, ceiling; 3.5-9 m wide, 2.5-3.5 m high) around the cameras,
  with boxes, tables, spheres, cylinders and thin wall panels; a ceiling light.
- ``outdoor``: a ground plane 1.5-2.2 m below the cameras, 25-45 buildings 12-100 m away with window
  facades, trees, cars, poles and boulders 3-40 m away; sun light; sky beyond.

No primitive comes within ``clearance`` (default 0.3 m) of a camera center or of the middle of a
baseline: the scene is built around the rig's camera positions (by default those of all built-in rigs).
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..rig import Rig
from .primitives import Box, Cylinder, Plane, Primitive, Sphere, yaw_rotation
from .textures import Material

KINDS = ("indoor", "outdoor")
OUTDOOR_MAX_RANGE_M = 1000.0
INDOOR_MAX_RANGE_M = 20.0

#: camera centers of the built-in rigs at their default baselines (see :mod:`.rigs`)
DEFAULT_KEEP_CLEAR = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (1.0, 0.0, -1.0),
                      (0.26, 0.0, 0.0), (0.0, -0.26, 0.0), (0.0, 0.2, 0.0))


@dataclass(frozen=True, eq=False)
class Scene:
    """Primitives and their materials in the rig frame, plus lighting.

    ``light`` is a point light position (indoor) or ``None``; ``sun`` a unit vector toward the sun (outdoor)
    or ``None``; ``sky`` the (zenith, horizon) sRGB colors. ``noise_seed`` seeds the texture lattice.
    """

    primitives: tuple[Primitive, ...]
    materials: tuple[Material, ...]
    kind: str = "indoor"
    seed: int = 0
    max_range: float = INDOOR_MAX_RANGE_M
    light: np.ndarray | None = None
    sun: np.ndarray | None = None
    sky: tuple[np.ndarray, np.ndarray] = (np.array([0.35, 0.55, 0.9]), np.array([0.85, 0.9, 0.95]))
    noise_seed: int = 0

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each of ``points`` (m, 3) to the nearest primitive surface (negative inside a solid)."""
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        return np.min([p.sdf(pts) for p in self.primitives], axis=0)


def sky_mask(rng: np.ndarray, scene: Scene) -> np.ndarray:
    """True where a range map (any shape) holds the sky (range = ``scene.max_range``)."""
    return np.asarray(rng) >= np.float32(scene.max_range)


def keep_clear_points(rig: Rig | np.ndarray | Sequence | None) -> np.ndarray:
    """Camera centers (from a rig or an (m, 3) array; default: all built-in rigs) and the middle of each baseline."""
    if rig is None:
        pts = np.asarray(DEFAULT_KEEP_CLEAR, np.float64)
    elif isinstance(rig, Rig):
        pts = np.stack([c.position for c in rig.cameras])
    else:
        pts = np.asarray(rig, np.float64).reshape(-1, 3)
    i, j = np.triu_indices(len(pts), 1)
    return np.concatenate([pts, (pts[i] + pts[j]) / 2])


def _color(rng: np.random.Generator, hue: float | None = None, sat=(0.2, 0.8), val=(0.3, 0.9)) -> np.ndarray:
    h = rng.uniform(0, 1) if hue is None else hue % 1.0
    return np.array(colorsys.hsv_to_rgb(h, rng.uniform(*sat), rng.uniform(*val)))


def _palette(rng: np.random.Generator, hue: float | None = None, sat=(0.2, 0.8), val=(0.3, 0.9)) -> np.ndarray:
    """Three related colors: a base, a shifted hue, and a contrasting accent."""
    h = rng.uniform(0, 1) if hue is None else hue
    return np.stack([_color(rng, h, sat, val), _color(rng, h + rng.uniform(-0.12, 0.12), sat, val),
                     _color(rng, h + rng.uniform(0.3, 0.7), sat, (0.1, 0.9))])


class _Materials:
    """Collects materials while a scene is built; ``add`` returns the new material's index."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.items: list[Material] = []

    def add(self, pattern: str, colors: np.ndarray, wavelength: float, cell=(1.0, 1.0)) -> int:
        seed = int(self.rng.integers(0, 2 ** 31))
        self.items.append(Material(pattern, colors, float(wavelength), tuple(map(float, cell)), seed))
        return len(self.items) - 1

    def random_object(self) -> int:
        r = self.rng
        pattern = str(r.choice(["noise", "noise", "tiles", "stripes", "bricks"]))
        cell = (r.uniform(0.05, 0.3), r.uniform(0.05, 0.3))
        return self.add(pattern, _palette(r), r.uniform(0.15, 0.8), cell)


def make_scene(seed: int, kind: str = "indoor", rig: Rig | np.ndarray | None = None, clearance: float = 0.3,
               max_range: float | None = None) -> Scene:
    """A random scene, the same for the same arguments.

    Args:
        seed: any int; the scene is a pure function of the arguments.
        kind: ``"indoor"``, ``"outdoor"``, or ``"mixed"`` (indoor or outdoor, picked by the seed).
        rig: the cameras to build around (a :class:`~mcpdepth.rig.Rig` or (m, 3) centers in the rig frame);
            default: the centers of all built-in rigs.
        clearance: no primitive comes closer than this (m) to a camera center or a baseline's middle.
        max_range: range (m) given to rays that hit nothing (default 20 indoors, 1000 outdoors).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5CE9E]))
    if kind == "mixed":
        kind = str(rng.choice(KINDS))
    if kind not in KINDS:
        raise ValueError(f"scene kind must be indoor, outdoor or mixed, got {kind!r}")
    points = keep_clear_points(rig)
    build = _indoor if kind == "indoor" else _outdoor
    prims, mats, light, sun, sky = build(rng, points, clearance)
    default_range = INDOOR_MAX_RANGE_M if kind == "indoor" else OUTDOOR_MAX_RANGE_M
    return Scene(primitives=tuple(prims), materials=tuple(mats.items), kind=kind, seed=int(seed),
                 max_range=float(max_range if max_range is not None else default_range), light=light, sun=sun,
                 sky=sky, noise_seed=int(rng.integers(0, 2 ** 31)))


def _place(candidates, points: np.ndarray, clearance: float, out: list) -> bool:
    """Append the primitives of one object if all of them keep ``clearance`` from ``points``."""
    if all(float(p.sdf(points).min()) >= clearance for p in candidates):
        out.extend(candidates)
        return True
    return False


def _indoor(rng: np.random.Generator, points: np.ndarray, clearance: float):
    mats = _Materials(rng)
    lo, hi = points.min(0), points.max(0)
    floor_y = hi[1] + rng.uniform(1.1, 1.6)
    height = max(rng.uniform(2.5, 3.5), floor_y - lo[1] + clearance + 0.5)
    ceil_y = floor_y - height
    size_x = max(rng.uniform(3.5, 9.0), hi[0] - lo[0] + 2.0)
    size_z = max(rng.uniform(3.5, 9.0), hi[2] - lo[2] + 2.0)
    x0 = rng.uniform(hi[0] + 1.0 - size_x, lo[0] - 1.0)
    z0 = rng.uniform(hi[2] + 1.0 - size_z, lo[2] - 1.0)
    x1, z1 = x0 + size_x, z0 + size_z
    wall_hue = rng.uniform(0, 1)
    walls = [mats.add(str(rng.choice(["noise", "bricks", "stripes", "tiles"])), _palette(rng, wall_hue + rng.uniform(-0.1, 0.1)),
                      rng.uniform(0.3, 1.2), (rng.uniform(0.15, 0.4), rng.uniform(0.07, 0.2))) for _ in range(4)]
    floor = mats.add(str(rng.choice(["stripes", "tiles", "noise"])), _palette(rng, rng.uniform(0.02, 0.12), val=(0.25, 0.7)),
                     rng.uniform(0.3, 1.0), (rng.uniform(0.08, 0.5), rng.uniform(0.15, 0.5)))
    ceiling = mats.add("noise", _palette(rng, sat=(0.0, 0.2), val=(0.6, 0.95)), rng.uniform(0.3, 1.0))
    center = np.array([(x0 + x1) / 2, (floor_y + ceil_y) / 2, (z0 + z1) / 2])
    half = np.array([size_x / 2, height / 2, size_z / 2])
    # faces -x, +x, -y (ceiling: y points down), +y (floor), -z, +z
    prims: list[Primitive] = [Box(center, half, materials=[walls[0], walls[1], ceiling, floor, walls[2], walls[3]],
                                  inside=True)]

    def floor_xz(margin: float) -> tuple[float, float]:
        return rng.uniform(x0 + margin, x1 - margin), rng.uniform(z0 + margin, z1 - margin)

    n_objects = int(rng.integers(10, 22))
    placed = attempts = 0
    while placed < n_objects and attempts < 300:
        attempts += 1
        kind = rng.choice(["box", "table", "sphere", "cylinder", "panel", "hanging"], p=[0.3, 0.1, 0.2, 0.2, 0.12, 0.08])
        mat = mats.random_object()
        yaw = yaw_rotation(rng.uniform(0, 2 * math.pi))
        if kind == "box":
            sx, sz, sy = rng.uniform(0.3, 2.0), rng.uniform(0.3, 1.5), rng.uniform(0.3, min(2.2, height - 0.2))
            x, z = floor_xz(0.3)
            objs = [Box([x, floor_y - sy / 2, z], [sx / 2, sy / 2, sz / 2], yaw, mat)]
        elif kind == "table":
            sx, sz, top = rng.uniform(0.6, 1.8), rng.uniform(0.5, 1.0), rng.uniform(0.65, 0.8)
            x, z = floor_xz(0.6)
            c = np.array([x, floor_y - top, z])
            objs = [Box(c, [sx / 2, 0.025, sz / 2], yaw, mat)]
            leg_mat = mats.random_object()
            for ex, ez in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                off = yaw @ np.array([ex * (sx / 2 - 0.06), 0.0, ez * (sz / 2 - 0.06)])
                objs.append(Cylinder(c + off + [0.0, top / 2, 0.0], 0.03, top / 2 - 0.025, materials=leg_mat))
        elif kind == "sphere":
            r = rng.uniform(0.15, 0.6)
            x, z = floor_xz(r)
            objs = [Sphere([x, floor_y - r, z], r, mat)]
        elif kind == "cylinder":
            r = rng.uniform(0.1, 0.4)
            h = height if rng.uniform() < 0.3 else rng.uniform(0.3, 1.4)
            x, z = floor_xz(r)
            objs = [Cylinder([x, floor_y - h / 2, z], r, h / 2, materials=[mat, mats.random_object()])]
        elif kind == "panel":
            w, h = rng.uniform(0.4, 1.8), rng.uniform(0.3, 1.2)
            y = rng.uniform(ceil_y + h / 2 + 0.1, floor_y - h / 2 - 0.3)
            wall = int(rng.integers(0, 4))
            if wall < 2:
                x = x0 + 0.02 if wall == 0 else x1 - 0.02
                z = rng.uniform(z0 + w / 2, z1 - w / 2)
                objs = [Box([x, y, z], [0.02, h / 2, w / 2], materials=mat)]
            else:
                z = z0 + 0.02 if wall == 2 else z1 - 0.02
                x = rng.uniform(x0 + w / 2, x1 - w / 2)
                objs = [Box([x, y, z], [w / 2, h / 2, 0.02], materials=mat)]
        else:
            r = rng.uniform(0.1, 0.35)
            x, z = floor_xz(r)
            objs = [Sphere([x, ceil_y + rng.uniform(0.3, 0.9), z], r, mat)]
        placed += _place(objs, points, clearance, prims)
    light = np.array([center[0] + rng.uniform(-0.5, 0.5), ceil_y + 0.15, center[2] + rng.uniform(-0.5, 0.5)])
    sky = (np.array([0.35, 0.55, 0.9]), np.array([0.85, 0.9, 0.95]))
    return prims, mats, light, None, sky


def _outdoor(rng: np.random.Generator, points: np.ndarray, clearance: float):
    mats = _Materials(rng)
    hi = points.max(0)
    mid = points.mean(0)
    ground_y = hi[1] + rng.uniform(1.5, 2.2)
    ground_pal = [_palette(rng, 0.0, (0.0, 0.1), (0.25, 0.5)),  # asphalt
                  _palette(rng, rng.uniform(0.22, 0.33), (0.4, 0.8), (0.25, 0.6)),  # grass
                  _palette(rng, rng.uniform(0.05, 0.1), (0.3, 0.6), (0.3, 0.6))]  # dirt
    ground = mats.add("noise", ground_pal[int(rng.integers(0, 3))], rng.uniform(2.0, 6.0))
    prims: list[Primitive] = [Plane([0.0, -1.0, 0.0], -ground_y, ground)]

    def polar(r_lo: float, r_hi: float, power: float = 1.0) -> tuple[float, float, float]:
        rho = r_lo + (r_hi - r_lo) * rng.uniform() ** power
        a = rng.uniform(0, 2 * math.pi)
        return mid[0] + rho * math.sin(a), mid[2] + rho * math.cos(a), a

    for _ in range(int(rng.integers(25, 46))):
        x, z, a = polar(12.0, 100.0, 1.5)
        w, d, h = rng.uniform(6, 25), rng.uniform(6, 25), rng.uniform(6, 60)
        facade = mats.add("facade", np.stack([_color(rng, val=(0.4, 0.9), sat=(0.05, 0.5)),
                                              _color(rng, rng.uniform(0.5, 0.65), (0.2, 0.6), (0.15, 0.45)),
                                              _color(rng, sat=(0.0, 0.3), val=(0.2, 0.8))]),
                          rng.uniform(2.0, 6.0), (rng.uniform(2.5, 4.5), rng.uniform(3.0, 3.8)))
        roof = mats.add("noise", _palette(rng, sat=(0.0, 0.3), val=(0.2, 0.6)), rng.uniform(2.0, 5.0))
        yaw = yaw_rotation(a + rng.normal(0, 0.15))
        _place([Box([x, ground_y - h / 2, z], [w / 2, h / 2, d / 2], yaw,
                    materials=[facade, facade, roof, roof, facade, facade])], points, max(clearance, 4.0), prims)

    for _ in range(int(rng.integers(12, 26))):
        kind = rng.choice(["tree", "car", "pole", "boulder", "kiosk"], p=[0.35, 0.25, 0.15, 0.15, 0.1])
        yaw = yaw_rotation(rng.uniform(0, 2 * math.pi))
        if kind == "tree":
            x, z, _ = polar(4.0, 40.0)
            h, r = rng.uniform(2.0, 4.0), rng.uniform(0.15, 0.35)
            crown = rng.uniform(1.2, 3.0)
            bark = mats.add("stripes", _palette(rng, rng.uniform(0.05, 0.1), (0.3, 0.7), (0.15, 0.45)), 0.3, (0.05, 0.4))
            leaves = mats.add("noise", _palette(rng, rng.uniform(0.2, 0.38), (0.4, 0.9), (0.15, 0.6)), rng.uniform(0.3, 1.0))
            objs = [Cylinder([x, ground_y - h / 2, z], r, h / 2, materials=bark),
                    Sphere([x, ground_y - h - crown * 0.7, z], crown, leaves)]
        elif kind == "car":
            x, z, _ = polar(3.0, 30.0)
            body = mats.add("noise", _palette(rng, val=(0.3, 0.95)), rng.uniform(0.5, 2.0))
            glass = mats.add("noise", _palette(rng, 0.6, (0.1, 0.4), (0.1, 0.35)), 0.5)
            objs = [Box([x, ground_y - 0.55, z], [2.2, 0.4, 0.9], yaw, body),
                    Box([x, ground_y - 1.25, z] + yaw @ [-0.3, 0, 0], [1.1, 0.32, 0.82], yaw, glass)]
        elif kind == "pole":
            x, z, _ = polar(2.5, 30.0)
            h = rng.uniform(4.0, 8.0)
            objs = [Cylinder([x, ground_y - h / 2, z], rng.uniform(0.08, 0.15), h / 2, materials=mats.random_object())]
        elif kind == "boulder":
            x, z, _ = polar(2.5, 30.0)
            r = rng.uniform(0.3, 1.5)
            objs = [Sphere([x, ground_y - r * 0.8, z], r, mats.random_object())]
        else:
            x, z, _ = polar(5.0, 35.0)
            s = rng.uniform(1.5, 4.0, 3)
            objs = [Box([x, ground_y - s[1] / 2, z], s / 2, yaw, mats.random_object())]
        _place(objs, points, max(clearance, 1.0), prims)

    elev, azim = math.radians(rng.uniform(25, 65)), rng.uniform(0, 2 * math.pi)
    sun = np.array([math.cos(elev) * math.sin(azim), -math.sin(elev), math.cos(elev) * math.cos(azim)])
    sky = (_color(rng, rng.uniform(0.55, 0.64), (0.4, 0.7), (0.7, 0.95)), _color(rng, rng.uniform(0.5, 0.62), (0.05, 0.2), (0.85, 1.0)))
    return prims, mats, None, sun, sky
