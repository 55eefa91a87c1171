"""Rigs and pair frames of the paper's datasets (Deep360, 3D60), stated once (``shared/spec/datasets.md``).

Deep360
-------
Four cameras with the same orientation on a horizontal 1 m square. MODE gives the centers in its
camera-1 frame ``(x_M, y_M, z_M)`` with ``y_M`` up (:data:`DEEP360_POSITIONS_MODE`), and rectifies pair
``ab`` by a rotation about the vertical axis by the angle ``a_p`` of :data:`DEEP360_PAIR_ANGLES`:
MODE's pair axes, in MODE's camera-1 coordinates, are ``x = (cos a, 0, sin a)`` (the right camera sits
at ``-x B``), ``y = (0, 1, 0)``, ``z = x × y = (-sin a, 0, cos a)``.

Our camera-1 frame (x right, y down, z forward) is MODE's turned by π about its z axis,
``X_ours = MODE_TO_OURS @ X_MODE`` with ``MODE_TO_OURS = diag(-1, -1, 1)``: our y is down where MODE's
is up, and camera 2 lies on our +x. In it the cameras sit at :data:`DEEP360_POSITIONS` (all with the
identity rotation), and the pair frames of :func:`mcpdepth.rig.pair_rotation` are the same rotation of
MODE's pair frames: ``P_ours = MODE_TO_OURS @ R_MODE @ MODE_TO_OURS`` for every pair, because both
rotate only about the vertical axis and both put the pair's y axis on the camera's vertical.

Pixels: MODE's Cassini pixel ``(row i, col j)`` has ``theta_M = π - (i + 0.5) 2π/H`` and
``phi_M = π/2 - (j + 0.5) π/W``, so ``phi_M = -phi``, ``theta_M = -theta`` of our Cassini pixel (i, j),
and MODE's ray ``(sin phi_M, cos phi_M sin theta_M, cos phi_M cos theta_M)`` is ``MODE_TO_OURS`` times
ours. Hence the two pixel grids coincide for all six pairs: a Deep360 Cassini image *is* our Cassini
image of that pair, row for row and column for column (verified by ``tests/test_geometry_dataset_frames.py``
through :func:`deep360_mode_pixel_to_ours`). Disparity values carry over unchanged:
MODE's ``phi_R = phi_L + d π/W`` is ours ``phi_L - phi_R = d π/W``. Deep360's camera-1 depth map is
in pair 12's Cassini image (:data:`DEEP360_DEPTH_PAIR`).

3D60
----
Three ERP views, Center (file tag ``Left_Down``), Right and Up, 0.26 m apart on our +x and -y axes.
Pairs (MODE/MCPDepth): ``lr`` Center→Right, ``ud`` Up→Center, ``ur`` Up→Right (baseline 0.26·√2, where
the reference code wrongly uses 0.26). 3D60 ships ERP images, so its pair images are made here in our
pair frames. They coincide with MCPDepth's (``erp2rect_cassini`` with ``cv2.Rodrigues((0, 0, a))``,
``a = 0, -π/2, -π/4`` for lr, ud, ur, in MODE's camera frame, which is ours turned by π about z): the same
pixel grid, row for row (``tests/test_datasets_real_layouts.py``). That 3D60's ERP pixels follow
``conventions.md`` is assumed (unconfirmed).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry.cassini import Cassini
from ..rig import Rig, StereoPair, make_rig

# ---------------------------------------------------------------- Deep360

DEEP360_CAMERAS: tuple[str, ...] = ("cam1", "cam2", "cam3", "cam4")

#: camera centers in MODE's camera-1 frame (y up), meters
DEEP360_POSITIONS_MODE: dict[str, tuple[float, float, float]] = {
    "cam1": (0.0, 0.0, 0.0), "cam2": (-1.0, 0.0, 0.0), "cam3": (0.0, 0.0, -1.0), "cam4": (-1.0, 0.0, -1.0)}

#: MODE camera-1 coordinates -> ours (rotation by π about z; det +1)
MODE_TO_OURS = np.diag([-1.0, -1.0, 1.0])
MODE_TO_OURS.flags.writeable = False

#: camera centers in our camera-1 frame (x right, y down, z forward), meters
DEEP360_POSITIONS: dict[str, tuple[float, float, float]] = {
    name: tuple(float(c) for c in MODE_TO_OURS @ np.asarray(p)) for name, p in DEEP360_POSITIONS_MODE.items()}

#: pair name -> (left camera, right camera), in the dataset's order (file names ``<frame>_<pair>_rgb1.png``)
DEEP360_PAIRS: dict[str, tuple[str, str]] = {
    "12": ("cam1", "cam2"), "13": ("cam1", "cam3"), "14": ("cam1", "cam4"),
    "23": ("cam2", "cam3"), "24": ("cam2", "cam4"), "34": ("cam3", "cam4")}

#: MODE's rectifying rotation angle about the vertical axis, radians
DEEP360_PAIR_ANGLES: dict[str, float] = {
    "12": 0.0, "13": math.pi / 2, "14": math.pi / 4, "23": 3 * math.pi / 4, "24": math.pi / 2, "34": 0.0}

#: baselines, meters
DEEP360_BASELINES: dict[str, float] = {
    "12": 1.0, "13": 1.0, "14": math.sqrt(2), "23": math.sqrt(2), "24": 1.0, "34": 1.0}

#: the pair whose Cassini image holds camera 1's depth map
DEEP360_DEPTH_PAIR = "12"

#: Deep360's Cassini image size (rows = 360° around the baseline, columns = 180°)
DEEP360_CASSINI_SHAPE = (1024, 512)
DEEP360_MAX_DEPTH_M = 1000.0


def deep360_rig() -> Rig:
    """The Deep360 rig in our camera-1 frame (cameras ``cam1`` .. ``cam4``, reference ``cam1``)."""
    return make_rig(DEEP360_POSITIONS, reference="cam1")


def deep360_pairs() -> list[StereoPair]:
    """The six pairs in the dataset's order 12, 13, 14, 23, 24, 34 (``pair.index`` = that position)."""
    rig = deep360_rig()
    return [_indexed(rig.pair(*lr), k) for k, lr in enumerate(DEEP360_PAIRS.values())]


