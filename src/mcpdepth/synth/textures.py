"""Procedural, view-independent surface textures: colored multi-scale value noise and patterns.

A surface point's color depends only on its surface coordinates ``uv`` (m) and its material, so every
camera sees the same texture (what stereo matching needs). Noise is value noise on a seeded, tileable
256x256 lattice with smoothstep interpolation, summed over octaves (fBm); each octave has its own
rotation and offset so octaves do not align. Antialiasing: an octave whose wavelength spans fewer than
4 pixels of the surface is faded to its mean, and is gone below 2 pixels (``footprint`` = size of a pixel
on the surface, m); supersampling (:mod:`.render`) takes care of the pattern edges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

#: texture patterns a material may use
PATTERNS = ("noise", "tiles", "stripes", "bricks", "facade")

LATTICE = 256  # lattice period in cells (a power of 2)
MIN_WAVELENGTH_M = 0.004  # finest octave


@dataclass(frozen=True, eq=False)
class Material:
    """A surface's look: ``pattern`` (one of :data:`PATTERNS`), three sRGB ``colors`` (3, 3) in [0, 1],
    the noise's coarsest ``wavelength`` (m), the pattern's ``cell`` size (width, height) in m, and a ``seed``
    for its octave offsets. ``contrast`` scales the pattern about the palette's mean colour and ``grain``
    is the amplitude of the fine detail noise (1 and 0.8: the textured default; capture mode's plain
    surfaces use 0.04 and 0.004, :func:`mcpdepth.synth.capture.plain_scene`)."""

    pattern: str
    colors: np.ndarray
    wavelength: float
    cell: tuple[float, float] = (1.0, 1.0)
    seed: int = 0
    contrast: float = 1.0
    grain: float = 0.8

    def __post_init__(self):
        if self.pattern not in PATTERNS:
            raise ValueError(f"unknown pattern {self.pattern!r} (known: {', '.join(PATTERNS)})")
        c = np.asarray(self.colors, np.float64).reshape(3, 3)
        c.flags.writeable = False
        object.__setattr__(self, "colors", c)


@lru_cache(maxsize=16)
def lattice(seed: int) -> np.ndarray:
    """The seeded (LATTICE, LATTICE) table of uniform values in [0, 1) behind all noise (read-only)."""
    table = np.random.default_rng(seed).random((LATTICE, LATTICE), dtype=np.float32)
    table.flags.writeable = False
    return table


def value_noise(table: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth value noise in [0, 1] at lattice coordinates ``x, y`` (n,) (one cell = one unit)."""
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = (x - xf).astype(np.float32), (y - yf).astype(np.float32)
    m = LATTICE - 1
    x0, y0 = xf.astype(np.int64) & m, (yf.astype(np.int64) & m) * LATTICE
    x1, y1 = (x0 + 1) & m, (y0 + LATTICE) & (LATTICE * LATTICE - 1)
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    flat = table.reshape(-1)
    a, b, c, d = flat.take(y0 + x0), flat.take(y0 + x1), flat.take(y1 + x0), flat.take(y1 + x1)
    return a + (b - a) * sx + (c - a) * sy + (a - b - c + d) * (sx * sy)


