"""Capture mode: what real cameras do to a synthetic rig's images and calibration (``shared/spec/capture-mode.md``).

Each effect is switched on alone and seeded. :func:`plain_scene` makes the walls and ceiling (indoors),
the buildings (outdoors) and a third of the objects plain: texture contrast x 0.04 and grain 0.004, the
shading kept. The images are rendered with the exact rig and the ground truth keeps it;
:func:`calibration_error` gives the rig *file* a user would have, whose non-reference cameras are
rotated by 0.1–0.2° about a random axis and moved 2–4 mm in a random direction. :func:`photometric`
applies a camera's exposure gain, white balance, gamma, sensor noise and JPEG.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..rig import Camera, Rig

__all__ = ["CaptureEffects", "EFFECTS", "calibration_error", "photometric", "camera_rng", "plain_scene",
           "parse_effects"]

#: the effects' names, as ``--capture`` takes them (``photometric``: the five image effects; ``all``)
EFFECTS = ("plain", "exposure", "white_balance", "gamma", "noise", "jpeg", "calibration")
PHOTOMETRIC = ("exposure", "white_balance", "gamma", "noise", "jpeg")


@dataclass(frozen=True)
class CaptureEffects:
    """Which effects to apply, with the spec's ranges (per camera, drawn uniformly)."""

    plain: bool = True
    plain_contrast: float = 0.04
    plain_grain: float = 0.004
    plain_objects: float = 1 / 3
    exposure: tuple[float, float] | None = (0.75, 1.25)
    white_balance: tuple[float, float] | None = (0.93, 1.07)
    gamma: tuple[float, float] | None = (0.9, 1.1)
    noise_sigma: float = 2.5
    jpeg_quality: int | None = 80
    rotation_deg: tuple[float, float] | None = (0.1, 0.2)
    position_mm: tuple[float, float] | None = (2.0, 4.0)

    @classmethod
    def only(cls, *names: str) -> "CaptureEffects":
        """The effects named (any of :data:`EFFECTS`)."""
        unknown = set(names) - set(EFFECTS)
        if unknown:
            raise ValueError(f"unknown capture effects {sorted(unknown)} (known: {', '.join(EFFECTS)})")
        default = cls()
        return cls(plain="plain" in names, exposure=default.exposure if "exposure" in names else None,
                   white_balance=default.white_balance if "white_balance" in names else None,
                   gamma=default.gamma if "gamma" in names else None,
                   noise_sigma=default.noise_sigma if "noise" in names else 0.0,
                   jpeg_quality=default.jpeg_quality if "jpeg" in names else None,
                   rotation_deg=default.rotation_deg if "calibration" in names else None,
                   position_mm=default.position_mm if "calibration" in names else None)


    def names(self) -> list[str]:
        """The effects that are on, in :data:`EFFECTS` order (the inverse of :meth:`only`)."""
        on = {"plain": self.plain, "exposure": self.exposure is not None,
              "white_balance": self.white_balance is not None, "gamma": self.gamma is not None,
              "noise": self.noise_sigma > 0, "jpeg": self.jpeg_quality is not None,
              "calibration": self.rotation_deg is not None or self.position_mm is not None}
        return [e for e in EFFECTS if on[e]]


def camera_rng(seed: int, camera_index: int, effect: str, frame: int = 0) -> np.random.Generator:
    """The generator of one effect of one camera (of one frame of a recording, for the noise): independent
    of which other effects are on."""
    key = [int(seed) & 0xFFFFFFFF, camera_index, sum(map(ord, effect))] + ([int(frame)] if frame else [])
    return np.random.default_rng(np.random.SeedSequence(key))


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def calibration_error(rig: Rig, seed: int, effects: CaptureEffects = CaptureEffects()) -> Rig:
    """The rig as a slightly wrong calibration would give it: every camera but the reference rotated (rig
    frame, ``R' = exp(a n) R``) and moved, by the effect's ranges. The reference is exact."""
    if effects.rotation_deg is None and effects.position_mm is None:
        return rig
    cameras = []
    for i, c in enumerate(rig.cameras):
        if c.name == rig.reference:
            cameras.append(c)
            continue
        rng = camera_rng(seed, i, "calibration")
        r, p = np.asarray(c.rotation, float), np.asarray(c.position, float)
        if effects.rotation_deg is not None:
            angle = math.radians(rng.uniform(*effects.rotation_deg))
            r = cv2.Rodrigues((_random_unit(rng) * angle).reshape(3, 1))[0] @ r
        if effects.position_mm is not None:
            p = p + _random_unit(rng) * rng.uniform(*effects.position_mm) * 1e-3
        cameras.append(Camera(c.name, c.model, p, r, c.image, dict(c.params)))
    return Rig(cameras=tuple(cameras), reference=rig.reference, path=rig.path)


