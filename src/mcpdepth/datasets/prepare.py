"""Convert a whole dataset to cylindrical pairs once (``mcpdepth prepare``), and read the result back.

Output layout, one folder per (frame, pair) item::

    OUT/<split>/<item>/left.png  right.png      the pair images (uint8 RGB); <split>: see split_folder
    OUT/<split>/<item>/disp.npy                 float32 disparity of the left image (pixels, 0 = unknown)
    OUT/<split>/<item>/disp_cassini.npy         float32 the same in the Cassini domain (for evaluation)
    OUT/<split>/<item>/meta.json                baseline, pair, source item name — written last

Conversion is the loaders' own (cached sampling maps, nearest for disparity), run by several processes;
an item whose ``meta.json`` exists is finished and skipped, and every file is written atomically, so a
killed run resumes where it stopped. :class:`PreparedPairs` (``data.kind=prepared``) reads the result.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import re
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import InputError
from ..io.atomic import write_text_atomic
from ..io.images import write_image, write_npy
from .base import apply_limit, pair_sample, read_array, read_rgb, require_dir

META = "meta.json"
DEFAULT_SPLITS = {"deep360": ("training", "validation", "testing"), "3d60": ("",), "sd360": ("train", "val", "test")}


def item_folder_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)


def split_folder(split: str) -> str:
    """The folder under OUT that holds ``split``'s items: ``all`` for every frame, a split file's stem
    (``splits/test.txt`` -> ``test``, so an absolute split path never leads outside OUT), else the split name."""
    if not split:
        return "all"
    if "/" in split or "\\" in split or split.endswith(".txt"):
        return Path(split.replace("\\", "/")).stem
    return split


def source_dataset(kind: str, root: str | Path, split: str, projection: str = "cylindrical",
                   both_directions: bool = False) -> Dataset:
    """The on-the-fly loader of ``kind`` (deep360 | 3d60 | sd360 | native) for ``split``."""
    from ..training.config import DataConfig
    from ..training.data import make_pair_dataset

    return make_pair_dataset(DataConfig(kind=kind, root=str(root), projection=projection,
                                        both_directions=both_directions), split)


def _to_uint8(image: torch.Tensor) -> np.ndarray:
    return (image.clamp(0, 1) * 255 + 0.5).to(torch.uint8).permute(1, 2, 0).numpy()


def write_item(sample: dict, folder: Path) -> None:
    """Write one converted pair sample (meta.json last: its presence marks the item finished)."""
    write_image(folder / "left.png", _to_uint8(sample["left"]))
    write_image(folder / "right.png", _to_uint8(sample["right"]))
    write_npy(folder / "disp.npy", sample["disp"].numpy())
    write_npy(folder / "disp_cassini.npy", sample["disp_cassini"].numpy())
    meta = {"baseline": float(sample["baseline"]), "pair": sample["pair"], "name": sample["name"]}
    write_text_atomic(folder / META, json.dumps(meta, indent=2) + "\n")


_WORKER: dict = {}


def _init_worker(kind: str, root: str, split: str, projection: str, both_directions: bool = False) -> None:
    torch.set_num_threads(1)  # the processes already use the cores
    _WORKER["ds"] = source_dataset(kind, root, split, projection, both_directions)


def _convert(job: tuple[int, str]) -> str:
    index, folder = job
    write_item(_WORKER["ds"][index], Path(folder))
    return folder


def prepare_split(kind: str, root: str | Path, out: str | Path, split: str, processes: int = 2,
                  projection: str = "cylindrical", progress: bool = True,
                  both_directions: bool = False) -> tuple[int, int]:
    """Convert every item of ``split``; returns ``(converted now, skipped as already done)``."""
    ds = source_dataset(kind, root, split, projection, both_directions)
    base = Path(out) / split_folder(split)
    jobs = [(i, str(base / item_folder_name(name))) for i, name in enumerate(_item_names(ds))]
    todo = [j for j in jobs if not (Path(j[1]) / META).is_file()]
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=f"prepare {kind} {split or 'all'}", disable=not progress, dynamic_ncols=True)
    if processes <= 1 or len(todo) <= 1:
        _init_worker(kind, str(root), split, projection, both_directions)
        for j in todo:
            _convert(j)
            bar.update()
    else:
        ctx = mp.get_context("spawn")  # no fork of a process that may hold threads (torch, OpenCV)
        with ctx.Pool(processes, initializer=_init_worker, initargs=(kind, str(root), split, projection,
                                                                                 both_directions)) as pool:
            for _ in pool.imap_unordered(_convert, todo, chunksize=4):
                bar.update()
    bar.close()
    return len(todo), len(jobs) - len(todo)


def _item_names(ds: Dataset) -> list[str]:
    """Item names without reading the files (each loader keeps ``items``)."""
    names = []
    for frame, pair in ds.items:
        code = pair if isinstance(pair, str) else pair.name
        names.append(f"{frame.name}_{code}")
    return names


class PreparedPairs(Dataset):
    """Pair samples written by :func:`prepare_split` (``data.kind=prepared``), in name order."""

    def __init__(self, root: str | Path, split: str = "", limit: int = 0):
        base = require_dir(Path(root) / split if split else Path(root), "prepared dataset")
        self.folders = apply_limit(sorted(p.parent for p in base.glob(f"*/{META}")), limit)
        if not self.folders:
            raise InputError(f"no prepared item (folder with {META})", str(base))

    def __len__(self) -> int:
        return len(self.folders)

    def __getitem__(self, index: int) -> dict:
        f = self.folders[index]
        meta = json.loads((f / META).read_text())
        s = pair_sample(read_rgb(f / "left.png"), read_rgb(f / "right.png"), read_array(f / "disp.npy"),
                        read_array(f / "disp_cassini.npy"), meta["baseline"], meta["pair"], meta["name"])
        return s
