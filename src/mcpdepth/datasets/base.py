"""What every dataset loader shares: the sample layout, image/array reading, and the pair conversions.

A *pair sample* (what stage 1 trains on) is a dict of

- ``left``, ``right``: ``(3, H, W)`` float32 in [0, 1], the pair images (cylindrical or Cassini; ``H`` is
  the 360° ring, columns increase toward the right camera);
- ``disp``: ``(H, W)`` float32 ground-truth disparity of the left image in pixels (0 = unknown);
- ``disp_cassini``: ``(H, W_cas)`` float32 the same disparity in the Cassini domain of the pair frame
  (the paper evaluates disparity there);
- ``baseline``: float32 scalar tensor (m); ``pair``: the pair's name; ``name``: a unique item name.

Conversions are vectorized through cached sampling maps (:func:`mcpdepth.geometry.remap.build_map`):
images bilinear, disparity and range nearest (never blended across an edge), as the paper does.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import InputError
from ..geometry.base import Projection
from ..geometry.cassini import Cassini
from ..geometry.cylindrical import Cylindrical
from ..geometry.remap import build_map, remap
from ..geometry.stereo import (cassini_disparity_to_range, range_to_cassini_disparity,
                               range_to_cylindrical_disparity)
from ..io.images import read_image, read_npy
from ..pairs import pair_projection, rectify
from ..rig import StereoPair


def image_tensor(image: np.ndarray) -> torch.Tensor:
    """RGB ``(H, W, 3)`` uint8/uint16 (or gray ``(H, W)``) -> ``(3, H, W)`` float32 in [0, 1]."""
    img = np.asarray(image)
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).float() / scale


def read_rgb(path: str | Path) -> np.ndarray:
    return read_image(path, color=True)


def read_array(path: str | Path) -> np.ndarray:
    """A float32 array from ``.npy``/``.npz`` (``arr_0`` or the first key), never unpickled."""
    return np.asarray(read_npy(path), dtype=np.float32)


def cassini_of(height: int, width: int | None = None) -> Cassini:
    return Cassini(height=height, width=width if width is not None else height // 2)


def target_projection(kind: str, height: int, width: int | None = None) -> Projection:
    """The pair image stage 1 sees (``kind`` cylindrical or cassini) for ``height``-row pairs."""
    return pair_projection(height, kind, width=width)


def range_to_disparity(rng: np.ndarray, projection: Projection, baseline: float) -> np.ndarray:
    """Disparity (pixels, 0 where range is 0 or unknown) of a left-view range map on ``projection``."""
    if isinstance(projection, Cylindrical):
        return range_to_cylindrical_disparity(rng, projection, baseline).astype(np.float32)
    return range_to_cassini_disparity(rng, projection, baseline).astype(np.float32)


def cassini_pair_to_projection(left: np.ndarray, right: np.ndarray, disp: np.ndarray, baseline: float,
                               dst: Projection) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A Cassini pair (our pair frame; Deep360's files already are) resampled into ``dst``.

    Images are bilinear. The disparity goes Cassini disparity -> range -> range resampled nearest into
    ``dst`` -> ``dst``'s disparity, so no disparity is ever interpolated. ``(H, W_cas)`` in, ``dst`` out.
    """
    cas = cassini_of(disp.shape[0], disp.shape[1])
    if dst == cas:
        return left, right, np.asarray(disp, np.float32)
    smap = build_map(cas, dst)
    rng = cassini_disparity_to_range(np.asarray(disp, np.float64), cas, baseline)
    rng = remap(rng, smap, mode="nearest")
    return remap(left, smap), remap(right, smap), range_to_disparity(rng, dst, baseline)


