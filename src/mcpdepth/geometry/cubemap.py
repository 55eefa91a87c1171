"""Cubemap projection: six 90° pinhole faces around the camera center, in a 'dice' or 'horizontal' layout.

Faces, in this order (indices 0..5), are named by the camera axis they look along (camera frame x right,
y down, z forward)::

    index name  forward  right  down      (image axes of the face: columns -> right, rows -> down)
      0    F      +z      +x     +y
      1    R      +x      -z     +y
      2    B      -z      -x     +y
      3    L      -x      +z     +y
      4    U      -y      +x     +z       (seen from below: its bottom edge touches F's top edge)
      5    D      +y      +x     -z       (its top edge touches F's bottom edge)

Every face is a right-handed pinhole camera (right × down = forward) and the side faces are upright.
This is py360convert's face order ``FRBLUD`` and orientation. Layouts of square faces of ``S`` pixels::

    dice (3S rows x 4S columns)        horizontal (S rows x 6S columns)
         .  U  .  .                      F  R  B  L  U  D
         L  F  R  B
         .  D  .  .

The six empty cells of the dice have no ray (``pixel_to_ray`` gives valid=False there).

Inside a face, pixel centers sit at half-integers of the face, as everywhere in this package: local index
``a`` (0 .. S-1) has tangent coordinate ``t = 2 (a + 0.5) / S - 1`` in (-1, 1), and the ray is
``forward + t_a right + t_b down`` normalized. (py360convert instead spreads its S samples edge to edge,
``t = 2 a / (S - 1) - 1``.)

:meth:`Cubemap.ray_to_pixel` clamps the local coordinates to the face's outermost pixel centers, ``[0, S-1]``,
so bilinear sampling of a cubemap never mixes in a neighbouring cell of the layout (which is not, in general,
the neighbouring face on the cube): a ray within half a pixel of a face edge reads its face's edge pixels.
It is the exact inverse of :meth:`Cubemap.pixel_to_ray` everywhere else.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .backend import Array, as_like, normalize, to_float, xp_of
from .base import PeriodicAxis, Projection

Layout = Literal["dice", "horizontal"]

FACE_NAMES: tuple[str, ...] = ("F", "R", "B", "L", "U", "D")

#: (6, 3, 3): for each face the rows forward, right, down, as vectors in the camera frame
FACE_AXES = np.array([
    [[0, 0, 1], [1, 0, 0], [0, 1, 0]],
    [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
    [[0, 0, -1], [-1, 0, 0], [0, 1, 0]],
    [[-1, 0, 0], [0, 0, 1], [0, 1, 0]],
    [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
    [[0, 1, 0], [1, 0, 0], [0, 0, -1]],
], dtype=np.float64)
FACE_AXES.flags.writeable = False

#: layout -> (cell rows, cell columns) of the whole image
LAYOUT_GRID: dict[str, tuple[int, int]] = {"dice": (3, 4), "horizontal": (1, 6)}

#: layout -> (row, column) of the cell of each face, in face order F R B L U D
LAYOUT_CELLS: dict[str, tuple[tuple[int, int], ...]] = {
    "dice": ((1, 1), (1, 2), (1, 3), (1, 0), (0, 1), (2, 1)),
    "horizontal": tuple((0, k) for k in range(6)),
}


def _cell_table(layout: str) -> np.ndarray:
    """``(rows, cols)`` int64 table of the face index in each cell, -1 for empty cells."""
    table = np.full(LAYOUT_GRID[layout], -1, dtype=np.int64)
    for k, (r, c) in enumerate(LAYOUT_CELLS[layout]):
        table[r, c] = k
    return table


def _constant(table: np.ndarray, like: Array) -> Array:
    """A constant numpy table as an array of ``like``'s kind and device (float tables take its float dtype)."""
    integer = np.issubdtype(table.dtype, np.integer)
    if xp_of(like) is np:
        return table if integer else as_like(table, like)
    import torch

    dtype = None if integer else (like.dtype if like.is_floating_point() else torch.float32)
    return torch.tensor(table, dtype=dtype, device=like.device)  # a copy: the tables are read-only


def _floor_index(xp, x: Array, upper: int) -> Array:
    """``floor(x)`` as int64, clipped into ``[0, upper - 1]`` (NaN -> 0)."""
    x = xp.where(xp.isfinite(x), x, xp.zeros_like(x))
    f = xp.clip(xp.floor(x), 0, upper - 1)
    return f.astype(np.int64) if xp is np else f.long()


