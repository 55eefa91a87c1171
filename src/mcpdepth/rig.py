"""The rig file: cameras with poses in one rig frame, loaded and validated (``shared/spec/conventions.md``).

``X_rig = rotation @ X_cam + position``; rotation is camera-to-rig, row-major in the file.
Every problem with a rig raises :class:`~mcpdepth.errors.InputError` with a one-line message naming the file.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .errors import InputError
from .io.text import read_text_file

#: camera models a rig may name; each maps to a factory of its projection (see :mod:`mcpdepth.cameras`)
MIN_CAMERA_DISTANCE_M = 1e-3
ORTHONORMAL_TOL = 1e-6  # accepted as is
REORTHONORMALIZE_TOL = 1e-3  # re-orthonormalized (rounding in the file); larger errors are rejected


@dataclass(frozen=True, eq=False)
class Camera:
    """One camera of a rig. ``rotation`` is camera-to-rig (3x3), ``position`` its center in the rig frame (m)."""

    name: str
    model: str
    position: np.ndarray
    rotation: np.ndarray
    image: str | None = None
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        for a in (self.position, self.rotation):
            a.flags.writeable = False

    def to_json(self) -> dict:
        d = {"name": self.name, "model": self.model, "position": self.position.tolist(),
             "rotation": self.rotation.tolist()}
        if self.image is not None:
            d["image"] = self.image
        d.update(self.params)
        return d


@dataclass(frozen=True, eq=False)
class StereoPair:
    """Cameras ``left`` (L) and ``right`` (R), with the pair frame: x on the baseline from L to R.

    ``rotation`` is pair-to-rig; its columns are the pair frame's x, y, z axes in the rig frame.
    Roll choice (where theta = 0 lies): y is L's "down" axis made perpendicular to the baseline, so a
    level pair looks upright in the middle of its panorama; when the baseline is within 30° of L's
    down axis (a top-bottom pair) z is L's forward axis made perpendicular instead, and y = z × x.
    """

    index: int
    left: Camera
    right: Camera
    baseline: float
    rotation: np.ndarray

    @property
    def name(self) -> str:
        return f"{self.left.name}-{self.right.name}"

    def camera_to_pair(self, camera: Camera) -> np.ndarray:
        """Rotation taking rays in ``camera``'s frame into the pair frame."""
        return self.rotation.T @ camera.rotation

    @property
    def left_to_pair(self) -> np.ndarray:
        return self.camera_to_pair(self.left)

    @property
    def right_to_pair(self) -> np.ndarray:
        return self.camera_to_pair(self.right)


def pair_rotation(position_left, position_right, rotation_left) -> np.ndarray:
    """Pair-to-rig rotation for cameras at the given centers (see :class:`StereoPair` for the roll)."""
    b = np.asarray(position_right, float) - np.asarray(position_left, float)
    x = b / np.linalg.norm(b)
    down, forward = np.asarray(rotation_left, float)[:, 1], np.asarray(rotation_left, float)[:, 2]
    if abs(float(x @ down)) <= math.cos(math.radians(30)):
        y = down - (down @ x) * x
        y /= np.linalg.norm(y)
        z = np.cross(x, y)
    else:
        z = forward - (forward @ x) * x
        z /= np.linalg.norm(z)
        y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


@dataclass(frozen=True, eq=False)
class Rig:
    cameras: tuple[Camera, ...]
    reference: str
    path: Path | None = None

    def __post_init__(self):
        validate_cameras(self.cameras, self.reference, str(self.path) if self.path else None)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"no camera named {name!r} (cameras: {', '.join(self.names)})", self._where)

    @property
    def _where(self) -> str | None:
        return str(self.path) if self.path else None

    @property
    def reference_camera(self) -> Camera:
        return self.camera(self.reference)

    def pairs(self) -> list[StereoPair]:
        """All m(m-1)/2 pairs (i < j in file order, i the left camera), as Deep360's 12, 13, 14, 23, 24, 34.

        The reference camera's pairs come first so that pair 0 is the pair whose left camera is the
        reference (the paper's first pair) whenever the reference is listed first.
        """
        out = []
        for k, (a, b) in enumerate(itertools.combinations(self.cameras, 2)):
            base = float(np.linalg.norm(b.position - a.position))
            out.append(StereoPair(k, a, b, base, pair_rotation(a.position, b.position, a.rotation)))
        return out

    def pair(self, left: str, right: str) -> StereoPair:
        """The pair (left, right) in that order, even when the file lists ``right`` first."""
        a, b = self.camera(left), self.camera(right)
        if a is b:
            raise InputError(f"a pair needs two different cameras, got {left!r} twice", self._where)
        base = float(np.linalg.norm(b.position - a.position))
        return StereoPair(0, a, b, base, pair_rotation(a.position, b.position, a.rotation))

    def to_json(self) -> dict:
        return {"reference": self.reference, "cameras": [c.to_json() for c in self.cameras]}

    def write(self, path: str | Path) -> Path:
        """Write the rig file to ``path`` (atomically), image paths as :func:`stored_image_path` gives them."""
        from .io.atomic import write_text_atomic

        path = Path(path)
        data = self.to_json()
        for cam, entry in zip(self.cameras, data["cameras"]):
            image = self.image_path(cam)
            if image is not None:
                entry["image"] = stored_image_path(path, image)
        return write_text_atomic(path, json.dumps(data, indent=2) + "\n")

    def image_path(self, camera: Camera) -> Path | None:
        if camera.image is None:
            return None
        p = Path(camera.image)
        return p if p.is_absolute() or self.path is None else self.path.parent / p


