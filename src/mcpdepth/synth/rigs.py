"""Built-in rigs, in the rig frame of ``shared/spec/conventions.md`` (x right, y down, z forward; m).

- ``square`` (Deep360-like): cam1 (0, 0, 0), cam2 (1, 0, 0), cam3 (0, 0, -1), cam4 (1, 0, -1), a horizontal
  1 m square; its pairs 12, 13, 14, 23, 24, 34 have baselines 1, 1, √2, √2, 1, 1 m.
- ``triangle`` (3D60-like): center (0, 0, 0), right (0.26, 0, 0), up (0, -0.26, 0).
- ``vertical`` (360SD-Net-like top-bottom pair): up (0, 0, 0) and down (0, 0.2, 0), 0.2 m below it.

``baseline`` scales the rig so that its first pair's baseline is that many meters. With ``rotate`` every
camera gets its own uniformly random orientation (seeded), positions unchanged.
"""

from __future__ import annotations

import numpy as np

from ..rig import Rig, make_rig

BUILTIN_RIGS: dict[str, dict[str, tuple[float, float, float]]] = {
    "square": {"cam1": (0.0, 0.0, 0.0), "cam2": (1.0, 0.0, 0.0), "cam3": (0.0, 0.0, -1.0), "cam4": (1.0, 0.0, -1.0)},
    "triangle": {"center": (0.0, 0.0, 0.0), "right": (0.26, 0.0, 0.0), "up": (0.0, -0.26, 0.0)},
    "vertical": {"up": (0.0, 0.0, 0.0), "down": (0.0, 0.2, 0.0)},
}
ALIASES = {"deep360": "square", "3d60": "triangle", "top-bottom": "vertical", "360sd": "vertical"}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation matrix drawn uniformly from SO(3) (a normalized Gaussian quaternion)."""
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def builtin_rig(name: str, baseline: float | None = None, rotate: bool = False, seed: int = 0) -> Rig:
    """One of :data:`BUILTIN_RIGS` (or an alias: deep360, 3d60, top-bottom, 360sd) as a :class:`Rig`.

    Args:
        name: rig name.
        baseline: length (m) of the first pair's baseline (default: the rig's own: 1, 0.26, 0.2 m).
        rotate: give every camera a random orientation (camera-to-rig), drawn from ``seed``.
        seed: seed of the random orientations.
    """
    key = ALIASES.get(name, name)
    if key not in BUILTIN_RIGS:
        raise ValueError(f"unknown built-in rig {name!r} (known: {', '.join([*BUILTIN_RIGS, *ALIASES])})")
    positions = {n: np.asarray(p, np.float64) for n, p in BUILTIN_RIGS[key].items()}
    if baseline is not None:
        if not baseline > 0:
            raise ValueError(f"baseline must be positive, got {baseline}")
        first = list(positions.values())
        scale = baseline / float(np.linalg.norm(first[1] - first[0]))
        positions = {n: p * scale for n, p in positions.items()}
    rotations = None
    if rotate:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x207A7E]))
        rotations = {n: random_rotation(rng) for n in positions}
    return make_rig(positions, rotations)
