"""Alignment: a pair's disparity -> range -> 3D points -> the reference grid, by a z-buffered forward splat.

Frames (``docs/architecture.md``): a pair's disparity lives in its pair frame, whose origin is the left
camera L and whose axes go to the rig by ``pair.rotation`` (``X_rig = pair.rotation @ X_pair + c_L``);
a camera's points go to the rig by ``X_rig = camera.rotation @ X_cam + camera.position``. The reference
grid is a projection (ERP by default) whose frame is the reference camera's frame turned by
``rotation_to_grid`` (``X_grid = rotation_to_grid @ X_ref``), origin at the reference camera's center;
:func:`pair_grid_rotation` gives the rotation for the Cassini grid of a pair (the paper's first pair).

Splat footprint. A source pixel is splatted to every grid pixel whose center lies in its footprint: an
axis-aligned box around its projection whose half-size is half the grid-pixel step to its neighbours
(a finite-difference Jacobian, per axis ``0.5 (|du/dcol| + |du/drow|)``). Differences across a depth edge
are dropped (a lone range jump larger than ``edge_tolerance``, relative), so footprints do not bridge an
occlusion; a footprint spans at most ``max_footprint`` of the grid's coarsest pixels (an angle, so ERP
rows near the poles still fill). This fills the sampling gaps where the grid is finer than the pair (ERP
rows near the poles, near surfaces seen from afar) for about two candidates per source pixel; measured
coverage is in ``benchmarks/fusion.py``. Each candidate takes the range along its grid pixel's own ray to
the source point's tangent plane (normal from the neighbours), so footprints do not smear range. The
z-buffer keeps the nearest candidate of every grid pixel (``scatter_reduce`` 'amin' on range); its
confidence travels with it. Pixels nothing lands on stay 0 in both outputs.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch

from ..cameras import camera_projection
from ..geometry.base import Projection, cached_rays
from ..geometry.cassini import Cassini
from ..geometry.cylindrical import Cylindrical
from ..geometry.remap import build_map, remap
from ..geometry.stereo import cassini_disparity_to_range, cylindrical_disparity_to_range
from ..rig import Camera, StereoPair

#: relative range jump between neighbouring pixels that counts as a depth edge (unless the steps are even)
EDGE_TOLERANCE = 0.1


def pair_range(disparity: torch.Tensor, pair: StereoPair, projection: Projection) -> torch.Tensor:
    """Range (m) from the pair's left camera of a disparity map ``(B, H, W)`` (or ``(H, W)``) in pixels.

    ``projection`` is the pair image (:class:`Cylindrical` or :class:`Cassini`, as from
    :func:`mcpdepth.pairs.pair_projection`); invalid disparities (<= 0, non-finite) give range 0.
    """
    if isinstance(projection, Cylindrical):
        return cylindrical_disparity_to_range(disparity, projection, pair.baseline)
    if isinstance(projection, Cassini):
        return cassini_disparity_to_range(disparity, projection, pair.baseline)
    raise TypeError(f"pair projection must be Cylindrical or Cassini, got {type(projection).__name__}")


@lru_cache(maxsize=16)
def _pixel_rays_tensor(projection: Projection, device: str, dtype: torch.dtype) -> torch.Tensor:
    rays, valid = cached_rays(projection)
    return torch.tensor(np.where(valid[..., None], rays, np.nan), dtype=dtype, device=device)


def pixel_rays(projection: Projection, like: torch.Tensor) -> torch.Tensor:
    """Unit rays ``(H, W, 3)`` of every pixel center (NaN where the pixel has none), on ``like``'s device/dtype.

    Cached per projection, device and dtype: treat the result as read-only.
    """
    dtype = like.dtype if like.is_floating_point() else torch.float32
    return _pixel_rays_tensor(projection, str(like.device), dtype)


def pair_points(rng: torch.Tensor, projection: Projection) -> torch.Tensor:
    """3D points ``(B, H, W, 3)`` in the pair frame (m) of a range map ``(B, H, W)`` on ``projection``'s pixels."""
    return pixel_rays(projection, rng) * rng[..., None]


def pair_grid_rotation(pair: StereoPair, reference: Camera) -> np.ndarray:
    """``rotation_to_grid`` for a grid in ``pair``'s frame (e.g. the Cassini grid of the first pair).

    It turns the reference camera's frame into the pair frame; the grid's origin stays at the reference
    camera's center, which is the pair frame's origin when ``reference`` is the pair's left camera.
    """
    return pair.camera_to_pair(reference)


