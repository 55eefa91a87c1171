"""Scene primitives: spheres, oriented boxes (and rooms: boxes seen from inside), capped cylinders, planes.

Every primitive lives in the rig frame (meters; x right, y down, z forward) and offers

- ``distance(origin (3,), dirs (n, 3)) -> t (n,)``: the nearest hit at ``t > EPS`` along unit ``dirs``
  (``inf`` where the ray misses);
- ``surface(origin, dirs, t) -> (normal (n, 3), uv (n, 2), material (n,))`` at those hits: the outward unit
  normal, surface coordinates in meters for texturing (view-independent, so every camera sees the same
  texture), and the material index of the face hit (computed once per ray, for the winning primitive);
- ``sdf(points (m, 3)) -> (m,)``: signed distance (m), positive outside the solid (for a room: inside it),
  used to keep primitives clear of the cameras;
- ``bound() -> (center, radius) | None``: a bounding sphere for culling (None: always tested).

All math is vectorized over rays (float64); a scene's caster loops over primitives, never over pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: minimum hit distance along a ray (m): avoids re-hitting the surface a ray starts on
EPS = 1e-6

#: which two local axes give a face's surface coordinates, per normal axis
_OTHER_AXES = np.array([[2, 1], [0, 2], [0, 1]])


def _frozen(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.flags.writeable = False


def yaw_rotation(angle: float) -> np.ndarray:
    """Rotation about the vertical (y) axis by ``angle`` radians, local-to-rig (3x3)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def planar_uv(q: np.ndarray, axis: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """Surface coordinates (m) of local points ``q`` (n, 3) on faces with normal ``axis`` (n,) and ``sign`` (n,).

    The two coordinates are the local axes other than the normal's; each of the six faces is shifted by
    its own offset so that faces do not repeat one another's texture.
    """
    idx = _OTHER_AXES[axis]
    uv = np.take_along_axis(q, idx, axis=1)
    face = 2 * axis + (sign > 0)
    return uv + (face * 37.0)[:, None]


@dataclass(frozen=True, eq=False)
class Sphere:
    """Sphere of ``radius`` (m) around ``center`` (3,)."""

    center: np.ndarray
    radius: float
    material: int = 0

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, np.float64).reshape(3))
        _frozen(self.center)

    def bound(self):
        return self.center, float(self.radius)

    def sdf(self, points: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.asarray(points, np.float64) - self.center, axis=-1) - self.radius

    def distance(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        oc = origin - self.center
        b = dirs @ oc
        c = float(oc @ oc) - self.radius ** 2
        disc = b * b - c
        s = np.sqrt(np.maximum(disc, 0.0))
        t0, t1 = -b - s, -b + s
        t = np.where(t0 > EPS, t0, np.where(t1 > EPS, t1, np.inf))
        return np.where(disc >= 0, t, np.inf)

    def surface(self, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray):
        q = origin + t[:, None] * dirs - self.center
        normal = q / self.radius
        axis = np.abs(normal).argmax(1)
        sign = np.take_along_axis(normal, axis[:, None], 1)[:, 0]
        return normal, planar_uv(q, axis, sign), np.full(len(t), self.material, np.int64)


@dataclass(frozen=True, eq=False)
class Box:
    """Box of half sizes ``half`` (3,) around ``center``; ``rotation`` is local-to-rig (3x3).

    ``materials`` holds one material per face, in the order -x, +x, -y, +y, -z, +z (local axes); an int
    gives all faces the same one. With ``inside=True`` the box is a room: rays from inside hit its walls.
    """

    center: np.ndarray
    half: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    materials: np.ndarray | int = 0
    inside: bool = False

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, np.float64).reshape(3))
        object.__setattr__(self, "half", np.asarray(self.half, np.float64).reshape(3))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, np.float64).reshape(3, 3))
        mats = np.broadcast_to(np.asarray(self.materials, np.int64), (6,)).copy()
        object.__setattr__(self, "materials", mats)
        _frozen(self.center, self.half, self.rotation, self.materials)

    def bound(self):
        return None if self.inside else (self.center, float(np.linalg.norm(self.half)))

    def _outside_sdf(self, points: np.ndarray) -> np.ndarray:
        q = np.abs((np.asarray(points, np.float64) - self.center) @ self.rotation) - self.half
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)

    def sdf(self, points: np.ndarray) -> np.ndarray:
        d = self._outside_sdf(points)
        return -d if self.inside else d

    def distance(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        o = (origin - self.center) @ self.rotation
        d = dirs @ self.rotation
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1 = (-self.half - o) * inv
            t2 = (self.half - o) * inv
            # fmin/fmax: a ray parallel to a slab whose origin lies on its plane gives nan (0 * inf); ignore it
            t_near = np.fmin(t1, t2).max(1)
            t_far = np.fmax(t1, t2).min(1)
        ok = t_near <= t_far
        if self.inside:
            return np.where(ok & (t_far > EPS), t_far, np.inf)
        return np.where(ok & (t_near > EPS), t_near, np.where(ok & (t_far > EPS), t_far, np.inf))

    def surface(self, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray):
        q = (origin - self.center) @ self.rotation + t[:, None] * (dirs @ self.rotation)
        axis = (np.abs(q) / self.half).argmax(1)
        sign = np.sign(np.take_along_axis(q, axis[:, None], 1)[:, 0])
        sign = np.where(sign == 0, 1.0, sign)
        n_local = np.zeros_like(q)
        np.put_along_axis(n_local, axis[:, None], sign[:, None], 1)
        normal = n_local @ self.rotation.T
        uv = planar_uv(q, axis, sign)
        return normal, uv, self.materials[2 * axis + (sign > 0)]


@dataclass(frozen=True, eq=False)
class Cylinder:
    """Capped cylinder of ``radius`` and half length ``half_height`` along its local y axis.

    ``rotation`` is local-to-rig (identity: an upright cylinder); ``materials`` = (side, caps) or one int.
    """

    center: np.ndarray
    radius: float
    half_height: float
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    materials: np.ndarray | int = 0

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, np.float64).reshape(3))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, np.float64).reshape(3, 3))
        object.__setattr__(self, "materials", np.broadcast_to(np.asarray(self.materials, np.int64), (2,)).copy())
        _frozen(self.center, self.rotation, self.materials)

    def bound(self):
        return self.center, float(np.hypot(self.radius, self.half_height))

    def sdf(self, points: np.ndarray) -> np.ndarray:
        q = (np.asarray(points, np.float64) - self.center) @ self.rotation
        d = np.stack([np.hypot(q[..., 0], q[..., 2]) - self.radius, np.abs(q[..., 1]) - self.half_height], -1)
        return np.minimum(d.max(-1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=-1)

    def distance(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        o = (origin - self.center) @ self.rotation
        d = dirs @ self.rotation
        r, h = self.radius, self.half_height
        a = d[:, 0] ** 2 + d[:, 2] ** 2
        b = o[0] * d[:, 0] + o[2] * d[:, 2]
        c = o[0] ** 2 + o[2] ** 2 - r * r
        disc = b * b - a * c
        side_ok = (disc >= 0) & (a > 1e-18)
        s = np.sqrt(np.where(side_ok, disc, 0.0))
        a_safe = np.where(side_ok, a, 1.0)
        cands = []
        for t_side in ((-b - s) / a_safe, (-b + s) / a_safe):
            y = o[1] + t_side * d[:, 1]
            cands.append(np.where(side_ok & (np.abs(y) <= h) & (t_side > EPS), t_side, np.inf))
        dy = np.where(np.abs(d[:, 1]) > 1e-18, d[:, 1], 1e-18)
        for cap in (-h, h):
            t_cap = (cap - o[1]) / dy
            x, z = o[0] + t_cap * d[:, 0], o[2] + t_cap * d[:, 2]
            cands.append(np.where((x * x + z * z <= r * r) & (t_cap > EPS), t_cap, np.inf))
        return np.minimum(np.minimum(cands[0], cands[1]), np.minimum(cands[2], cands[3]))

    def surface(self, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray):
        q = (origin - self.center) @ self.rotation + t[:, None] * (dirs @ self.rotation)
        r, h = self.radius, self.half_height
        # the side where the point is farther (relatively) from the caps' planes than from the mantle
        on_side = np.abs(np.abs(q[:, 1]) - h) > np.abs(np.hypot(q[:, 0], q[:, 2]) - r)
        n_side = np.stack([q[:, 0] / r, np.zeros_like(t), q[:, 2] / r], 1)
        cap_sign = np.where(q[:, 1] < 0, -1.0, 1.0)
        n_cap = np.stack([np.zeros_like(t), cap_sign, np.zeros_like(t)], 1)
        n_local = np.where(on_side[:, None], n_side, n_cap)
        normal = n_local @ self.rotation.T
        # side: unrolled (arc length, height); caps: the disc's plane (shifted so caps differ from the side)
        uv_side = np.stack([np.arctan2(q[:, 0], q[:, 2]) * r, q[:, 1]], 1)
        uv_cap = np.stack([q[:, 0], q[:, 2]], 1) + (50.0 + 20.0 * cap_sign)[:, None]
        uv = np.where(on_side[:, None], uv_side, uv_cap)
        return normal, uv, np.where(on_side, self.materials[0], self.materials[1])


@dataclass(frozen=True, eq=False)
class Plane:
    """Infinite plane ``normal . x = offset`` (``normal`` unit, pointing to the side the cameras are on)."""

    normal: np.ndarray
    offset: float
    material: int = 0

    def __post_init__(self):
        n = np.asarray(self.normal, np.float64).reshape(3)
        object.__setattr__(self, "normal", n / np.linalg.norm(n))
        _frozen(self.normal)

    def bound(self):
        return None

    def sdf(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, np.float64) @ self.normal - self.offset

    def _tangents(self) -> tuple[np.ndarray, np.ndarray]:
        helper = np.array([1.0, 0.0, 0.0]) if abs(self.normal[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
        t1 = np.cross(self.normal, helper)
        t1 /= np.linalg.norm(t1)
        return t1, np.cross(self.normal, t1)

    def distance(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        denom = dirs @ self.normal
        dist = self.offset - float(origin @ self.normal)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = dist / denom
        return np.where(np.isfinite(t) & (t > EPS), t, np.inf)

    def surface(self, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray):
        p = origin + t[:, None] * dirs
        t1, t2 = self._tangents()
        uv = np.stack([p @ t1, p @ t2], 1)
        normal = np.broadcast_to(self.normal, dirs.shape).copy()
        return normal, uv, np.full(len(t), self.material, np.int64)


Primitive = Sphere | Box | Cylinder | Plane
