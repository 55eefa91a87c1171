"""Render a camera of any projection (ERP, Cassini, cylindrical, pinhole ...) in a scene: color and range.

The camera's frame is ``camera.rotation`` (camera-to-rig) and ``camera.position`` (rig frame, m); the
projection maps its pixels to rays in that frame. Range is measured at pixel centers (float32 m, the
Euclidean distance from the camera center; ``scene.max_range`` for the sky, 0 where the projection has
no ray); color is averaged over ``supersample`` x ``supersample`` rays per pixel against aliasing.
Shading is Lambertian (view-independent): a hemisphere ambient term plus a point light (indoor) or the
sun (outdoor).
"""

from __future__ import annotations

import numpy as np

from ..cameras import camera_projection
from ..geometry.base import Projection
from ..rig import Camera, Rig
from .raycast import Hit, cast
from .scene import Scene
from .textures import albedo, lattice, sky_color


def pixel_angle(projection: Projection, u: np.ndarray, v: np.ndarray, rays: np.ndarray | None = None) -> np.ndarray:
    """Angular size (rad) of the pixels at ``u, v`` (their ``rays`` if known): the larger angle to the next
    column's and the next row's ray."""
    r0 = projection.pixel_to_ray(u, v)[0] if rays is None else rays
    ru, _ = projection.pixel_to_ray(u + 1.0, v)
    rv, _ = projection.pixel_to_ray(u, v + 1.0)
    cu = np.clip(np.einsum("...i,...i->...", r0, ru), -1.0, 1.0)
    cv = np.clip(np.einsum("...i,...i->...", r0, rv), -1.0, 1.0)
    return np.maximum(np.arccos(cu), np.arccos(cv))


def shade(scene: Scene, origin: np.ndarray, dirs: np.ndarray, hit: Hit, angle: np.ndarray) -> np.ndarray:
    """sRGB color (n, 3) in [0, 1] of rays ``dirs`` (n, 3) from ``origin`` with hits ``hit``, pixel ``angle`` (n,)."""
    table = lattice(scene.noise_seed)
    sky = ~hit.hit | (hit.t > scene.max_range)
    out = np.empty((len(dirs), 3))
    if sky.any():
        out[sky] = sky_color(table, dirs[sky], angle[sky], scene.sky[0], scene.sky[1], scene.noise_seed + 1)
    s = np.flatnonzero(~sky)
    if s.size:
        t, n, d = hit.t[s], hit.normal[s], dirs[s]
        cos_i = np.abs(np.einsum("ij,ij->i", n, d))
        footprint = t * angle[s] / np.maximum(cos_i, 0.2)
        base = albedo(scene.materials, table, hit.uv[s], hit.material[s], footprint)
        light = 0.35 + 0.15 * (-n[:, 1])
        if scene.sun is not None:
            light = light + 0.65 * np.clip(n @ scene.sun, 0.0, None)
        if scene.light is not None:
            to_light = scene.light - (origin + t[:, None] * d)
            dist = np.linalg.norm(to_light, axis=1)
            ndl = np.clip(np.einsum("ij,ij->i", n, to_light) / np.maximum(dist, 1e-9), 0.0, None)
            light = light + 0.7 * ndl / (1.0 + 0.03 * dist * dist)
        out[s] = base * light[:, None]
    return np.clip(out, 0.0, 1.0)


def render_camera(scene: Scene, camera: Camera, projection: Projection, supersample: int = 1
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Render ``camera`` through ``projection``.

    Returns:
        rgb: uint8 (H, W, 3), black where the projection has no ray.
        range: float32 (H, W) m from the camera center along each pixel center's ray; ``scene.max_range``
            for the sky and 0 where the projection has no ray.
    """
    supersample = int(supersample)
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    h, w = projection.shape
    origin = np.asarray(camera.position, np.float64)
    rot = np.asarray(camera.rotation, np.float64)
    u, v = projection.pixel_grid(np.float64)
    rays, valid = projection.pixel_to_ray(u, v)
    valid = valid.reshape(-1)
    idx = np.flatnonzero(valid)
    local = rays.reshape(-1, 3)[idx]
    dirs = local @ rot.T
    hit = cast(scene.primitives, origin, dirs)
    rng = np.zeros(h * w, np.float32)
    rng[idx] = np.minimum(hit.t, scene.max_range)
    angle = pixel_angle(projection, u.reshape(-1)[idx], v.reshape(-1)[idx], local)
    if supersample == 1:
        color = shade(scene, origin, dirs, hit, angle)
    else:
        color = np.zeros((idx.size, 3))
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        uu, vv = u.reshape(-1)[idx], v.reshape(-1)[idx]
        # one sub-grid position at a time: memory stays at one ray per pixel
        for du in offsets:
            for dv in offsets:
                sub, _ = projection.pixel_to_ray(uu + du, vv + dv)
                sub_dirs = sub @ rot.T
                color += shade(scene, origin, sub_dirs, cast(scene.primitives, origin, sub_dirs), angle / supersample)
        color /= supersample ** 2
    rgb = np.zeros((h * w, 3), np.uint8)
    rgb[idx] = np.round(color * 255.0).astype(np.uint8)
    return rgb.reshape(h, w, 3), rng.reshape(h, w)


def render_range(scene: Scene, camera: Camera, projection: Projection) -> np.ndarray:
    """Range only (float32 (H, W) m, as in :func:`render_camera`), without shading: for ground truth."""
    u, v = projection.pixel_grid(np.float64)
    rays, valid = projection.pixel_to_ray(u, v)
    valid = valid.reshape(-1)
    idx = np.flatnonzero(valid)
    dirs = rays.reshape(-1, 3)[idx] @ np.asarray(camera.rotation, np.float64).T
    hit = cast(scene.primitives, np.asarray(camera.position, np.float64), dirs)
    rng = np.zeros(valid.size, np.float32)
    rng[idx] = np.minimum(hit.t, scene.max_range)
    return rng.reshape(projection.shape)


def render_rig(scene: Scene, rig: Rig, height: int, supersample: int = 1) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every camera of ``rig`` in its own model at ``height`` x ``2 * height``: ``{name: (rgb, range)}``."""
    return {cam.name: render_camera(scene, cam, camera_projection(cam, height, 2 * height), supersample)
            for cam in rig.cameras}