def photometric(image: np.ndarray, seed: int, camera_index: int, effects: CaptureEffects = CaptureEffects(),
                frame: int = 0) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB as camera ``camera_index`` records it: gain, white balance and gamma on the
    linear-ish image, then Gaussian sensor noise (gray levels), then JPEG compression and decoding.

    ``frame`` numbers the frames of a recording: a camera keeps its gain, white balance and gamma from frame
    to frame, its noise is new in each (frame 0 is the single-frame capture)."""
    x = image.astype(np.float64) / 255.0
    if effects.exposure is not None:
        x = x * camera_rng(seed, camera_index, "exposure").uniform(*effects.exposure)
    if effects.white_balance is not None:
        x = x * camera_rng(seed, camera_index, "white_balance").uniform(*effects.white_balance, size=3)
    x = np.clip(x, 0.0, 1.0)
    if effects.gamma is not None:
        x = x ** camera_rng(seed, camera_index, "gamma").uniform(*effects.gamma)
    x = x * 255.0
    if effects.noise_sigma > 0:
        x = x + camera_rng(seed, camera_index, "noise", frame).normal(0.0, effects.noise_sigma, size=x.shape)
    out = np.clip(np.rint(x), 0, 255).astype(np.uint8)
    if effects.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(out[..., ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, int(effects.jpeg_quality)])
        out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    return out


def parse_effects(text: str) -> CaptureEffects | None:
    """``"plain,noise"`` / ``"photometric"`` / ``"all"`` -> :class:`CaptureEffects`; ``""`` -> None (clean)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    expanded = [e for n in names for e in {"photometric": PHOTOMETRIC, "all": EFFECTS}.get(n, (n,))]
    return CaptureEffects.only(*expanded) if expanded else None


def plain_scene(scene, seed: int, effects: CaptureEffects = CaptureEffects()):
    """``scene`` with plain walls and ceiling (indoor), plain buildings (outdoor) and a share of plain objects.

    Geometry, lights and every other material are unchanged; a plain material keeps its palette's mean
    colour and the shading, with ``plain_contrast`` of its pattern and ``plain_grain`` of detail.
    """
    import dataclasses

    from .primitives import Box

    def ids_of(prim) -> list[int]:
        return [int(m) for m in np.atleast_1d(getattr(prim, "materials", getattr(prim, "material", [])))]

    if not effects.plain:
        return scene
    mats = list(scene.materials)
    chosen: set[int] = set()
    structure: set[int] = set()
    first = scene.primitives[0]
    if scene.kind == "indoor" and isinstance(first, Box):
        ids = ids_of(first)
        structure.update(ids[:3] + ids[4:])  # faces -x, +x, ceiling, (floor kept), -z, +z
    else:
        for prim in scene.primitives:
            ids = ids_of(prim)
            if any(mats[i].pattern == "facade" for i in ids):
                structure.update(ids)  # facades and roofs
    chosen |= structure
    objects = sorted({m for prim in scene.primitives[1:] for m in ids_of(prim)} - structure)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x91A17]))
    if objects:
        chosen |= set(rng.choice(objects, size=int(round(effects.plain_objects * len(objects))), replace=False).tolist())
    for i in chosen:
        mats[i] = dataclasses.replace(mats[i], pattern="noise", contrast=effects.plain_contrast,
                                      grain=effects.plain_grain)
    return dataclasses.replace(scene, materials=tuple(mats))