def cell_hash(table: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """A pseudo-random value in [0, 1) per integer cell ``(i, j)`` (n,)."""
    m = LATTICE - 1
    return table[(j.astype(np.int64) * 7 + 3) & m, (i.astype(np.int64) * 13 + 5) & m]


def fbm(table: np.ndarray, uv: np.ndarray, wavelength: float, footprint: np.ndarray, seed: int,
        gain: float = 0.6) -> np.ndarray:
    """Fractal value noise in [0, 1] at surface coordinates ``uv`` (n, 2) (m), coarsest ``wavelength`` (m).

    Octaves halve the wavelength down to :data:`MIN_WAVELENGTH_M`; each fades to 0.5 as its wavelength
    drops from 4 to 2 ``footprint`` s (n,) (m), which keeps distant surfaces from aliasing.
    """
    octaves = max(1, int(math.ceil(math.log2(max(wavelength / MIN_WAVELENGTH_M, 1.0)))))
    rng = np.random.default_rng(seed)
    angles = rng.uniform(0, 2 * math.pi, octaves)
    offsets = rng.uniform(0, LATTICE, (octaves, 2))
    total = np.zeros(len(uv))
    norm = 0.0
    for k in range(octaves):
        lam = wavelength / 2 ** k
        weight = np.clip(lam / (2.0 * footprint) - 1.0, 0.0, 1.0)
        amp = gain ** k
        norm += amp
        if not weight.any():
            total += amp * 0.5
            continue
        c, s = math.cos(angles[k]), math.sin(angles[k])
        x = (uv[:, 0] * c - uv[:, 1] * s) / lam + offsets[k, 0]
        y = (uv[:, 0] * s + uv[:, 1] * c) / lam + offsets[k, 1]
        total += amp * (weight * value_noise(table, x, y) + (1.0 - weight) * 0.5)
    return total / norm


def _contrast(f: np.ndarray, k: float = 2.5) -> np.ndarray:
    return np.clip((f - 0.5) * k + 0.5, 0.0, 1.0)


def _lerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return a + (b - a) * t[:, None]


def _pattern(mat: Material, table: np.ndarray, uv: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Base color (n, 3) of ``mat``'s pattern, before the fine detail noise."""
    c0, c1, c2 = (np.broadcast_to(c, (len(uv), 3)) for c in mat.colors)
    u, v = uv[:, 0], uv[:, 1]
    cw, ch = mat.cell
    f1 = _contrast(fbm(table, uv, mat.wavelength, footprint, mat.seed))
    if mat.pattern == "noise":
        f2 = fbm(table, uv * 1.37 + 11.0, mat.wavelength * 0.8, footprint, mat.seed + 1)
        base = _lerp(c0, c1, f1)
        return _lerp(base, c2, 0.7 * np.clip((f2 - 0.45) * 8.0, 0.0, 1.0))
    if mat.pattern == "tiles":
        i, j = np.floor(u / cw), np.floor(v / ch)
        checker = ((i + j) % 2).astype(bool)
        base = np.where(checker[:, None], c0, c1) * (0.8 + 0.4 * cell_hash(table, i, j))[:, None]
        base = _lerp(base, c2, 0.3 * f1)
        gu, gv = u / cw - i, v / ch - j
        grout = (np.minimum(gu, 1 - gu) * cw < 0.01) | (np.minimum(gv, 1 - gv) * ch < 0.01)
        return np.where(grout[:, None], c2 * 0.5, base)
    if mat.pattern == "stripes":
        warp = fbm(table, uv * 0.5 + 3.0, mat.wavelength * 2.0, footprint, mat.seed + 2)
        phase = (u + 2.0 * cw * (warp - 0.5)) / cw
        s = 0.5 + 0.5 * np.sin(2 * math.pi * phase)
        base = _lerp(c0, c1, s)
        plank = np.floor(v / ch)
        base = base * (0.75 + 0.5 * cell_hash(table, plank, plank * 3 + 1))[:, None]
        return _lerp(base, c2, 0.4 * f1)
    if mat.pattern == "bricks":
        row = np.floor(v / ch)
        uu = u + 0.5 * cw * (row % 2)
        col = np.floor(uu / cw)
        fu, fv = uu / cw - col, v / ch - row
        mortar = (np.minimum(fu, 1 - fu) * cw < 0.012) | (np.minimum(fv, 1 - fv) * ch < 0.012)
        base = _lerp(c0, c1, cell_hash(table, col, row)) * (0.8 + 0.4 * f1)[:, None]
        return np.where(mortar[:, None], c2, base)
    # facade: a grid of windows (cw x ch per floor bay) on a noisy wall
    i, j = np.floor(u / cw), np.floor(v / ch)
    fu, fv = u / cw - i, v / ch - j
    window = (fu > 0.22) & (fu < 0.78) & (fv > 0.25) & (fv < 0.75)
    frame = (fu > 0.18) & (fu < 0.82) & (fv > 0.21) & (fv < 0.79) & ~window
    wall = _lerp(c0, c0 * 0.6 + c2 * 0.4, f1)
    glass = c1 * (0.5 + 0.7 * cell_hash(table, i, j))[:, None] * (0.7 + 0.6 * f1)[:, None]
    return np.where(window[:, None], glass, np.where(frame[:, None], c2 * 0.6, wall))


def albedo(materials: tuple[Material, ...], table: np.ndarray, uv: np.ndarray, material: np.ndarray,
           footprint: np.ndarray) -> np.ndarray:
    """sRGB albedo (n, 3) in [0, 1] of hits with surface coordinates ``uv`` (n, 2) and ``material`` (n,) ids.

    ``footprint`` (n,) is the size of a pixel on the surface (m); misses (material -1) are black.
    """
    out = np.zeros((len(uv), 3))
    for m in np.unique(material):
        if m < 0:
            continue
        idx = np.flatnonzero(material == m)
        mat = materials[m]
        base = _pattern(mat, table, uv[idx], footprint[idx])
        if mat.contrast != 1.0:
            mean = mat.colors.mean(axis=0)
            base = mean + mat.contrast * (base - mean)
        detail = fbm(table, uv[idx] * 1.9 + 5.0, min(max(mat.wavelength / 6.0, 0.02), 0.25), footprint[idx],
                     mat.seed + 7)
        out[idx] = base * (1.0 + mat.grain * (detail - 0.5))[:, None]  # 0.8: the textured 0.6 + 0.8 detail
    return np.clip(out, 0.0, 1.0)


def sky_color(table: np.ndarray, dirs: np.ndarray, pixel_angle: np.ndarray, zenith: np.ndarray,
              horizon: np.ndarray, seed: int) -> np.ndarray:
    """Sky color (n, 3) of rig-frame directions ``dirs`` (n, 3) seen by pixels of ``pixel_angle`` (n,) radians:
    a gradient with clouds. It depends on direction only (the sky is at infinity for the texture, at the
    scene's max range for depth)."""
    up = -dirs[:, 1]
    elev = np.clip(up, 0.0, 1.0)
    base = _lerp(np.broadcast_to(horizon, dirs.shape), np.broadcast_to(zenith, dirs.shape), np.sqrt(elev))
    # clouds on a plane above the rig, seen through each direction
    lift = np.abs(up) + 0.08
    uv = dirs[:, [0, 2]] / lift[:, None] * 3.0
    cloud = fbm(table, uv, 4.0, pixel_angle * 3.0 / lift ** 2, seed)
    cover = np.clip((cloud - 0.5) * 4.0, 0.0, 1.0) * np.clip(up * 10.0, 0.0, 1.0)
    ground_haze = np.clip(-up * 10.0, 0.0, 1.0)
    sky = _lerp(base, np.ones_like(base) * 0.96, 0.85 * cover)
    return _lerp(sky, np.broadcast_to(horizon * 0.7, dirs.shape), ground_haze)
