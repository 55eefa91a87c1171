"""Deep360 (MODE): 4 cameras on a 1 m square, 6 rectified Cassini pairs per frame (``shared/spec/datasets.md``).

Layout: ``ROOT/ep<k>_500frames/<split>/{rgb,disp,depth}/`` with ``<frame>_<pair>_rgb1.png`` /
``_rgb2.png`` (left/right), ``<frame>_<pair>_disp.npz`` and ``<frame>_depth.npz`` (``arr_0``);
pairs ``12 13 14 23 24 34`` with baselines ``1 1 √2 √2 1 1`` m (:mod:`.frames`). ``rgb_soiled/`` holds the soiled variant.
NaN, inf and non-positive disparities are unknown (0 in the samples). ``docs/datasets.md`` has the exact tree.

Frames (derived in :mod:`.frames`): a Deep360 Cassini pixel (row, col) *is* our Cassini pixel (row, col)
of the same pair, and its disparity is our Cassini disparity: no flip or shift is needed. The cylindrical copy keeps
the 1024 x 512 size (FoV 2·atan(π/2)); disparity goes Cassini -> range -> nearest -> cylindrical.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from ..errors import InputError
from .frames import DEEP360_BASELINES, DEEP360_PAIRS
from .base import (apply_limit, cassini_pair_to_projection, pair_sample, read_array, read_rgb,
                   require_dir, target_projection)

PAIRS: tuple[str, ...] = tuple(DEEP360_PAIRS)
SPLITS = ("training", "validation", "testing")

_RGB = re.compile(r"^(?P<frame>.+)_(?P<pair>\d\d)_rgb(?P<side>[12])\.png$")
_DISP = re.compile(r"^(?P<frame>.+)_(?P<pair>\d\d)_disp\.npz$")
_DEPTH = re.compile(r"^(?P<frame>.+)_depth\.npz$")


@dataclass(frozen=True)
class Deep360Frame:
    """One frame's files: per pair (left png, right png, disparity npz), and the depth npz (or None)."""

    name: str
    pairs: dict[str, tuple[Path, Path, Path]]
    depth: Path | None


def split_dirs(root: str | Path, split: str) -> list[Path]:
    """``ROOT/ep*/<split>`` folders in episode order (``ROOT`` may also be one episode or one split folder)."""
    root = require_dir(root, "Deep360")
    if split not in SPLITS:
        raise InputError(f"unknown Deep360 split {split!r} (known: {', '.join(SPLITS)})", str(root))
    if (root / "rgb").is_dir():
        return [root]
    if (root / split / "rgb").is_dir():
        return [root / split]
    dirs = sorted(p / split for p in root.iterdir() if p.is_dir() and (p / split / "rgb").is_dir())
    if not dirs:
        raise InputError(f"no Deep360 episode with a {split}/rgb folder", str(root))
    return dirs


def check_cassini_tree(disparity_file: Path) -> None:
    """Refuse MCPDepth's pre-converted ``Deep360_Cy`` tree: the same file names, but its disparity npz holds
    key ``data`` (cylindrical pixels), where Deep360's own holds ``arr_0`` (Cassini). Read as Cassini it
    would be converted a second time, silently wrong."""
    import zipfile

    try:
        with zipfile.ZipFile(disparity_file) as z:
            keys = {Path(n).stem for n in z.namelist()}
    except (OSError, zipfile.BadZipFile):
        return  # read_array reports an unreadable file with its own message
    if "data" in keys and "arr_0" not in keys:
        raise InputError("this looks like MCPDepth's pre-converted cylindrical tree (Deep360_Cy: npz key 'data'); "
                         "point --root at the original Deep360 (Cassini) files", str(disparity_file))


