"""Vectorized ray casting of a set of primitives from one origin.

All rays of a camera share its center, so each primitive with a bounding sphere is tested only on the
rays inside the cone that sphere subtends (one matrix-vector product selects them) and only where no
nearer hit is known yet; primitives are visited nearest first. The loop is over primitives, never rays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .primitives import Primitive


@dataclass(frozen=True, eq=False)
class Hit:
    """Nearest hits of ``n`` rays: ``t`` (n,) range in m (``inf`` = miss), unit ``normal`` (n, 3) facing the
    ray's origin, surface coordinates ``uv`` (n, 2) in m and ``material`` (n,) index (-1 = miss)."""

    t: np.ndarray
    normal: np.ndarray
    uv: np.ndarray
    material: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.t)


def cast_distance(primitives: Sequence[Primitive], origin: np.ndarray, dirs: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit distance ``t`` (n,) (``inf`` = miss) and the index into ``primitives`` (n,) (-1 = miss)
    of unit rays ``dirs`` (n, 3) from ``origin`` (3,)."""
    origin = np.asarray(origin, np.float64).reshape(3)
    dirs = np.asarray(dirs, np.float64).reshape(-1, 3)
    n = len(dirs)
    t_best = np.full(n, np.inf)
    which = np.full(n, -1, np.int64)
    bounds = [p.bound() for p in primitives]
    near = [0.0 if b is None else max(float(np.linalg.norm(b[0] - origin)) - b[1], 0.0) for b in bounds]
    for k in sorted(range(len(primitives)), key=near.__getitem__):
        if bounds[k] is None:
            t = primitives[k].distance(origin, dirs)
            better = t < t_best
            t_best = np.where(better, t, t_best)
            which[better] = k
            continue
        center, radius = bounds[k]
        oc = center - origin
        dist = float(np.linalg.norm(oc))
        if dist > radius:
            cos_limit = np.sqrt(1.0 - (radius / dist) ** 2)
            sel = (dirs @ (oc / dist) >= cos_limit - 1e-9) & (t_best > dist - radius)
        else:
            sel = np.ones(n, bool)
        idx = np.flatnonzero(sel)
        if idx.size == 0:
            continue
        t = primitives[k].distance(origin, dirs[idx])
        better = t < t_best[idx]
        j = idx[better]
        t_best[j] = t[better]
        which[j] = k
    return t_best, which


def cast(primitives: Sequence[Primitive], origin: np.ndarray, dirs: np.ndarray) -> Hit:
    """Cast unit rays ``dirs`` (n, 3) from ``origin`` (3,) (rig frame, m) and return their nearest :class:`Hit`."""
    origin = np.asarray(origin, np.float64).reshape(3)
    dirs = np.asarray(dirs, np.float64).reshape(-1, 3)
    t, which = cast_distance(primitives, origin, dirs)
    n = len(dirs)
    normal = np.zeros((n, 3))
    uv = np.zeros((n, 2))
    material = np.full(n, -1, np.int64)
    order = np.argsort(which, kind="stable")
    starts = np.searchsorted(which[order], np.arange(len(primitives) + 1))
    for k in range(len(primitives)):
        j = order[starts[k]:starts[k + 1]]
        if j.size:
            normal[j], uv[j], material[j] = primitives[k].surface(origin, dirs[j], t[j])
    # normals face the viewer (thin or back faces are lit from the side they are seen)
    flip = np.einsum("ij,ij->i", normal, dirs) > 0
    normal[flip] *= -1.0
    return Hit(t=t, normal=normal, uv=uv, material=material)


def visible_from(primitives: Sequence[Primitive], origin: np.ndarray, points: np.ndarray,
                 rel_tol: float = 1e-4, abs_tol: float = 1e-3) -> np.ndarray:
    """True where ``points`` (n, 3) are seen from ``origin``: nothing lies between them (up to a tolerance).

    A point is visible when the first hit toward it is at least ``|p - origin| (1 - rel_tol) - abs_tol`` away,
    so the surface the point lies on does not hide it.
    """
    origin = np.asarray(origin, np.float64).reshape(3)
    w = np.asarray(points, np.float64).reshape(-1, 3) - origin
    dist = np.linalg.norm(w, axis=1)
    dirs = w / np.maximum(dist, 1e-12)[:, None]
    t, _ = cast_distance(primitives, origin, dirs)
    return t >= dist * (1.0 - rel_tol) - abs_tol
