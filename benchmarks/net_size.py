"""At which pair height should a trained stereo network match? The shipped net over held-out scenes.

    python benchmarks/net_size.py [--height 512] [--match 128,256,512,1024] [--scenes 2] [--weights W] [--fixed-range]

Renders rotated triangle (0.26 m) and square (1 m) rigs indoors and outdoors at ``--height`` (ERP rows;
pairs of twice that), runs ``predict`` with ``--matcher net`` matching at each ``--match`` height (the
disparity scaled to the pairs, :class:`~mcpdepth.matching.network.NetworkMatcher`), and prints AbsRel,
δ1, coverage and seconds per case, averaged over ``--scenes`` seeds from 90101. Away from its trained height
the net searches its range grown with the size (the default); ``--fixed-range`` keeps its config's range.
Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--height", type=int, default=512)
    p.add_argument("--match", default="128,256,512,1024", help="pair heights the network matches at")
    p.add_argument("--scenes", type=int, default=2)
    p.add_argument("--weights", default=None, help="stereo weights (default: the shipped ones)")
    p.add_argument("--fixed-range", action="store_true", help="keep the config's disparity range at every size")
    args = p.parse_args()
    from mcpdepth.cli.demo import evaluate_scene
    from mcpdepth.matching.factory import create_matcher
    from mcpdepth.synth import builtin_rig

    rows = []
    print(f"{'case':24s} {'match':>6s} {'AbsRel':>7s} {'d1 %':>6s} {'cover %':>8s} {'s':>6s}")
    for kind in ("indoor", "outdoor"):
        for rig_name in ("triangle", "square"):
            for match in [int(m) for m in args.match.split(",")]:
                matcher = create_matcher("net", args.weights, match_height=match, scale_range=not args.fixed_range)
                got = []
                for seed in range(90101, 90101 + args.scenes):
                    rig = builtin_rig(rig_name, rotate=True, seed=seed)
                    t = time.perf_counter()
                    r = evaluate_scene(kind, rig, seed, args.height, matcher, pair_metrics=False)
                    got.append((r.depth["absrel"], r.depth["delta1"], 100 * r.depth["coverage"],
                                time.perf_counter() - t))
                a = np.mean(got, axis=0)
                rows.append({"kind": kind, "rig": rig_name, "match_height": match, "absrel": round(a[0], 4),
                             "delta1": round(a[1], 1), "coverage": round(a[2], 1), "seconds": round(a[3], 1)})
                print(f"{kind + ' ' + rig_name:24s} {match:6d} {a[0]:7.4f} {a[1]:6.1f} {a[2]:8.1f} {a[3]:6.1f}",
                      flush=True)
    print(json.dumps({"height": args.height, "scenes": args.scenes, "fixed_range": args.fixed_range, "rows": rows}))


if __name__ == "__main__":
    main()