def scan_frames(root: str | Path, split: str = "training", soiled: bool = False) -> list[Deep360Frame]:
    """Every complete frame of ``split`` (all 6 pairs with both images and a disparity), sorted by name."""
    frames: list[Deep360Frame] = []
    for d in split_dirs(root, split):
        rgb_dir = d / ("rgb_soiled" if soiled else "rgb")
        require_dir(rgb_dir, "Deep360 rgb")
        images: dict[tuple[str, str], dict[str, Path]] = {}
        for p in rgb_dir.iterdir():
            m = _RGB.match(p.name)
            if m:
                images.setdefault((m["frame"], m["pair"]), {})[m["side"]] = p
        disps = {(m["frame"], m["pair"]): p for p in (d / "disp").glob("*_disp.npz") if (m := _DISP.match(p.name))}
        depths = {m["frame"]: p for p in (d / "depth").glob("*_depth.npz") if (m := _DEPTH.match(p.name))}
        names = sorted({f for f, _ in images})
        for f in names:
            pairs = {}
            for code in PAIRS:
                im = images.get((f, code), {})
                if "1" in im and "2" in im and (f, code) in disps:
                    pairs[code] = (im["1"], im["2"], disps[(f, code)])
            if len(pairs) == len(PAIRS):
                frames.append(Deep360Frame(name=f"{d.parent.name}/{d.name}/{f}", pairs=pairs, depth=depths.get(f)))
    return frames


class Deep360Pairs(Dataset):
    """Stage-1 items: every (frame, pair) of a split, converted to ``projection`` (see :mod:`.base` for the dict).

    Args:
        root: the dataset root (``ep*_500frames`` inside), one episode, or one split folder.
        split: training | validation | testing.
        projection: "cylindrical" (the paper) or "cassini" (the files as they are).
        pairs: which of the 6 pairs to use.
        soiled: read ``rgb_soiled`` instead of ``rgb``.
        limit: keep the first ``limit`` items (0 = all).
    """

    def __init__(self, root: str | Path, split: str = "training", projection: str = "cylindrical",
                 pairs: tuple[str, ...] = PAIRS, soiled: bool = False, limit: int = 0):
        self.projection = projection
        self.frames = scan_frames(root, split, soiled)
        if not self.frames:
            raise InputError(f"no complete Deep360 frame in split {split!r}", str(root))
        check_cassini_tree(self.frames[0].pairs[pairs[0]][2])
        self.items = apply_limit([(f, p) for f in self.frames for p in pairs], limit)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        frame, code = self.items[index]
        left_p, right_p, disp_p = frame.pairs[code]
        left, right, disp = read_rgb(left_p), read_rgb(right_p), read_array(disp_p)
        disp = known_disparity(disp)
        if disp.ndim != 2 or left.shape[:2] != disp.shape or right.shape != left.shape:
            raise InputError(f"pair {code}: images {left.shape[:2]} / {right.shape[:2]} and disparity "
                             f"{disp.shape} differ in size", str(disp_p))
        dst = target_projection(self.projection, disp.shape[0], disp.shape[1])
        li, ri, d = cassini_pair_to_projection(left, right, disp, DEEP360_BASELINES[code], dst)
        return pair_sample(li, ri, d, disp, DEEP360_BASELINES[code], code, f"{frame.name}_{code}")


def known_disparity(disp: np.ndarray) -> np.ndarray:
    """Deep360's disparity with its unknown pixels (NaN, inf, <= 0; the reference masks them the same way)
    set to 0, the samples' "unknown"."""
    return np.where(np.isfinite(disp) & (disp > 0), disp, 0.0).astype(np.float32)


def read_frame(frame: Deep360Frame) -> dict:
    """All of a frame as numpy: ``images[code] = (left, right)``, ``disp[code]`` (Cassini), ``depth`` or None."""
    images = {c: (read_rgb(l), read_rgb(r)) for c, (l, r, _) in frame.pairs.items()}
    disp = {c: known_disparity(read_array(d)) for c, (_, _, d) in frame.pairs.items()}
    depth = read_array(frame.depth) if frame.depth is not None else None
    return {"images": images, "disp": disp, "depth": depth}

