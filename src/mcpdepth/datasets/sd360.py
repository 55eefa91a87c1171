"""360SD-Net's MP3D and SF3D: top-bottom ERP stereo with angular disparity on the up image.

Layout (``shared/spec/datasets.md``): ``ROOT/{train,val,test}/{image_up,image_down,disp_up}/`` with
PNG images (512 x 1024) and ``.npy`` disparity of the same stem, in degrees, on the up image;
baseline 0.2 m, the down camera below the up one. Range of the up view (the law of sines in the
triangle up camera, down camera, point, with ``theta`` the ray's angle from the downward baseline):
``r = b sin(theta) / tan(d) + b cos(theta)``, ``theta = π - (row + 0.5) π / H``.

The rig here: camera ``up`` at the origin, ``down`` at +y (our y points down) 0.2 m away, both with the
identity rotation; the pair is up -> down (left = up, where the disparity lives).
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..rig import StereoPair, make_rig
from .base import ErpFrame, ErpRigPairs, read_array, require_dir

BASELINE_M = 0.2
SPLITS = ("train", "val", "test")


@lru_cache(maxsize=1)
def sd360_pair() -> StereoPair:
    """The one pair (up -> down) of the 360SD-Net rig."""
    rig = make_rig({"up": (0.0, 0.0, 0.0), "down": (0.0, BASELINE_M, 0.0)}, reference="up")
    return rig.pair("up", "down")


def degrees_disparity_to_range(disp_deg: np.ndarray, baseline: float = BASELINE_M) -> np.ndarray:
    """Range (m) of the up view from 360SD-Net's angular disparity ``(H, W)`` in degrees; 0 where d <= 0."""
    d = np.radians(np.asarray(disp_deg, np.float64))
    h = d.shape[0]
    theta = (math.pi - (np.arange(h) + 0.5) * math.pi / h)[:, None]
    ok = np.isfinite(d) & (d > 0)
    t = np.tan(np.where(ok, d, 1.0))
    r = baseline * np.sin(theta) / t + baseline * np.cos(theta)
    return np.where(ok & (r > 0), r, 0.0).astype(np.float32)


def read_range(path: str | Path, camera: str = "") -> np.ndarray:
    return degrees_disparity_to_range(read_array(path))


def scan_frames(root: str | Path, split: str = "train") -> list[ErpFrame]:
    """Frames of ``split`` whose up image, down image and up disparity all exist (matched by stem)."""
    base = require_dir(Path(root) / split if split else Path(root), "360SD-Net split")
    up, down, disp = (require_dir(base / d, "360SD-Net") for d in ("image_up", "image_down", "disp_up"))
    downs = {p.stem: p for p in down.glob("*.png")}
    disps = {p.stem: p for p in disp.glob("*.npy")}
    frames = [ErpFrame(name=f"{split}/{p.stem}", images={"up": p, "down": downs[p.stem]}, ranges={"up": disps[p.stem]})
              for p in sorted(up.glob("*.png")) if p.stem in downs and p.stem in disps]
    if not frames:
        raise InputError("no 360SD-Net frame with image_up, image_down and disp_up", str(base))
    return frames


class SD360Pairs(ErpRigPairs):
    """Stage-1 items of MP3D / SF3D (see :class:`~.base.ErpRigPairs`): one pair per frame."""

    def __init__(self, root: str | Path, split: str = "train", projection: str = "cylindrical", limit: int = 0):
        super().__init__(scan_frames(root, split), [sd360_pair()], read_range, projection, limit)