def pair_to_grid_transform(pair: StereoPair, reference: Camera,
                           rotation_to_grid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` with ``X_grid = R @ X_pair + t`` (float64), composing pair -> rig -> reference -> grid."""
    r_ref = np.asarray(reference.rotation, np.float64)
    rg = np.eye(3) if rotation_to_grid is None else np.asarray(rotation_to_grid, np.float64)
    rot = rg @ r_ref.T @ np.asarray(pair.rotation, np.float64)
    t = rg @ r_ref.T @ (np.asarray(pair.left.position, np.float64) - np.asarray(reference.position, np.float64))
    return rot, t


def _wrap(d: torch.Tensor, period: int) -> torch.Tensor:
    """Signed difference on a periodic axis of ``period`` pixels, into [-period/2, period/2]."""
    return d - period * torch.round(d / period)


# Masks below are float 0/1 tensors built with sign/clamp and combined by multiplication: on CPU, torch's
# comparison, bool-conversion and ``where`` kernels run 3-10x slower than float arithmetic (benchmarks/fusion.py).
def _gt(a: torch.Tensor, b) -> torch.Tensor:
    """``a > b`` as a float 0/1 mask (finite inputs)."""
    return torch.sign(a - b).clamp_(min=0)


def _le(a: torch.Tensor, b) -> torch.Tensor:
    """``a <= b`` as a float 0/1 mask (finite inputs)."""
    return 1 - _gt(a, b)


@lru_cache(maxsize=16)
def _grid_geometry(grid: Projection) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planar pixel rays ``(3, H*W)`` of ``grid`` and how many of its coarsest pixels one pixel spans along u, v.

    The ratios ``(H*W,)`` (<= 1, e.g. ``cos(lat)`` along an ERP row) let a footprint limit be an angle.
    """
    u, v = grid.pixel_grid(np.float64)
    rays, _ = grid.pixel_to_ray(u, v)

    def angle(a, b):
        (ra, oka), (rb, okb) = grid.pixel_to_ray(*a), grid.pixel_to_ray(*b)
        ang = 2 * np.arcsin(np.clip(np.linalg.norm(ra - rb, axis=-1) / 2, 0, 1))
        return np.where(oka & okb, ang, np.nan)

    out = [np.ascontiguousarray(np.nan_to_num(rays.reshape(-1, 3).T, nan=0.0))]
    for a in (angle((u - 0.5, v), (u + 0.5, v)), angle((u, v - 0.5), (u, v + 0.5))):
        top = np.nanmax(a) if np.isfinite(a).any() else 1.0
        out.append(np.where(np.isfinite(a) & (a > 0), a / top, 1.0).reshape(-1))
    for a in out:
        a.flags.writeable = False
    return tuple(out)


@lru_cache(maxsize=16)
def _grid_tensors(grid: Projection, device: str, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
    return tuple(torch.tensor(np.array(a), dtype=dtype, device=device) for a in _grid_geometry(grid))


def _on_axis(x: torch.Tensor, n: int, periodic: bool) -> torch.Tensor:
    """Integer-valued pixel positions ``x`` (float) moved onto an axis of ``n`` pixels: wrapped or clamped."""
    return x - n * torch.floor(x / n) if periodic else x.clamp(0, n - 1)


def _roll(x: torch.Tensor, shift: int, dims: int) -> torch.Tensor:
    """``torch.roll`` by +-1 as a concatenation of two slices (several times faster along the last axis on CPU)."""
    n = x.shape[dims]
    if shift == 1:
        return torch.cat([x.narrow(dims, n - 1, 1), x.narrow(dims, 0, n - 1)], dims)
    return torch.cat([x.narrow(dims, 1, n - 1), x.narrow(dims, 0, 1)], dims)


def _forward_difference(f: torch.Tensor, dim: int) -> torch.Tensor:
    """``f[j+1] - f[j]`` along ``dim``, cyclically (the last entry is ``f[0] - f[-1]``), in one pass."""
    n = f.shape[dim]
    out = torch.empty_like(f)
    torch.sub(f.narrow(dim, 1, n - 1), f.narrow(dim, 0, n - 1), out=out.narrow(dim, 0, n - 1))
    torch.sub(f.narrow(dim, 0, 1), f.narrow(dim, n - 1, 1), out=out.narrow(dim, n - 1, 1))
    return out


def _local_geometry(u: torch.Tensor, v: torch.Tensor, pts: torch.Tensor, rng: torch.Tensor, valid: torch.Tensor,
                    periodic: dict[int, bool], period: tuple[int | None, int | None], edge_tolerance: float):
    """Per source pixel: grid-pixel steps to its same-surface neighbours and the surface tangents.

    For source columns (dim 3) and rows (dim 2) of planar ``(B, C, H, W)`` stacks (all finite; ``valid`` a
    float 0/1 mask), a neighbour counts when it exists (the far edge of a non-periodic axis has none) and
    its range is within ``edge_tolerance`` (relative) or its range step matches the next step's within
    that tolerance: differences across a depth edge are dropped, an evenly receding (grazing) surface is
    kept. Returns ``steps`` ``{dim: (B, 2, H, W)}`` (largest |du|, |dv| to such a neighbour, 0 if none)
    and ``tangents`` ``{dim: (B, 3, H, W)}`` (central difference of the 3D points, one-sided at edges, 0 if none).
    """
    f = torch.cat([u[:, None], v[:, None], pts, rng[:, None]], 1)  # (B, 6, H, W)
    ok = valid[:, None]
    steps, tangents = {}, {}
    for dim in (3, 2):
        fwd = _forward_difference(f, dim)
        # a link j -> j+1 is on one surface when its range jump is small, or equals a neighbouring link's
        # jump (a surface seen at a grazing angle steps evenly; a depth edge is one lone jump)
        jump, tol = fwd[:, 5:], edge_tolerance * f[:, 5:]
        evenness = torch.minimum((jump - _roll(jump, 1, dims=dim)).abs(), (jump - _roll(jump, -1, dims=dim)).abs())
        same_n = ok * _roll(ok, -1, dims=dim) * _le(torch.minimum(jump.abs(), evenness), tol)
        if not periodic[dim]:  # the roll brought in the far edge: no neighbour there
            same_n.select(dim, -1).fill_(0)
        for i, per in enumerate(period):
            if per is not None:
                fwd[:, i] = _wrap(fwd[:, i], per)
        # the backward link of j is the forward link of j-1: each term is its forward term plus its roll
        step_n = fwd[:, :2].abs() * same_n
        steps[dim] = torch.maximum(step_n, _roll(step_n, 1, dims=dim))
        tangent_n = fwd[:, 2:5] * same_n
        tangents[dim] = tangent_n + _roll(tangent_n, 1, dims=dim)
    return steps, tangents


def splat_points(points: torch.Tensor, confidence: torch.Tensor, grid: Projection, source_periodic_axis=None,
                 max_footprint: int = 8, edge_tolerance: float = EDGE_TOLERANCE) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward-splat points ``(B, H, W, 3)`` (grid frame, m; NaN or 0-range = none) into ``grid`` with a z-buffer.

    ``points`` keep their source image layout (rows, columns) so that each point's footprint is measured
    from its neighbours; ``source_periodic_axis`` ("u"/"v"/None) says which source axis wraps around.
    ``max_footprint`` (>= 1) bounds a footprint's side, in the grid's coarsest pixels (an angle, so ERP rows
    near the poles, whose pixels are narrower, still fill); 1 splats each point to its nearest grid pixel
    only. ``edge_tolerance`` is the relative range jump between neighbours that counts as a depth edge.

    Every grid pixel a point lands on gets the range along *that pixel's* ray to the point's local surface
    plane (normal from the neighbours' cross product), so footprints do not smear range; with no usable
    plane it gets the point's own range.

    Returns range ``(B, Hg, Wg)`` from the grid origin (0 where nothing landed) and the confidence
    ``(B, Hg, Wg)`` of the winning (nearest) point (0 there too).
    """
    if points.ndim != 4 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, H, W, 3), got {tuple(points.shape)}")
    return _splat_planar(points.permute(0, 3, 1, 2).contiguous(), confidence, grid, source_periodic_axis,
                         max_footprint, edge_tolerance)


def _splat_planar(pts: torch.Tensor, confidence: torch.Tensor, grid: Projection, source_periodic_axis,
                  max_footprint: int, edge_tolerance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`splat_points` on planar points ``(B, 3, H, W)`` (per-component ops on contiguous planes are fast)."""
    if confidence.shape != (pts.shape[0], *pts.shape[2:]):
        raise ValueError(f"confidence {tuple(confidence.shape)} does not match points {tuple(pts.shape)}")
    if max_footprint < 1:
        raise ValueError(f"max_footprint must be >= 1, got {max_footprint}")
    b, hg, wg = pts.shape[0], grid.height, grid.width
    dev, dt = pts.device, pts.dtype
    finite = torch.isfinite(pts.sum(1)).to(dt)
    pts = torch.nan_to_num(pts, nan=0.0, posinf=0.0, neginf=0.0) * finite[:, None]
    rng = torch.sqrt((pts * pts).sum(1))
    valid = finite * _gt(rng, 0.0)
    rays = pts / rng.clamp_min(torch.finfo(dt).tiny)[:, None]
    rays[:, 2] += 1 - valid  # any unit ray where there is no point: the pixel is dropped below
    u, v, ok = grid.ray_to_pixel(rays.permute(0, 2, 3, 1))
    valid = valid * ok
    rng = rng * valid

    pu = wg if grid.periodic_axis == "u" else None
    pv = hg if grid.periodic_axis == "v" else None
    periodic = {3: source_periodic_axis == "u", 2: source_periodic_axis == "v"}  # source columns, rows
    steps, tangents = _local_geometry(u, v, pts, rng, valid, periodic, (pu, pv), edge_tolerance)
    # footprint half-size in grid pixels: half the finite-difference Jacobian's row sums
    half_uv = 0.5 * (steps[3] + steps[2])
    hu, hv = half_uv[:, 0], half_uv[:, 1]
    (ax, ay, az), (bx, by, bz) = tangents[3].unbind(1), tangents[2].unbind(1)
    normal = torch.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], 1)  # (B, 3, H, W)
    n_hat = normal / torch.sqrt((normal * normal).sum(1, keepdim=True)).clamp_min(torch.finfo(dt).tiny)

    # per source pixel: footprint box, and the tangent plane as (unit normal, normal . point)
    g_rays, g_su, g_sv = _grid_tensors(grid, str(dev), dt)
    ru, rv = torch.round(u), torch.round(v)  # the nearest grid pixel
    near = (_on_axis(rv, hg, bool(pv)) * wg + _on_axis(ru, wg, bool(pu))).reshape(-1).long()
    half = (max_footprint - 1) / 2 + 0.5
    hu = torch.minimum(hu.reshape(-1), half / g_su.index_select(0, near))
    hv = torch.minimum(hv.reshape(-1), half / g_sv.index_select(0, near))
    u, v, ru, rv = u.reshape(-1), v.reshape(-1), ru.reshape(-1), rv.reshape(-1)
    # grid pixel centers k with |k - u| <= hu, and always the nearest one: when the box holds any center
    # it holds the nearest, so min/max with round(u) only fills an empty footprint with that pixel
    u0, u1 = torch.minimum(torch.ceil(u - hu), ru), torch.maximum(torch.floor(u + hu), ru)
    v0, v1 = torch.minimum(torch.ceil(v - hv), rv), torch.maximum(torch.floor(v + hv), rv)
    nu, nv = u1 - u0 + 1, v1 - v0 + 1
    if pu:  # a footprint never wraps onto itself
        nu = nu.clamp(max=wg)
    if pv:
        nv = nv.clamp(max=hg)
    counts = (nu * nv * valid.reshape(-1)).long()

    # candidates: one per (source pixel, grid pixel of its footprint); gathers of 1-D planes are fast
    src = torch.repeat_interleave(torch.arange(counts.numel(), device=dev), counts)
    k = (torch.arange(src.numel(), device=dev) - (torch.cumsum(counts, 0) - counts).index_select(0, src)).to(dt)
    n_c = nu.index_select(0, src)
    dv = torch.floor((k + 0.5) / n_c)  # footprints are small: exact in floating point
    tu = u0.index_select(0, src) + (k - dv * n_c)
    tv = v0.index_select(0, src) + dv
    # periodic axes wrap; on the others a footprint past the edge lands on the edge pixel, which the
    # footprint covers anyway (same pixel ray, same candidate range)
    pix = (_on_axis(tv, hg, bool(pv)) * wg + _on_axis(tu, wg, bool(pu))).long()  # exact: grids stay far below 2**24 pixels
    # range along the grid pixel's ray to the source point's tangent plane, where that is well posed
    n_flat = n_hat.permute(1, 0, 2, 3).reshape(3, -1)
    den = sum(n_flat[i].index_select(0, src) * g_rays[i].index_select(0, pix) for i in range(3))
    num = (n_hat * pts).sum(1).reshape(-1).index_select(0, src)
    r0 = rng.reshape(-1).index_select(0, src)
    steep = _gt(den.abs(), 0.1)
    r_plane = num / (den + (1 - steep))  # the denominator is >= 0.9 in magnitude where not steep
    # posed: 0.5 r0 < r_plane < 2 r0, i.e. (r_plane - r0 / 2) (r0 - r_plane / 2) > 0
    posed = steep * _gt(torch.sub(r_plane, r0, alpha=0.5) * torch.sub(r0, r_plane, alpha=0.5), 0.0)
    cand = r0 + posed * (r_plane - r0)

    n = b * hg * wg
    flat = pix if b == 1 else pix + torch.div(src, pts.shape[2] * pts.shape[3], rounding_mode="floor") * (hg * wg)
    zbuf = torch.full((n,), math.inf, dtype=dt, device=dev)
    zbuf.scatter_reduce_(0, flat, cand, reduce="amin")
    win = _le(cand, zbuf.index_select(0, flat))  # every candidate is >= its pixel's minimum
    c_src = confidence.to(dt).reshape(-1).index_select(0, src)
    conf = torch.zeros(n, dtype=dt, device=dev)
    conf.scatter_reduce_(0, flat, c_src * win, reduce="amax")
    return torch.nan_to_num(zbuf, posinf=0.0).reshape(b, hg, wg), conf.reshape(b, hg, wg)


def splat_pair(disparity: torch.Tensor, confidence: torch.Tensor, pair: StereoPair, projection: Projection,
               reference: Camera, grid: Projection, rotation_to_grid: np.ndarray | None = None,
               max_footprint: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """A pair's disparity ``(B, H, W)`` (or ``(H, W)``) and confidence, aligned with the reference ``grid``.

    Args:
        disparity: pixels, on the pair image ``projection`` (cylindrical or Cassini), in the pair's frame.
        confidence: same shape, in [0, 1].
        pair, reference: the rig's pair and the camera whose view the result is in.
        grid: the output projection, e.g. ``ERP(H, 2H)`` (default frame: the reference camera's) or
            ``Cassini(H, H/2)`` with ``rotation_to_grid = pair_grid_rotation(first_pair, reference)``.
        rotation_to_grid: 3x3, reference camera frame -> grid frame (None: identity).
        max_footprint: largest footprint side in grid pixels (see the module notes); 1 = nearest pixel only.

    Returns:
        range ``(B, Hg, Wg)`` in meters from the reference camera's center (0 = nothing visible) and the
        confidence of the nearest surface splatted there (0 where range is 0). Same device and dtype as
        ``disparity`` (float32 for integer input).
    """
    squeeze = disparity.ndim == 2
    if squeeze:
        disparity, confidence = disparity[None], confidence[None]
    if disparity.shape != confidence.shape:
        raise ValueError(f"disparity {tuple(disparity.shape)} and confidence {tuple(confidence.shape)} differ")
    if tuple(disparity.shape[-2:]) != projection.shape:
        raise ValueError(f"disparity is {tuple(disparity.shape[-2:])} but the pair image is {projection.shape}")
    disparity = disparity if disparity.is_floating_point() else disparity.float()
    rng = pair_range(disparity, pair, projection)
    rot, t = pair_to_grid_transform(pair, reference, rotation_to_grid)
    # rotate the pixel rays once, then scale by range: planar (B, 3, H, W) points in the grid frame
    rays = torch.einsum("ij,hwj->ihw", torch.as_tensor(rot, dtype=rng.dtype, device=rng.device), pixel_rays(projection, rng))
    t_t = torch.as_tensor(t, dtype=rng.dtype, device=rng.device)[None, :, None, None]
    pts = (rays[None] * rng[:, None] + t_t) * _gt(rng, 0.0)[:, None]  # no range: (0, 0, 0), dropped
    out_r, out_c = _splat_planar(pts, confidence.to(pts.dtype), grid, projection.periodic_axis, max_footprint,
                                 EDGE_TOLERANCE)
    return (out_r[0], out_c[0]) if squeeze else (out_r, out_c)


def panoramas_in_grid(image: torch.Tensor, camera: Camera, reference: Camera, grid: Projection,
                      rotation_to_grid: np.ndarray | None = None) -> torch.Tensor:
    """A camera's image ``(..., H, W)`` (channels first) resampled into the reference grid by rotation only.

    The fusion network's panorama input: every camera's colors in the reference grid's orientation.
    The camera's offset from the reference center is not corrected (that needs depth), as MODE feeds each
    view's own panorama. Bilinear; pixels with no source ray are 0.
    """
    src = camera_projection(camera, image.shape[-2], image.shape[-1])
    rg = np.eye(3) if rotation_to_grid is None else np.asarray(rotation_to_grid, np.float64)
    # grid-frame rays -> reference frame -> rig -> this camera's frame
    to_src = np.asarray(camera.rotation, np.float64).T @ np.asarray(reference.rotation, np.float64) @ rg.T
    return remap(image, build_map(src, grid, rotation=to_src), mode="bilinear")
