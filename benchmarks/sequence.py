"""``predict --frames`` on a static rig's recording: per-frame time against one ``predict`` per frame, and
the flicker with and without ``--temporal``.

Renders ``--frames`` frames of a 4-camera 0.5 m square rig (512 x 1024 ERP) in one held-out indoor scene, as
a static rig records it: each camera keeps its exposure, white balance and tone curve, and its sensor noise
and JPEG are new in every frame (capture mode's photometric effects, :func:`mcpdepth.synth.capture.photometric`
with ``frame``). Then, with the default settings (SGBM, self-calibration, completion):

- ``separate``: ``mcpdepth predict`` once per frame, each a new process (start-up, imports, rig, sampling
  maps, self-calibration and matching every time);
- ``sequence``: one ``mcpdepth predict --frames`` over all of them;
- ``workers``: the same with ``--workers W`` (``--workers``, default 2): W frames at a time in W processes;
- ``temporal``: ``--frames --workers W --temporal K`` (``--temporal``, default 3; its outputs are those of one
  worker, tests/test_sequence_workers.py).

Prints the per-frame times and their ratio, the flicker (mean |range change| between consecutive frames, the
pixels both know; every surface is static) and the AbsRel averaged over the frames, with and without
``--temporal``, then one JSON line with ``speedup_vs_separate_predict`` (with ``--workers W``; one worker:
``speedup_one_worker``), ``flicker_reduction`` (0.5 = halved) and ``absrel_change`` (with minus without).

    .venv/bin/python benchmarks/sequence.py --frames 6 --temporal 5     # about 5 minutes on 2 cores
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    import numpy as np

    from mcpdepth.cli.demo import HELD_OUT_SEED
    from mcpdepth.io.images import write_image
    from mcpdepth.metrics import depth_metrics
    from mcpdepth.synth import builtin_rig, make_scene, render_rig
    from mcpdepth.synth.capture import CaptureEffects, photometric

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--height", type=int, default=512)
    ap.add_argument("--temporal", type=int, default=3, help="K of the --temporal run")
    ap.add_argument("--workers", type=int, default=2, help="W of the --workers run")
    args = ap.parse_args(argv)
    rig = builtin_rig("square", baseline=0.5)
    exe = [sys.executable, "-m", "mcpdepth"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        seed = HELD_OUT_SEED + 700
        rendered = render_rig(make_scene(seed, "indoor", rig), rig, args.height)
        gt = rendered[rig.reference][1]
        effects = CaptureEffects().only("exposure", "white_balance", "gamma", "noise", "jpeg")
        for i in range(args.frames):
            for k, cam in enumerate(rig.cameras):
                write_image(tmp / "frames" / cam.name / f"{i:04d}.png",
                            photometric(rendered[cam.name][0], seed, k, effects, frame=i))
        data = rig.to_json()
        (tmp / "rig.json").write_text(json.dumps(data))
        folders = [str(tmp / "frames" / c.name) for c in rig.cameras]

        t0 = time.perf_counter()
        for i in range(args.frames):
            images = [str(tmp / "frames" / c.name / f"{i:04d}.png") for c in rig.cameras]
            subprocess.run([*exe, "predict", *images, "--rig", str(tmp / "rig.json"), "--out", str(tmp / "sep" / str(i)),
                            "--quiet"], check=True)
        separate = (time.perf_counter() - t0) / args.frames

        t0 = time.perf_counter()
        subprocess.run([*exe, "predict", "--rig", str(tmp / "rig.json"), "--out", str(tmp / "seq"), "--frames",
                        *folders, "--quiet"], check=True)
        sequence = (time.perf_counter() - t0) / args.frames
        written = sorted(p.name for p in (tmp / "seq").iterdir() if p.is_dir())
        t0 = time.perf_counter()
        subprocess.run([*exe, "predict", "--rig", str(tmp / "rig.json"), "--out", str(tmp / "par"), "--frames",
                        *folders, "--quiet", "--workers", str(args.workers)], check=True)
        parallel = (time.perf_counter() - t0) / args.frames
        same = all((tmp / "seq" / n / f).read_bytes() == (tmp / "par" / n / f).read_bytes()
                   for n in written for f in ("depth.npy", "confidence.npy", "points.ply"))
        subprocess.run([*exe, "predict", "--rig", str(tmp / "rig.json"), "--out", str(tmp / "tmp"), "--frames",
                        *folders, "--quiet", "--temporal", str(args.temporal), "--workers", str(args.workers)],
                       check=True)
        runs = {}
        for run in ("seq", "tmp"):
            depths = np.stack([np.load(tmp / run / name / "depth.npy") for name in written])
            # the flicker: mean |range change| between consecutive frames (m); every surface is static
            both = (depths[1:] > 0) & (depths[:-1] > 0)
            flicker = float(np.abs(depths[1:] - depths[:-1])[both].mean())
            absrel = float(np.mean([depth_metrics(d, gt, max_depth=20.0)["absrel"] for d in depths]))
            runs[run] = {"flicker_m": flicker, "absrel": absrel}
    print(f"{args.frames} frames, 4 cameras, {2 * args.height}x{args.height} ERP, SGBM: separate predict calls "
          f"{separate:.1f} s per frame, predict --frames {sequence:.1f} s per frame: {separate / sequence:.2f}x "
          f"({len(written)} frame folders written); with --workers {args.workers} {parallel:.1f} s per frame: "
          f"{separate / parallel:.2f}x (outputs byte-equal to one worker's: {same})")
    for run, label in (("seq", "--frames"), ("tmp", f"--frames --temporal {args.temporal}")):
        r = runs[run]
        print(f"{label}: flicker {r['flicker_m'] * 1000:.1f} mm (mean |range change| between consecutive frames), "
              f"AbsRel {r['absrel']:.4f} (mean over the frames)")
    reduction = 1.0 - runs["tmp"]["flicker_m"] / runs["seq"]["flicker_m"]
    print(f"flicker reduction {reduction:.0%}, AbsRel change {runs['tmp']['absrel'] - runs['seq']['absrel']:+.4f}")
    print(json.dumps({"benchmark": "sequence", "frames": args.frames, "height": args.height,
                      "separate_seconds_per_frame": separate, "sequence_seconds_per_frame": sequence,
                      "workers": args.workers, "workers_seconds_per_frame": parallel,
                      "speedup_vs_separate_predict": separate / parallel, "speedup_one_worker": separate / sequence,
                      "workers_outputs_equal_one_worker": same, "frames_written": len(written),
                      "flicker_reduction": reduction, "absrel_change": runs["tmp"]["absrel"] - runs["seq"]["absrel"],
                      "temporal_frames": args.temporal, "plain": runs["seq"], "temporal": runs["tmp"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