def stored_image_path(rig_file: str | Path, image: str | Path) -> str:
    """``image`` as a rig file at ``rig_file`` stores it: relative to the file's folder when inside it, else absolute."""
    import os

    image, base = Path(image).resolve(), Path(rig_file).resolve().parent
    return os.path.relpath(image, base) if image.is_relative_to(base) else str(image)


def _finite_array(value: Any, shape: tuple, what: str, where: str | None) -> np.ndarray:
    try:
        a = np.array(value, dtype=np.float64)  # a copy: Camera freezes it, the caller's array must stay writable
    except (TypeError, ValueError):
        raise InputError(f"{what} must be numbers with shape {shape}", where) from None
    if a.shape != shape:
        raise InputError(f"{what} must have shape {shape}, got {a.shape}", where)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} contains NaN or infinity", where)
    return a


def check_rotation(r: np.ndarray, what: str, where: str | None) -> np.ndarray:
    """Return a proper rotation: exact ones as is, slightly rounded ones re-orthonormalized; reject the rest."""
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if det <= 0:
        raise InputError(f"{what} is not a rotation (determinant {det:.6g}; a reflection or singular)", where)
    if err > REORTHONORMALIZE_TOL:
        raise InputError(f"{what} is not a rotation (|R^T R - I| = {err:.3g} > {REORTHONORMALIZE_TOL})", where)
    if err > ORTHONORMAL_TOL:
        u, _, vt = np.linalg.svd(r)
        r = u @ vt
    return r


def validate_cameras(cameras, reference: str, where: str | None) -> None:
    if len(cameras) < 2:
        raise InputError(f"a rig needs at least 2 cameras, got {len(cameras)}", where)
    names = [c.name for c in cameras]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"duplicate camera name(s): {', '.join(dup)}", where)
    if reference not in names:
        raise InputError(f"reference camera {reference!r} is not in the rig (cameras: {', '.join(names)})", where)
    for a, b in itertools.combinations(cameras, 2):
        dist = float(np.linalg.norm(a.position - b.position))
        if dist < MIN_CAMERA_DISTANCE_M:
            raise InputError(f"cameras {a.name!r} and {b.name!r} are {dist * 1000:.3g} mm apart (< 1 mm): no baseline", where)


REQUIRED_FIELDS = ("name", "model", "position", "rotation")


def camera_from_json(entry: Any, index: int, where: str | None,
                     known_models: Callable[[], set[str]] | None = None) -> Camera:
    if not isinstance(entry, dict):
        raise InputError(f"cameras[{index}] must be an object", where)
    missing = [k for k in REQUIRED_FIELDS if k not in entry]
    if missing:
        raise InputError(f"cameras[{index}] is missing field(s): {', '.join(missing)}", where)
    name = entry["name"]
    if not isinstance(name, str) or not name:
        raise InputError(f"cameras[{index}].name must be a non-empty string", where)
    model = entry["model"]
    from .cameras import MODELS

    if model not in MODELS:
        raise InputError(f"camera {name!r}: unknown camera model {model!r} (known: {', '.join(sorted(MODELS))})", where)
    position = _finite_array(entry["position"], (3,), f"camera {name!r} position", where)
    rotation = _finite_array(entry["rotation"], (3, 3), f"camera {name!r} rotation", where)
    rotation = check_rotation(rotation, f"camera {name!r} rotation", where)
    image = entry.get("image")
    if image is not None and not isinstance(image, str):
        raise InputError(f"camera {name!r}: image must be a path string", where)
    params = {k: v for k, v in entry.items() if k not in REQUIRED_FIELDS and k != "image"}
    cam = Camera(name=name, model=model, position=position, rotation=rotation, image=image, params=params)
    MODELS[model].validate(cam, where)
    return cam


def rig_from_json(data: Any, path: str | Path | None = None) -> Rig:
    where = str(path) if path else None
    if not isinstance(data, dict):
        raise InputError("a rig file must hold a JSON object", where)
    cams = data.get("cameras")
    if not isinstance(cams, list):
        raise InputError("missing field: cameras (a list of camera objects)", where)
    cameras = tuple(camera_from_json(c, i, where) for i, c in enumerate(cams))
    if len(cameras) < 2:
        raise InputError(f"a rig needs at least 2 cameras, got {len(cameras)}", where)
    reference = data.get("reference", cameras[0].name)
    if not isinstance(reference, str):
        raise InputError("reference must be a camera name", where)
    return Rig(cameras=cameras, reference=reference, path=Path(path) if path else None)


def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig JSON file."""
    path = Path(path)
    text = read_text_file(path, "rig file")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON (line {e.lineno}: {e.msg})", str(path)) from None
    return rig_from_json(data, path)


def make_rig(positions: dict[str, Any], rotations: dict[str, Any] | None = None, reference: str | None = None,
             model: str = "erp", images: dict[str, str] | None = None) -> Rig:
    """Build a rig in code: ``positions[name] = (x, y, z)``, optional camera-to-rig ``rotations[name]``."""
    rotations = rotations or {}
    images = images or {}
    entries = [{"name": n, "model": model, "position": list(map(float, p)),
                "rotation": np.asarray(rotations.get(n, np.eye(3)), float).tolist(),
                **({"image": images[n]} if n in images else {})} for n, p in positions.items()]
    return rig_from_json({"reference": reference or next(iter(positions)), "cameras": entries})
