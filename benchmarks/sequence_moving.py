"""``--temporal`` on a MOVING rig's recording: flicker and AbsRel without the filter, with the static filter
(the wrong assumption) and with ``--temporal-motion estimate``, and the ego-motion errors against the true poses.

Renders ``mcpdepth synth --frames N --motion rig`` (a 4-camera 0.5 m square moving 6 cm and 2 deg per frame
through one indoor scene, as real cameras record it: exposure, white balance, tone curve, fresh sensor noise and
JPEG in every frame), runs ``mcpdepth predict --frames`` on it once (default settings: SGBM, self-calibration,
completion) and applies :class:`mcpdepth.temporal.TemporalFilter` to those per-frame outputs, as
``predict --frames --temporal K [--temporal-motion estimate]`` does, for each K of ``--temporal``.

Flicker: the mean |change of the error| between consecutive frames (m) over the pixels both know,
``|(d_k - gt_k) - (d_(k-1) - gt_(k-1))|``: every surface is static, the true range changes with the rig, a steady
estimate's error does not (for a static rig this is ``benchmarks/sequence.py``'s flicker). AbsRel: mean over the
frames (``max_depth`` 20 m). Ego-motion: the motion each frame's ICP estimated from the previous frame's output
against ``poses.json``'s ``reference_motion``. Prints the figures, then one JSON line.

    .venv/bin/python benchmarks/sequence_moving.py --frames 6 --height 256     # a few minutes on 2 cores
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _flicker(outs, truths) -> float:
    import numpy as np

    steps = []
    for k in range(1, len(outs)):
        both = (outs[k] > 0) & (outs[k - 1] > 0)
        steps.append(np.abs((outs[k] - truths[k]) - (outs[k - 1] - truths[k - 1]))[both])
    return float(np.concatenate(steps).mean())


def main(argv=None) -> int:
    import numpy as np

    from mcpdepth.egomotion import rotation_angle_deg
    from mcpdepth.metrics import depth_metrics
    from mcpdepth.rig import load_rig
    from mcpdepth.temporal import TemporalFilter

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--temporal", default="3,5", help="the K of the filters, comma-separated (default 3,5)")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    ks = [int(k) for k in args.temporal.split(",")]
    exe = [sys.executable, "-m", "mcpdepth"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec, out = tmp / "rec", tmp / "out"
        subprocess.run([*exe, "synth", "--frames", str(args.frames), "--motion", "rig", "--height", str(args.height),
                        "--kind", "indoor", "--rig", "square", "--baseline", "0.5", "--seed", str(args.seed),
                        "--capture", "exposure,white_balance,gamma,noise,jpeg", "--out", str(rec)],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        rig = load_rig(rec / "rig.json")
        t0 = time.perf_counter()
        subprocess.run([*exe, "predict", "--rig", str(rec / "rig.json"), "--out", str(out), "--quiet", "--frames",
                        *(str(rec / "frames" / c) for c in rig.names)], check=True)
        predict_s = (time.perf_counter() - t0) / args.frames
        names = sorted(p.name for p in out.iterdir() if p.is_dir())
        truths = [np.load(rec / "range" / rig.reference / f"{n}.npy") for n in names]
        frames = [(np.load(out / n / "depth.npy"), np.load(out / n / "confidence.npy")) for n in names]
        poses = json.loads((rec / "poses.json").read_text())["frames"]
    runs: dict[str, dict] = {"off": {"outs": [d for d, _ in frames]}}
    motion_errors = []
    for k in ks:
        for motion in ("static", "estimate"):
            f = TemporalFilter(frames=k, motion=motion)
            outs, seconds = [], 0.0
            for i, (d, c) in enumerate(frames):
                t0 = time.perf_counter()
                outs.append(f.update(d, c)[0])
                seconds += time.perf_counter() - t0
                if motion == "estimate" and k == ks[0] and i:
                    est, truth = f.last_motion, poses[names[i]]["reference_motion"]
                    motion_errors.append({
                        "frame": names[i], "ok": est.ok, "reason": est.reason, "iterations": est.iterations,
                        "rotation_error_deg": rotation_angle_deg(est.rotation @ np.array(truth["rotation"]).T),
                        "translation_error_mm": 1000 * float(np.linalg.norm(est.translation - np.array(truth["translation"]))),
                        "true_rotation_deg": rotation_angle_deg(np.array(truth["rotation"])),
                        "true_translation_mm": 1000 * float(np.linalg.norm(truth["translation"]))})
            runs[f"{motion} {k}"] = {"outs": outs, "filter_seconds_per_frame": seconds / len(frames),
                                     "failures": f.failures if motion == "estimate" else None}
    for r in runs.values():
        r["flicker_m"] = _flicker(r["outs"], truths)
        r["absrel"] = float(np.mean([depth_metrics(d, t, max_depth=20.0)["absrel"] for d, t in zip(r["outs"], truths)]))
        del r["outs"]
    base = runs["off"]
    print(f"{len(names)} frames, 4-camera 0.5 m square moving 6 cm and 2 deg per frame, {2 * args.height}x{args.height} "
          f"ERP, capture mode, SGBM: predict --frames {predict_s:.1f} s per frame")
    print("| --temporal | motion | flicker (mm) | change | AbsRel (mean over frames) | filter s/frame |")
    print("|---|---|---|---|---|---|")
    for name, r in runs.items():
        k, motion = (name.split(" ")[1], name.split(" ")[0]) if name != "off" else ("off", "-")
        change = "-" if name == "off" else f"{r['flicker_m'] / base['flicker_m'] - 1:+.0%}"
        secs = "-" if name == "off" else f"{r['filter_seconds_per_frame']:.2f}"
        print(f"| {k} | {motion} | {r['flicker_m'] * 1000:.1f} | {change} | {r['absrel']:.4f} | {secs} |")
    rot = [m["rotation_error_deg"] for m in motion_errors]
    trans = [m["translation_error_mm"] for m in motion_errors]
    ok = sum(m["ok"] for m in motion_errors)
    print(f"ego-motion ({ok} of {len(motion_errors)} estimated; true motion {np.mean([m['true_translation_mm'] for m in motion_errors]):.0f} mm, "
          f"{np.mean([m['true_rotation_deg'] for m in motion_errors]):.2f} deg per frame): rotation error mean "
          f"{np.mean(rot):.3f} deg, max {np.max(rot):.3f} deg; translation error mean {np.mean(trans):.1f} mm, "
          f"max {np.max(trans):.1f} mm")
    k0 = ks[-1]
    est, stat = runs[f"estimate {k0}"], runs[f"static {k0}"]
    print(json.dumps({"benchmark": "sequence_moving", "frames": len(names), "height": args.height,
                      "predict_seconds_per_frame": predict_s, "temporal_frames": k0,
                      "flicker_reduction": 1 - est["flicker_m"] / base["flicker_m"],
                      "absrel_change": est["absrel"] - base["absrel"],
                      "static_filter_absrel_change": stat["absrel"] - base["absrel"],
                      "rotation_error_deg_mean": float(np.mean(rot)), "rotation_error_deg_max": float(np.max(rot)),
                      "translation_error_mm_mean": float(np.mean(trans)), "translation_error_mm_max": float(np.max(trans)),
                      "motions_estimated": ok, "runs": runs, "motion_errors": motion_errors}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