def deep360_pair(name: str) -> StereoPair:
    """One pair by its dataset name (``"12"`` .. ``"34"``)."""
    if name not in DEEP360_PAIRS:
        raise KeyError(f"Deep360 has no pair {name!r} (pairs: {', '.join(DEEP360_PAIRS)})")
    return deep360_pairs()[list(DEEP360_PAIRS).index(name)]


def deep360_mode_pair_rotation(name: str) -> np.ndarray:
    """MODE's pair-to-camera-1 rotation of pair ``name``, in MODE's coordinates: columns x, y, z axes."""
    a = DEEP360_PAIR_ANGLES[name]
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def mode_cassini_rays(height: int, width: int) -> np.ndarray:
    """Rays ``(H, W, 3)`` of MODE's Cassini pixel centers in MODE's pair frame (its formula, y up)."""
    theta = math.pi - (np.arange(height) + 0.5) * (2 * math.pi / height)
    phi = math.pi / 2 - (np.arange(width) + 0.5) * (math.pi / width)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    return np.stack([np.sin(ph), np.cos(ph) * np.sin(th), np.cos(ph) * np.cos(th)], -1)


def deep360_mode_pixel_to_ours(name: str, height: int = DEEP360_CASSINI_SHAPE[0],
                               width: int = DEEP360_CASSINI_SHAPE[1]) -> tuple[np.ndarray, np.ndarray]:
    """Our Cassini index coordinates ``(u, v)``, each ``(H, W)``, of every MODE Cassini pixel of pair ``name``.

    Computed from the frames (MODE pixel -> MODE pair ray -> MODE camera frame -> our camera frame -> our
    pair frame -> our pixel); it is the identity grid for all six pairs (see the module docstring).
    """
    pair = deep360_pair(name)
    # all cameras share camera 1's orientation, so camera-1 directions are the left camera's
    rays_mode_cam = mode_cassini_rays(height, width) @ deep360_mode_pair_rotation(name).T
    rays_left = rays_mode_cam @ MODE_TO_OURS.T
    rays_pair = rays_left @ pair.left_to_pair.T
    u, v, _ = Cassini(height, width).ray_to_pixel(rays_pair)
    return u, np.mod(v + 0.5, height) - 0.5


# ---------------------------------------------------------------- 3D60

THREED60_BASELINE_M = 0.26
THREED60_VIEWS: tuple[str, ...] = ("center", "right", "up")

#: view -> the tag in 3D60 file names (``<idx>_<scene>_color_0_<tag>_0.0.png``)
THREED60_FILE_TAGS: dict[str, str] = {"center": "Left_Down", "right": "Right", "up": "Up"}

#: camera centers in the center view's frame (x right, y down, z forward), meters
THREED60_POSITIONS: dict[str, tuple[float, float, float]] = {
    "center": (0.0, 0.0, 0.0), "right": (THREED60_BASELINE_M, 0.0, 0.0), "up": (0.0, -THREED60_BASELINE_M, 0.0)}

#: pair name -> (left, right), in MODE/MCPDepth's order
THREED60_PAIRS: dict[str, tuple[str, str]] = {"lr": ("center", "right"), "ud": ("up", "center"), "ur": ("up", "right")}

THREED60_BASELINES: dict[str, float] = {
    "lr": THREED60_BASELINE_M, "ud": THREED60_BASELINE_M, "ur": THREED60_BASELINE_M * math.sqrt(2)}

THREED60_ERP_SHAPE = (256, 512)
THREED60_MAX_DEPTH_M = 20.0
#: color of invalid pixels in 3D60's RGB images
THREED60_INVALID_RGB = (64, 64, 64)


def threed60_rig() -> Rig:
    """The 3D60 rig in the center view's frame (cameras ``center``, ``right``, ``up``; reference ``center``)."""
    return make_rig(THREED60_POSITIONS, reference="center")


def threed60_pairs() -> list[StereoPair]:
    """The pairs lr, ud, ur in that order (``pair.index`` = that position), in our pair frames."""
    rig = threed60_rig()
    return [_indexed(rig.pair(*lr), k) for k, lr in enumerate(THREED60_PAIRS.values())]


def threed60_pair(name: str) -> StereoPair:
    if name not in THREED60_PAIRS:
        raise KeyError(f"3D60 has no pair {name!r} (pairs: {', '.join(THREED60_PAIRS)})")
    return threed60_pairs()[list(THREED60_PAIRS).index(name)]


def _indexed(pair: StereoPair, index: int) -> StereoPair:
    return StereoPair(index, pair.left, pair.right, pair.baseline, pair.rotation)
