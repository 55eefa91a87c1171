"""Does a trained stereo network carry across sizes? Disparity error at 1x, 2x, 4x (8x) its training pair height.

    python benchmarks/stereo_scale.py --weights A.safetensors [B.safetensors ...] [--rows 128,256,512,1024]
                                      [--scenes 6] [--scenes-large 2] [--capture]

Renders the two held-out rigs of ``docs/results.md`` (the rotated 0.7 m square, seed 103, and the rotated
0.26 m triangle, seed 104; mixed indoor/outdoor scenes) at every ERP height ``rows / 2``, so the same
scenes appear at every size, and matches their cylindrical pairs as given (no resizing) with each network.

The error is counted *in pixels of the trained size*: the end-point error at ``rows`` times
``trained_rows / rows``, on the pixels whose true disparity, so scaled, lies inside ``(0, D)`` with ``D`` the
network's range at its trained size (the same surfaces at every size). Each network runs twice per size:
``fixed`` with the disparity range of its config (as a user gets it), ``scaled`` with the range grown with
the size (``D * rows / trained_rows``, :func:`mcpdepth.stereo.disparity_range.scaled_disparity_range`, as
``NetworkMatcher`` searches by default; the weights do not depend on the range). ``--capture`` renders
with capture mode's effects (plain surfaces, exposure, noise, JPEG; no calibration error).

Prints a table and ends with one JSON line: per network, mode and size, EPE (trained-size px), D1 (share of
pixels off by more than 3 trained-size px, %), seconds per pair, and ``growth_4x``: the EPE at 4x over 1x.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

#: the held-out rigs of docs/results.md (te_sqrot, te_tri): synth arguments
HELD_OUT = {"square 0.7 m": ["--rig", "square", "--seed", "103", "--rotate", "--baseline", "0.7"],
            "triangle 0.26 m": ["--rig", "triangle", "--seed", "104", "--rotate"]}


def render(out: Path, rows: int, scenes: int, capture: bool) -> list[Path]:
    roots = []
    for name, extra in HELD_OUT.items():
        root = out / f"{name.split()[0]}_{rows}"
        cmd = [sys.executable, "-m", "mcpdepth", "synth", "--height", str(rows // 2), "--scenes", str(scenes),
               "--kind", "mixed", "--split", "test", "--out", str(root), *extra]
        if capture:
            cmd += ["--capture", "plain,exposure,white_balance,gamma,noise,jpeg"]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        roots.append(root)
    return roots


def evaluate(model: torch.nn.Module, roots: list[Path], scale: float, d_train: int) -> dict:
    from mcpdepth.datasets.prepare import source_dataset

    err, n, bad, seconds, pairs = 0.0, 0, 0, 0.0, 0
    for root in roots:
        data = source_dataset("native", root, "test", "cylindrical")
        for i in range(len(data)):
            s = data[i]
            t = time.perf_counter()
            with torch.no_grad():
                disp, _ = model(s["left"][None], s["right"][None])
            seconds += time.perf_counter() - t
            pairs += 1
            gt, d = s["disp"].numpy(), disp[0].float().numpy()
            keep = (gt > 0) & (gt / scale < d_train) & np.isfinite(d)
            e = np.abs(d[keep] - gt[keep]) / scale
            err += float(e.sum())
            bad += int((e > 3).sum())
            n += int(keep.sum())
    return {"epe": err / max(n, 1), "d1": 100 * bad / max(n, 1), "s_per_pair": seconds / max(pairs, 1),
            "pixels": n}


def main(argv=None) -> int:
    from mcpdepth.stereo.disparity_range import disparity_range, scaled_disparity_range
    from mcpdepth.stereo.weights import load_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", nargs="+", required=True, help="stereo .safetensors (with their .json)")
    ap.add_argument("--rows", default="128,256,512", help="pair heights (rows along the ring)")
    ap.add_argument("--scenes", type=int, default=6, help="scenes per rig")
    ap.add_argument("--scenes-large", type=int, default=2, help="scenes per rig at 1024 rows and more")
    ap.add_argument("--capture", action="store_true", help="render in capture mode (photometric effects)")
    ap.add_argument("--modes", default="fixed,scaled")
    args = ap.parse_args(argv)
    rows_list = [int(r) for r in args.rows.split(",")]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        data = {r: render(Path(tmp), r, args.scenes if r < 1024 else args.scenes_large, args.capture)
                for r in rows_list}
        print(f"{'network':34s} {'range':7s} {'rows':>5s} {'EPE px':>8s} {'D1 %':>6s} {'s/pair':>7s}")
        for w in args.weights:
            base = load_model(w)
            if not getattr(base.config, "trained_pair_height", None):  # the errors' unit and the grown range agree
                print(f"{w}: no trained_pair_height recorded, taken as 128 rows")
                base.config.trained_pair_height = 128
            trained = int(base.config.trained_pair_height)
            d_train = int(base.config.max_disparity)
            for mode in args.modes.split(","):
                row = {"weights": Path(w).name, "arch": getattr(base.config, "arch", "psmnet"), "mode": mode,
                       "trained_rows": trained, "max_disparity": d_train, "sizes": {}}
                for r in rows_list:
                    scale = r / trained
                    d = d_train if mode == "fixed" else scaled_disparity_range(base.config, r)
                    with disparity_range(base, d):
                        m = evaluate(base, data[r], scale, d_train)
                    row["sizes"][r] = {k: round(v, 4) if isinstance(v, float) else v for k, v in m.items()}
                    print(f"{Path(w).stem[:34]:34s} {mode:7s} {r:5d} {m['epe']:8.3f} {m['d1']:6.2f} "
                          f"{m['s_per_pair']:7.2f}", flush=True)
                one, four = row["sizes"].get(trained), row["sizes"].get(4 * trained)
                row["growth_4x"] = round(four["epe"] / one["epe"], 3) if one and four else None
                results.append(row)
                print(f"{'':34s} {mode:7s} EPE at 4x / 1x: {row['growth_4x']}")
    print(json.dumps({"rows": rows_list, "scenes": args.scenes, "scenes_large": args.scenes_large,
                      "capture": args.capture, "results": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
