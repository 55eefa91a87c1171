"""Scenes that move: a recording's frame ``k`` of a static scene, of one with a person walking around the rig, or
of a static scene that the rig moves through.

``static``: every frame is the scene itself (a static rig in a static room; only the cameras' noise changes
from frame to frame, where capture mode adds it). ``walk``: a person-sized upright cylinder (radius 0.22 m,
1.7 m tall, its own texture, standing on the floor or ground) walks a circle around the rig's centre at
:data:`WALK_SPEED` m/s, one frame every ``1 / FPS`` s; the rest of the scene does not move, so its ground
truth is the same in every frame and only the pixels that see the walker (now or in another frame) change.

The circle (:func:`plan_walk`) keeps the walker ``clearance`` (m) away from every camera and baseline middle
and, indoors, inside the room on every frame, and out of the furniture where a circle allows it.

``rig``: the scene stands still and the rig moves (:class:`RigPath`, :func:`plan_rig_path`): it travels a
straight horizontal line at :data:`RIG_SPEED` m/s, turns about the vertical axis through its centre at
:data:`RIG_YAW_RATE` rad/s and rolls back and forth by up to :data:`RIG_ROLL` rad, keeping every camera and
baseline middle ``clearance`` (m) from every surface in every frame. The rig's own geometry (the rig file) does
not change; frame ``k`` renders the cameras at ``RigPath.pose(k)`` (:func:`rig_at`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .primitives import Box, Cylinder, Plane
from .scene import Scene, _palette, keep_clear_points
from .textures import Material

__all__ = ["MOTIONS", "WALK_SPEED", "FPS", "Walk", "plan_walk", "scene_at", "RigPath", "plan_rig_path", "rig_at",
           "RIG_SPEED", "RIG_YAW_RATE", "RIG_ROLL"]

MOTIONS = ("static", "walk", "rig")
#: walking speed (m/s) and the recording's frame rate (frames/s): 0.12 m per frame
WALK_SPEED = 1.2
FPS = 10.0
WALKER_RADIUS = 0.22
WALKER_HEIGHT = 1.7
#: the moving rig: 0.6 m/s (6 cm per frame), turning 20 deg/s (2 deg per frame), rolling by up to 1 deg
RIG_SPEED = 0.6
RIG_YAW_RATE = math.radians(20.0)
RIG_ROLL = math.radians(1.0)


@dataclasses.dataclass(frozen=True)
class Walk:
    """The walker's path: ``centre`` (3,) of the circle (rig frame, m; y = the floor), ``radius`` (m), ``start``
    angle and ``step`` per frame (rad), and its material index in the scene it is added to."""

    centre: tuple[float, float, float]
    radius: float
    start: float
    step: float
    material: int

    def position(self, frame: int) -> np.ndarray:
        """The walker's axis point at half its height, in frame ``frame`` (rig frame, m)."""
        a = self.start + self.step * frame
        cx, floor_y, cz = self.centre
        return np.array([cx + self.radius * math.sin(a), floor_y - WALKER_HEIGHT / 2, cz + self.radius * math.cos(a)])


def _floor_y(scene: Scene, rig_points: np.ndarray) -> float:
    first = scene.primitives[0]
    if isinstance(first, Box) and first.inside:
        return float(first.center[1] + first.half[1])  # the room's +y face (y points down)
    if isinstance(first, Plane) and abs(first.normal[1]) > 0.9:
        return float(first.offset / first.normal[1])
    return float(rig_points[:, 1].max() + 1.5)


def plan_walk(scene: Scene, rig, frames: int, seed: int, clearance: float = 0.3) -> Walk:
    """A walk for ``frames`` frames around ``rig`` (a :class:`~mcpdepth.rig.Rig`) in ``scene``.

    Tries circles of a few radii (1.3 m beyond the farthest camera first) and four start angles (the seed's, then a quarter turn on):
    the first that keeps the walker ``clearance`` from the cameras, inside the room and out of the furniture
    on every frame; failing that, the first that keeps it clear of the cameras and in the room (it then walks
    through some furniture). ValueError when none does."""
    keep = keep_clear_points(rig)
    cams = np.stack([c.position for c in rig.cameras])
    mid = cams.mean(0)
    floor_y = _floor_y(scene, cams)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x3A1C]))
    start = float(rng.uniform(0, 2 * math.pi))
    room = scene.primitives[0] if isinstance(scene.primitives[0], Box) and scene.primitives[0].inside else None
    furniture = scene.primitives[1:] if room is not None or isinstance(scene.primitives[0], Plane) else scene.primitives
    reach = float(np.linalg.norm(cams[:, [0, 2]] - mid[[0, 2]], axis=1).max())
    fallback = None
    for radius in reach + np.array([1.3, 1.6, 1.0, 2.0, 2.5, 0.8, 0.6]):
        for turn in range(4):
            walk = Walk((float(mid[0]), floor_y, float(mid[2])), float(radius), start + turn * math.pi / 2,
                        WALK_SPEED / FPS / radius, len(scene.materials))
            centres = np.stack([walk.position(k) for k in range(frames)])
            if not all(_walker(c, 0).sdf(keep).min() >= clearance for c in centres):
                continue
            if room is not None and float(room.sdf(centres).min()) < WALKER_RADIUS + 0.05:
                continue
            # its axis from ankle to head height, out of every piece of furniture by its radius
            axis = (centres[:, None, :] + np.linspace(-0.7, 0.7, 5)[None, :, None] * np.array([0.0, 1.0, 0.0]))
            axis = axis.reshape(-1, 3)
            if all(float(p.sdf(axis).min()) >= WALKER_RADIUS for p in furniture):
                return walk
            fallback = fallback or walk
    if fallback is None:
        raise ValueError("no walking circle keeps the walker clear of the rig and inside the room")
    return fallback


