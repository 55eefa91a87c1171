"""3D60 (Matterport3D, Stanford2D3D, SunCG renders): three ERP views -> the pairs lr, ud, ur.

Layout (``shared/spec/datasets.md``, ``docs/datasets.md``): per view ``<idx>_<scene>_color_0_<tag>_0.0.png``
and ``<idx>_<scene>_depth_0_<tag>_0.0.exr`` with tags Left_Down (center), Right, Up. 3D60 ships as three
volumes, one per view (``ROOT/Center_Left_Down/``, ``ROOT/Right/``, ``ROOT/Up/``, each with
``Matterport3D/``, ``Stanford2D3D/area<N>/``, ``SunCG/``); all three views in one tree are read too. Split
files list 9 paths per line (colour of center, right, up; depth of the three; normal of the three; each path is
classified by its name), relative to the root or to the view's volume, written ``./Matterport3D/...`` (MODE) or
``.\\Matterport3D\\...`` (VCL3D's ``splits/3dv19``). A frame's name is its folder below the volume and its id.
Depth is range in meters, invalid = inf, max 20 m. Rig, pairs and baselines (Up-Right 0.26·√2) come from
:mod:`.frames`; the pair images are MCPDepth's own, pixel for pixel (``docs/datasets.md``).

Depth EXR is read by the OpenEXR package (any compression, half or full float, :mod:`mcpdepth.io.exr`);
:func:`read_depth` also reads the same depth as ``.npy``/``.npz`` next to the EXR name.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.exr import read_exr
from .base import ErpFrame, ErpRigPairs, read_array, require_dir, valid_range
from .frames import THREED60_FILE_TAGS, THREED60_MAX_DEPTH_M, threed60_pairs

_TAG_TO_VIEW = {tag: view for view, tag in THREED60_FILE_TAGS.items()}
#: the folder each view's volume unpacks to
VOLUMES: dict[str, str] = {"center": "Center_Left_Down", "right": "Right", "up": "Up"}
_FILE = re.compile(r"^(?P<stem>.+)_(?P<kind>color|depth|normal)_(?P<k>\d+)_(?P<tag>Left_Down|Right|Up)_(?P<rest>.*)$")


def _classify(path: Path, root: Path | None = None) -> tuple[str, str, str] | None:
    """(frame key, kind, view) of a 3D60 file name, or None. The key leaves out a view's volume folder
    (``Center_Left_Down/``, ``Right/``, ``Up/`` under ``root``), so the three views of a frame share it."""
    m = _FILE.match(path.name)
    if not m:
        return None
    parent = path.parent
    if root is not None:
        try:
            parts = parent.relative_to(root).parts
        except ValueError:
            parts = ()
        if parts and parts[0] in VOLUMES.values():
            parent = root.joinpath(*parts[1:])
    return f"{parent.as_posix()}/{m['stem']}", m["kind"], _TAG_TO_VIEW[m["tag"]]


def _split_path(root: Path, token: str) -> Path:
    """A split file's path token under ``root``: Windows or POSIX separators, ``./`` or not; the file as
    listed, else in its view's volume (the layout 3D60 ships in), else the volume path (for the error)."""
    rel = token.replace("\\", "/")
    while rel.startswith("./"):
        rel = rel[2:]
    direct = root / rel
    m = _FILE.match(Path(rel).name)
    if direct.is_file() or not m:
        return direct
    return root / VOLUMES[_TAG_TO_VIEW[m["tag"]]] / rel


def _frame_name(key: str, root: Path | None) -> str:
    """A frame's name: its folder below the volume and its id (``Stanford2D3D/area1/0_area_11``), unique in the
    dataset (ids repeat across subsets' folders); the id alone where the frame lies outside ``root``."""
    if root is not None:
        try:
            return Path(key).relative_to(root).as_posix()
        except ValueError:
            pass
    return Path(key).name


def _frames_from_paths(paths: list[Path], where: str, root: Path | None = None) -> list[ErpFrame]:
    frames: dict[str, dict[str, dict[str, Path]]] = {}
    for p in paths:
        c = _classify(p, root)
        if c is not None and c[1] in ("color", "depth"):
            frames.setdefault(c[0], {"color": {}, "depth": {}})[c[1]][c[2]] = p
    out = [ErpFrame(name=_frame_name(k, root), images=v["color"], ranges=v["depth"]) for k, v in sorted(frames.items())
           if len(v["color"]) == len(THREED60_FILE_TAGS)]
    if not out:
        raise InputError("no complete 3D60 frame (color of Left_Down, Right and Up)", where)
    return out


def scan_frames(root: str | Path, split_file: str | Path | None = None) -> list[ErpFrame]:
    """Frames listed in ``split_file`` (paths relative to ``root``), or every frame found under ``root``."""
    root = require_dir(root, "3D60")
    if split_file is None:
        return _frames_from_paths(sorted(p for p in root.rglob("*") if p.is_file() and _classify(p)), str(root), root)
    split = Path(split_file)
    split = split if split.is_absolute() or split.is_file() else root / split
    if not split.is_file():
        raise InputError("3D60 split file not found", str(split))
    paths = [_split_path(root, tok) for line in split.read_text().splitlines() for tok in line.split()]
    return _frames_from_paths(paths, str(split), root)


def read_depth(path: str | Path, camera: str = "") -> np.ndarray:
    """A 3D60 depth map as range in meters, 0 where invalid (inf) or beyond 20 m."""
    path = Path(path)
    for alt in (path.with_suffix(".npy"), path.with_suffix(".npz")):
        if path.suffix == ".exr" and not path.is_file() and alt.is_file():
            path = alt
    data = read_exr(path) if path.suffix == ".exr" else read_array(path)
    data = data[..., 0] if data.ndim == 3 else data  # a multi-channel EXR: its first channel
    return valid_range(data, THREED60_MAX_DEPTH_M)


class ThreeD60Pairs(ErpRigPairs):
    """Stage-1 items of 3D60: (frame, pair) for pairs lr, ud, ur (see :class:`~.base.ErpRigPairs`).

    ``split`` is a split file (absolute or relative to ``root``) or None for every frame under ``root``.
    ``both_directions``: each pair also the other way round, mirrored, as the reference trains
    (:class:`~.base.MirroredPair`; the reference's ``lr_r``, ``ud_d``, ``ur_r`` items).
    """

    def __init__(self, root: str | Path, split: str | Path | None = None, projection: str = "cylindrical",
                 limit: int = 0, both_directions: bool = False):
        super().__init__(scan_frames(root, split), threed60_pairs(), read_depth, projection, limit, both_directions)
