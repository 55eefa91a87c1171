"""The project's own layout: one folder per frame with a rig file, ERP images and per-camera range.

Layout (written by :func:`mcpdepth.synth.writers.write_native`; the loader reads only what it needs)::

    ROOT[/<split>]/<scene>/rig.json             the rig (``shared/spec/conventions.md``), image paths relative
    ROOT[/<split>]/<scene>/<camera>.png         ERP color
    ROOT[/<split>]/<scene>/<camera>_range.npy   float32 range in meters of that ERP, sky = max range, 0 = no ray

Every pair of the rig (:meth:`mcpdepth.rig.Rig.pairs`, file order) whose left camera has a range map is
an item. Stage 1 takes the pairs from the first frame's rig, so its frames must share one rig geometry;
the fusion cache (:mod:`mcpdepth.training.fusion`) reads every frame's own rig (:func:`scan_rig_frames`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..rig import Rig, StereoPair, load_rig
from .base import ErpFrame, ErpRigPairs, read_array, require_dir, valid_range


def native_pairs(rig: Rig) -> list[StereoPair]:
    """The rig's pairs in file order (``Rig.pairs``), the pairs stage 1 and fusion see."""
    return rig.pairs()


def scan_rig_frames(root: str | Path, split: str = "") -> list[tuple[ErpFrame, Rig]]:
    """Frames under ``root/split`` (or ``root``) that have a rig file, each with its own rig."""
    base = require_dir(Path(root) / split if split and (Path(root) / split).is_dir() else Path(root), "native dataset")
    rig_files = sorted(base.glob("*/rig.json")) or sorted(base.glob("rig.json"))
    if not rig_files:
        raise InputError("no <frame>/rig.json in the native dataset", str(base))
    out = []
    for rf in rig_files:
        rig = load_rig(rf)
        images = {c.name: rig.image_path(c) for c in rig.cameras if c.image is not None}
        ranges = {c.name: rf.parent / f"{c.name}_range.npy" for c in rig.cameras}
        out.append((ErpFrame(name=rf.parent.name, images=images,
                             ranges={k: v for k, v in ranges.items() if v.is_file()}), rig))
    return out


def scan_frames(root: str | Path, split: str = "") -> tuple[list[ErpFrame], Rig]:
    """Frames under ``root/split`` (or ``root``) that have a rig file, and the first frame's rig."""
    items = scan_rig_frames(root, split)
    return [f for f, _ in items], items[0][1]


def read_range(path: str | Path, camera: str = "") -> np.ndarray:
    return valid_range(read_array(path))


class NativePairs(ErpRigPairs):
    """Stage-1 items of the native layout (see :class:`~.base.ErpRigPairs`); ``self.rig`` is the first frame's rig."""

    def __init__(self, root: str | Path, split: str = "", projection: str = "cylindrical", limit: int = 0,
                 both_directions: bool = False):
        frames, self.rig = scan_frames(root, split)
        super().__init__(frames, native_pairs(self.rig), read_range, projection, limit, both_directions)