def _walker(centre: np.ndarray, material: int) -> Cylinder:
    return Cylinder(centre, WALKER_RADIUS, WALKER_HEIGHT / 2, materials=material)


def walker_material(seed: int) -> Material:
    """The walker's clothes: seeded noise on a saturated palette (textured, so stereo can match it)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x3A1D]))
    return Material("noise", _palette(rng, sat=(0.5, 0.9), val=(0.3, 0.9)), 0.25, (0.1, 0.1),
                    int(rng.integers(0, 2 ** 31)))


def scene_at(scene: Scene, frame: int, motion: str, walk: Walk | None = None) -> Scene:
    """The scene in frame ``frame`` (0-based) of a recording with ``motion`` (``static``, ``walk`` or ``rig``;
    ``walk`` needs the :func:`plan_walk` of that scene; with ``rig`` the scene stands still, :func:`rig_at` moves
    the rig)."""
    if motion in ("static", "rig"):
        return scene
    if motion != "walk":
        raise ValueError(f"motion must be one of {', '.join(MOTIONS)}, got {motion!r}")
    if walk is None:
        raise ValueError("motion 'walk' needs a planned walk")
    return dataclasses.replace(scene, primitives=scene.primitives + (_walker(walk.position(frame), walk.material),),
                               materials=scene.materials + (walker_material(scene.seed),))


@dataclasses.dataclass(frozen=True)
class RigPath:
    """A moving rig's path: ``centre`` (3,) the point it turns about (its cameras' mean, rig frame, m),
    ``direction`` (3,) the unit horizontal direction it travels, ``step`` (m per frame), ``yaw_step`` (rad per
    frame, about the vertical y axis), ``roll`` (rad, amplitude of the roll about its forward z axis)."""

    centre: tuple[float, float, float]
    direction: tuple[float, float, float]
    step: float
    yaw_step: float
    roll: float

    def pose(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """The rig-to-scene pose ``(R (3, 3), t (3,))`` in frame ``frame``: ``X_scene = R @ X_rig + t``
        (frame 0: a pure roll of 0, i.e. the identity; the scene frame is the rig frame of frame 0)."""
        yaw = self.yaw_step * frame
        roll = self.roll * math.sin(0.7 * frame)
        cy, sy, cr, sr = math.cos(yaw), math.sin(yaw), math.cos(roll), math.sin(roll)
        r_yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
        r_roll = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
        rot = r_yaw @ r_roll
        c = np.asarray(self.centre, np.float64)
        t = c + self.step * frame * np.asarray(self.direction, np.float64) - rot @ c
        return rot, t


def rig_at(rig, path: RigPath, frame: int):
    """``rig`` (a :class:`~mcpdepth.rig.Rig`) with its cameras where ``path`` puts them in frame ``frame``,
    in the scene frame (the rig's own geometry moved as one rigid body)."""
    from ..rig import Rig

    rot, t = path.pose(frame)
    cams = tuple(dataclasses.replace(c, position=rot @ c.position + t, rotation=rot @ c.rotation)
                 for c in rig.cameras)
    return Rig(cams, rig.reference, rig.path)


def plan_rig_path(scene: Scene, rig, frames: int, seed: int, clearance: float = 0.3) -> RigPath:
    """A path for ``frames`` frames of ``rig`` through ``scene``: the first of 8 horizontal directions (the
    seed's, then 45 deg on each) that keeps every camera centre and baseline middle ``clearance`` (m) from every
    surface (inside the room) in every frame, at :data:`RIG_SPEED`, then at half of it. ValueError when none
    does."""
    keep = keep_clear_points(rig)
    centre = np.stack([c.position for c in rig.cameras]).mean(0)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x416C]))
    start = float(rng.uniform(0, 2 * math.pi))
    for speed in (RIG_SPEED, RIG_SPEED / 2):
        for turn in range(8):
            a = start + turn * math.pi / 4
            path = RigPath(tuple(map(float, centre)), (math.sin(a), 0.0, math.cos(a)), speed / FPS,
                           RIG_YAW_RATE / FPS, RIG_ROLL)
            poses = [path.pose(k) for k in range(frames)]
            moved = np.concatenate([keep @ r.T + t for r, t in poses])
            if float(scene.clearance(moved).min()) >= clearance:
                return path
    raise ValueError("no straight path keeps the moving rig clear of the scene")