def erp_pair_to_projection(left: np.ndarray, right: np.ndarray, range_left: np.ndarray, pair: StereoPair,
                           dst: Projection) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ERP views of a pair's two cameras and the left view's range -> pair images in ``dst`` and disparity."""
    rng = rectify(np.asarray(range_left, np.float64), pair.left, pair, dst, mode="nearest")
    return (rectify(left, pair.left, pair, dst), rectify(right, pair.right, pair, dst),
            range_to_disparity(rng, dst, baseline=pair.baseline))


def erp_range_to_cassini_disparity(range_left: np.ndarray, pair: StereoPair, cas: Cassini) -> np.ndarray:
    """The left view's ERP range as Cassini-domain disparity of ``pair`` (for the paper's evaluation)."""
    rng = rectify(np.asarray(range_left, np.float64), pair.left, pair, cas, mode="nearest")
    return range_to_disparity(rng, cas, pair.baseline)


def valid_range(rng: np.ndarray, max_depth: float | None = None) -> np.ndarray:
    """Range with unknown pixels (non-finite, <= 0, beyond ``max_depth``) set to 0, float32."""
    r = np.asarray(rng, np.float32)
    ok = np.isfinite(r) & (r > 0)
    if max_depth is not None:
        ok &= r <= max_depth
    return np.where(ok, r, 0.0).astype(np.float32)


def pair_sample(left: np.ndarray, right: np.ndarray, disp: np.ndarray, disp_cassini: np.ndarray, baseline: float,
                pair: str, name: str) -> dict:
    """The pair-sample dict of numpy arrays (see the module notes)."""
    return {"left": image_tensor(left), "right": image_tensor(right),
            "disp": torch.from_numpy(np.ascontiguousarray(disp, dtype=np.float32)),
            "disp_cassini": torch.from_numpy(np.ascontiguousarray(disp_cassini, dtype=np.float32)),
            "baseline": torch.tensor(float(baseline), dtype=torch.float32), "pair": pair, "name": name}


def require_dir(path: str | Path, what: str) -> Path:
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{what} folder not found", str(path))
    return path


def apply_limit(items: list, limit: int) -> list:
    return items[:limit] if limit and limit > 0 else items


@dataclass(frozen=True)
class MirroredPair:
    """The second direction of ``pair`` as the reference trains it (MCPDepth's 3D60 loader): the right view
    becomes the left, and both pair images and the disparity (of the right view) are mirrored left-right.

    Mirroring the columns (``phi -> -phi``, rows unchanged) turns the pair (L, R) into a pair whose left camera
    is R and whose right camera, L, again lies toward increasing columns, so every sample keeps
    ``left(u) = right(u - d)`` with ``d >= 0``.
    """

    pair: StereoPair

    @property
    def name(self) -> str:
        return f"{self.pair.name}-mirrored"


@dataclass(frozen=True)
class ErpFrame:
    """One frame of a rig of ERP cameras: ``images[camera]`` and ``ranges[camera]`` (the files holding range)."""

    name: str
    images: dict[str, Path]
    ranges: dict[str, Path]


class ErpRigPairs(Dataset):
    """Stage-1 items of an ERP rig dataset: every (frame, pair), rectified into ``projection`` pair images.

    Args:
        frames: the frames; every pair's left camera needs a range file in the frame.
        pairs: the rig's pairs (from :mod:`.frames` or a rig file).
        read_range: ``(path, camera name) -> (H, W)`` float range in meters, 0 = unknown.
        projection: "cylindrical" or "cassini"; pair images have as many rows as the ERP has columns.
        limit: keep the first ``limit`` items (0 = all).
        both_directions: after every (frame, pair) item, also its :class:`MirroredPair` where the frame has the
            right camera's range (the reference's 3D60 training); items are then (frame, pair or mirrored pair).
    """

    def __init__(self, frames: list[ErpFrame], pairs: list[StereoPair],
                 read_range: Callable[[Path, str], np.ndarray], projection: str = "cylindrical", limit: int = 0,
                 both_directions: bool = False):
        self.frames, self.pairs, self.read_range, self.projection = frames, pairs, read_range, projection
        items: list = []
        for f in frames:
            for p in pairs:
                if not {p.left.name, p.right.name} <= set(f.images):
                    continue
                if p.left.name in f.ranges:
                    items.append((f, p))
                if both_directions and p.right.name in f.ranges:
                    items.append((f, MirroredPair(p)))
        self.items = apply_limit(items, limit)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        frame, item = self.items[index]
        mirrored = isinstance(item, MirroredPair)
        pair = item.pair if mirrored else item
        view = pair.right if mirrored else pair.left  # whose range gives the disparity
        left, right = read_rgb(frame.images[pair.left.name]), read_rgb(frame.images[pair.right.name])
        rng = self.read_range(frame.ranges[view.name], view.name)
        if left.shape != right.shape or rng.shape != left.shape[:2]:
            raise InputError(f"pair {pair.name}: images {left.shape[:2]} / {right.shape[:2]} and range {rng.shape} "
                             "differ in size", str(frame.ranges[view.name]))
        width = left.shape[1]
        dst, cas = target_projection(self.projection, width), cassini_of(width)
        if not mirrored:
            li, ri, d = erp_pair_to_projection(left, right, rng, pair, dst)
            d_cas = erp_range_to_cassini_disparity(rng, pair, cas)
            return pair_sample(li, ri, d, d_cas, pair.baseline, pair.name, f"{frame.name}_{pair.name}")
        li, ri = rectify(left, pair.left, pair, dst), rectify(right, pair.right, pair, dst)
        r64 = np.asarray(rng, np.float64)
        d = range_to_disparity(rectify(r64, view, pair, dst, mode="nearest")[:, ::-1], dst, pair.baseline)
        d_cas = range_to_disparity(rectify(r64, view, pair, cas, mode="nearest")[:, ::-1], cas, pair.baseline)
        return pair_sample(ri[:, ::-1], li[:, ::-1], d, d_cas, pair.baseline, item.name, f"{frame.name}_{item.name}")
