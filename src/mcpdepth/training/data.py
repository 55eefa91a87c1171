"""From a config's ``data`` section to a dataset of pair samples (:mod:`mcpdepth.datasets.base`)."""

from __future__ import annotations

from torch.utils.data import Dataset

from ..errors import InputError
from .config import DataConfig

#: data.kind values and what they read
KINDS = {"deep360": "Deep360 (Cassini pairs)", "3d60": "3D60 (ERP views)", "sd360": "360SD-Net MP3D/SF3D",
         "native": "mcpdepth's own synthetic layout", "prepared": "pairs written by mcpdepth prepare"}


def make_pair_dataset(data: DataConfig, split: str) -> Dataset:
    """The stage-1 dataset of ``data.kind`` for ``split`` (a split folder name, or a split file for 3D60)."""
    if not data.root:
        raise InputError("data.root is not set (the dataset folder)")
    if data.both_directions and data.kind not in ("3d60", "native"):
        raise InputError(f"data.both_directions needs the right view's range (3d60, native), not {data.kind!r}")
    if data.kind == "deep360":
        from ..datasets.deep360 import Deep360Pairs

        return Deep360Pairs(data.root, split, data.projection, soiled=data.soiled, limit=data.limit)
    if data.kind == "3d60":
        from ..datasets.threed60 import ThreeD60Pairs

        return ThreeD60Pairs(data.root, split or None, data.projection, limit=data.limit,
                             both_directions=data.both_directions)
    if data.kind == "sd360":
        from ..datasets.sd360 import SD360Pairs

        return SD360Pairs(data.root, split, data.projection, limit=data.limit)
    if data.kind == "native":
        from ..datasets.native import NativePairs

        return NativePairs(data.root, split, data.projection, limit=data.limit, both_directions=data.both_directions)
    if data.kind == "prepared":
        from ..datasets.prepare import PreparedPairs

        return PreparedPairs(data.root, split, limit=data.limit)
    raise InputError(f"unknown data.kind {data.kind!r} (known: {', '.join(KINDS)})")