@dataclass(frozen=True)
class Cubemap(Projection):
    """Cubemap image of ``height`` x ``width`` pixels in ``layout`` (dice: 3S x 4S, horizontal: S x 6S)."""

    layout: Layout = "dice"
    periodic_axis: PeriodicAxis = None

    def __post_init__(self):
        super().__post_init__()
        if self.layout not in LAYOUT_GRID:
            raise ValueError(f"cubemap layout must be 'dice' or 'horizontal', got {self.layout!r}")
        rows, cols = LAYOUT_GRID[self.layout]
        if self.height % rows or self.width % cols or self.height // rows != self.width // cols:
            raise ValueError(f"a {self.layout} cubemap is {rows}S x {cols}S pixels, got {self.height}x{self.width}")

    @classmethod
    def from_face_size(cls, face_size: int, layout: Layout = "dice") -> "Cubemap":
        """The cubemap of square faces of ``face_size`` pixels in ``layout``."""
        if layout not in LAYOUT_GRID:
            raise ValueError(f"cubemap layout must be 'dice' or 'horizontal', got {layout!r}")
        rows, cols = LAYOUT_GRID[layout]
        return cls(height=rows * face_size, width=cols * face_size, layout=layout)

    @property
    def face_size(self) -> int:
        return self.height // LAYOUT_GRID[self.layout][0]

    def face_origin(self, face: int | str) -> tuple[int, int]:
        """Top-left pixel ``(row, column)`` of ``face`` (index or name) in the image."""
        k = FACE_NAMES.index(face) if isinstance(face, str) else int(face)
        r, c = LAYOUT_CELLS[self.layout][k]
        return r * self.face_size, c * self.face_size

    def pixel_to_ray(self, u: Array, v: Array) -> tuple[Array, Array]:
        xp = xp_of(u, v)
        u, v = to_float(u), to_float(v)
        s = self.face_size
        rows, cols = LAYOUT_GRID[self.layout]
        # pixel j covers [j - 0.5, j + 0.5), so cell boundaries fall at k S - 0.5
        cu, cv = (u + 0.5) / s, (v + 0.5) / s
        ci, cj = _floor_index(xp, cv, rows), _floor_index(xp, cu, cols)
        face = _constant(_cell_table(self.layout), ci)[ci, cj]
        on_image = (cu >= 0) & (cu < cols) & (cv >= 0) & (cv < rows)
        valid = on_image & (face >= 0)
        face = xp.where(face >= 0, face, xp.zeros_like(face))
        ta = 2 * (cu - as_like(cj, cu)) - 1  # tangent coordinates in (-1, 1) on the face
        tb = 2 * (cv - as_like(ci, cv)) - 1
        axes = _constant(FACE_AXES, u)[face]  # (..., 3, 3)
        rays = axes[..., 0, :] + ta[..., None] * axes[..., 1, :] + tb[..., None] * axes[..., 2, :]
        return normalize(rays), valid

    def ray_to_pixel(self, rays: Array) -> tuple[Array, Array, Array]:
        xp = xp_of(rays)
        rays = to_float(rays)
        axes = _constant(FACE_AXES, rays)
        n2 = (rays * rays).sum(-1)
        valid = (n2 > 0) & xp.isfinite(n2)
        rays = xp.where(valid[..., None], rays, xp.ones_like(rays))
        # the face is the one whose forward axis has the largest dot product (the dominant signed axis)
        dots = rays @ axes[:, 0, :].T  # (..., 6)
        if xp is np:
            face = np.argmax(dots, axis=-1)
            fwd = np.take_along_axis(dots, face[..., None], -1)[..., 0]
        else:
            fwd, face = dots.max(dim=-1)
        ax = axes[face]
        s = self.face_size
        ta = (ax[..., 1, :] * rays).sum(-1) / fwd
        tb = (ax[..., 2, :] * rays).sum(-1) / fwd
        a = xp.clip((ta + 1) * (s / 2) - 0.5, 0, s - 1)
        b = xp.clip((tb + 1) * (s / 2) - 0.5, 0, s - 1)
        cells = _constant(np.asarray(LAYOUT_CELLS[self.layout], dtype=np.float64) * s, a)[face]
        u = xp.where(valid, cells[..., 1] + a, xp.zeros_like(a))
        v = xp.where(valid, cells[..., 0] + b, xp.zeros_like(b))
        return u, v, valid
