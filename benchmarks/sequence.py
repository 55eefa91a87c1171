"""Per-frame time of ``predict --frames`` (one process, everything warm) against one ``predict`` per frame.

Renders ``--frames`` frames of a 4-camera square rig (512 x 1024 ERP, held-out scenes, one per frame) into
one folder per camera, then times, with the default settings (SGBM, self-calibration, completion):

- ``separate``: ``mcpdepth predict`` once per frame, each a new process (start-up, imports, rig, sampling
  maps, self-calibration and matching every time);
- ``sequence``: one ``mcpdepth predict --frames`` over all of them.

Prints both per-frame times and their ratio, then one JSON line.

    .venv/bin/python benchmarks/sequence.py --frames 3      # about 2 minutes on 2 cores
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
    from mcpdepth.cli.demo import HELD_OUT_SEED
    from mcpdepth.io.images import write_image
    from mcpdepth.synth import builtin_rig, make_scene, render_rig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--height", type=int, default=512)
    args = ap.parse_args(argv)
    rig = builtin_rig("square", baseline=0.5)
    exe = [sys.executable, "-m", "mcpdepth"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i in range(args.frames):
            rendered = render_rig(make_scene(HELD_OUT_SEED + 700 + i, "indoor", rig), rig, args.height)
            for name, (rgb, _) in rendered.items():
                write_image(tmp / "frames" / name / f"{i:04d}.png", rgb)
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
    print(f"{args.frames} frames, 4 cameras, {2 * args.height}x{args.height} ERP, SGBM: separate predict calls "
          f"{separate:.1f} s per frame, predict --frames {sequence:.1f} s per frame: {separate / sequence:.2f}x "
          f"({len(written)} frame folders written)")
    print(json.dumps({"benchmark": "sequence", "frames": args.frames, "height": args.height,
                      "separate_seconds_per_frame": separate, "sequence_seconds_per_frame": sequence,
                      "speedup": separate / sequence, "frames_written": len(written)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
