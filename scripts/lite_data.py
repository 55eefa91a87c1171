"""Build the training/test sets of the shipped mcp-lite model (issue 8) from ``mcpdepth synth`` native folders.

Three products, the first two in the ``data.kind=prepared`` layout (:mod:`mcpdepth.datasets.prepare`):

- ``panoramic``: every native dataset given is converted to pair images (cylindrical or Cassini) and the
  items of all of them are linked into one folder, so one training run sees several rigs;
- ``perspective``: rectified pinhole pairs (:func:`mcpdepth.synth.render_perspective_pair`) of a rig's pairs,
  several view directions about each baseline, for the perspective-only (zero-shot) model. Their
  ``disp_cassini.npy`` is the pinhole disparity itself (they are never evaluated in the Cassini domain).
- ``frames``: the scene folders of several native datasets (rigs of one camera count, each scene with its own
  ``rig.json``) linked into one native dataset, for training a fusion network on several rigs.

Usage::

    python scripts/lite_data.py panoramic OUT --projection cylindrical --split train NATIVE_ROOT ...
    python scripts/lite_data.py perspective OUT --rig square --scenes 80 --seed 11 --size 64 --fov 90
    python scripts/lite_data.py frames OUT --split train NATIVE_ROOT[:SPLIT] ...
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np


def link_items(source: Path, combined: Path, prefix: str, marker: str = "meta.json") -> int:
    """Symlink every folder of ``source`` holding ``marker`` into ``combined`` as ``<prefix>_<folder>``.

    ``meta.json`` marks a finished prepared item, ``rig.json`` a native frame.
    """
    combined.mkdir(parents=True, exist_ok=True)
    n = 0
    for found in sorted(source.glob(f"*/{marker}")):
        dst = combined / f"{prefix}_{found.parent.name}"
        if not dst.exists():
            os.symlink(found.parent.resolve(), dst)
        n += 1
    return n


def panoramic(args: argparse.Namespace) -> None:
    from mcpdepth.datasets.prepare import prepare_split

    out = Path(args.out)
    for root in args.roots:
        root = Path(root)
        stage = out / "parts" / f"{root.name}_{args.projection}"
        prepare_split("native", root, stage, args.split, args.processes, args.projection, progress=False)
        n = link_items(stage / args.split, out / args.split, root.name)
        print(f"{root}: {n} {args.projection} items")


def frames(args: argparse.Namespace) -> None:
    """Symlink ``ROOT/SPLIT/<scene>`` (SPLIT defaults to ``--split``) as ``OUT/<split>/<root name>_<scene>``."""
    for spec in args.roots:
        root, _, split = spec.partition(":")
        n = link_items(Path(root) / (split or args.split), Path(args.out) / args.split, Path(root).name, "rig.json")
        print(f"{root}: {n} frames")


def perspective(args: argparse.Namespace) -> None:
    from mcpdepth.datasets.prepare import write_item
    from mcpdepth.datasets.base import pair_sample
    from mcpdepth.geometry.perspective import Perspective
    from mcpdepth.synth import builtin_rig, make_scene, render_perspective_pair
    from mcpdepth.cli.synth import scene_seed

    rig = builtin_rig(args.rig, baseline=args.baseline)
    proj = Perspective.from_fov(args.size, args.size, args.fov)
    base = Path(args.out) / args.split
    rng = np.random.default_rng(args.seed)
    for i in range(args.scenes):
        scene = make_scene(scene_seed(args.seed, i), "indoor" if i % 2 == 0 else "outdoor", rig)
        for pair in rig.pairs():
            for k in range(args.views):
                # view directions spread around the baseline, jittered so no two scenes share them
                theta = 2 * math.pi * (k + rng.uniform()) / args.views
                folder = base / f"scene{i:05d}_{pair.name}_v{k}"
                if (folder / "meta.json").is_file():
                    continue
                left, right, disp, valid = render_perspective_pair(scene, pair, proj, theta)
                disp = np.where(valid, disp, 0).astype(np.float32)
                write_item(pair_sample(left, right, disp, disp, pair.baseline, pair.name, folder.name), folder)
    print(json.dumps({"perspective_items": len(list(base.glob("*/meta.json"))), "out": str(base)}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("panoramic")
    a.add_argument("out")
    a.add_argument("roots", nargs="+")
    a.add_argument("--projection", choices=("cylindrical", "cassini"), default="cylindrical")
    a.add_argument("--split", default="train")
    a.add_argument("-j", "--processes", type=int, default=2)
    b = sub.add_parser("perspective")
    b.add_argument("out")
    b.add_argument("--rig", default="square")
    b.add_argument("--baseline", type=float)
    b.add_argument("--scenes", type=int, default=80)
    b.add_argument("--views", type=int, default=3)
    b.add_argument("--seed", type=int, default=11)
    b.add_argument("--size", type=int, default=64)
    b.add_argument("--fov", type=float, default=90.0)
    b.add_argument("--split", default="train")
    c = sub.add_parser("frames")
    c.add_argument("out")
    c.add_argument("roots", nargs="+")
    c.add_argument("--split", default="train")
    args = p.parse_args()
    {"panoramic": panoramic, "perspective": perspective, "frames": frames}[args.what](args)


if __name__ == "__main__":
    main()
