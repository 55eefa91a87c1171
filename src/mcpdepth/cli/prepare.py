"""``mcpdepth prepare deep360|3d60|sd360 ROOT OUT``: convert a dataset to cylindrical pairs once.

Several processes, a progress bar, atomic writes; finished items are skipped, so a killed run resumes.
Train on the result with ``data.kind=prepared data.root=OUT``.
"""

from __future__ import annotations

import argparse

KINDS = ("deep360", "3d60", "sd360", "native")


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("prepare", help="convert a dataset to cylindrical pairs on disk", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=KINDS, help="dataset layout")
    p.add_argument("root", help="dataset root folder")
    p.add_argument("out", help="output folder")
    p.add_argument("--split", action="append", dest="splits",
                   help="split to convert (repeatable; default: every split of the dataset; a split file for 3d60)")
    p.add_argument("--projection", choices=("cylindrical", "cassini"), default="cylindrical")
    p.add_argument("--both-directions", action="store_true",
                   help="3d60/native: also each pair the other way round, mirrored (the reference's 3D60 training)")
    p.add_argument("-j", "--processes", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..datasets.prepare import DEFAULT_SPLITS, prepare_split, split_folder
    from ..io.atomic import check_writable_dir

    check_writable_dir(args.out)
    for split in args.splits or DEFAULT_SPLITS.get(args.kind, ("",)):
        done, skipped = prepare_split(args.kind, args.root, args.out, split, max(1, args.processes),
                                      args.projection, progress=not args.no_progress,
                                      both_directions=args.both_directions)
        print(f"{args.kind} {split or 'all'} -> {Path(args.out) / split_folder(split)}: converted {done}, "
              f"already done {skipped}")
    return 0
