"""``mcpdepth synth``: render synthetic 360° rig data (scenes, images, range, disparity) in a dataset layout.

Scene i of a run uses a seed derived from ``--seed`` and i, so the output is the same for any
``--workers``. Layouts (see :mod:`mcpdepth.synth.writers`): ``native`` (any rig; ERP images + range per
camera and a rig.json per scene), ``deep360`` (a 4-camera rig; 6 Cassini pairs of 2H x H per frame),
``3d60`` (a 3-camera rig; ERP color, EXR depth and normals per view). ``--height`` is the cameras'
ERP height (default 256; 512 for deep360, giving its 1024 x 512 pairs).

``--frames N`` renders a recording instead: one scene, N frames, ``--motion static`` (nothing moves),
``walk`` (a person walks around the rig) or ``rig`` (the rig moves through the still scene; its true poses in
``poses.json``), in the layout ``predict --frames`` reads, with ground truth
(:mod:`mcpdepth.synth.recording`, :mod:`mcpdepth.synth.motion`).
"""

from __future__ import annotations

import argparse
import multiprocessing
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import check_writable_dir
from ..synth.motion import MOTIONS

LAYOUTS = ("native", "deep360", "3d60")
KINDS = ("indoor", "outdoor", "mixed")
DEFAULT_SPLIT = {"native": "train", "deep360": "training", "3d60": "train"}
DEFAULT_HEIGHT = {"native": 256, "deep360": 512, "3d60": 256}
RIG_CAMERAS = {"deep360": 4, "3d60": 3}


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("synth", help="render synthetic rig data (native, Deep360 or 3D60 layout)",
                              description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig", default="square", metavar="square|triangle|vertical|RIG.json",
                   help="a built-in rig or a rig file (default: square)")
    p.add_argument("--scenes", type=int, default=1, metavar="N", help="number of scenes (frames) to render")
    p.add_argument("--height", type=int, metavar="H", help="ERP height of the cameras (width 2H)")
    p.add_argument("--layout", choices=LAYOUTS, default="native", help="output layout (default: native)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--kind", choices=KINDS, default="mixed", help="scene kind (default: mixed)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default: 0)")
    p.add_argument("--workers", type=int, default=1, metavar="K", help="worker processes (default: 1)")
    p.add_argument("--supersample", type=int, default=1, metavar="S", help="S x S color rays per pixel (default: 1)")
    p.add_argument("--baseline", type=float, help="scale a built-in rig to this first baseline (m)")
    p.add_argument("--rotate", action="store_true", help="give each camera of a built-in rig a random orientation")
    p.add_argument("--split", help="split name (default: train; training for deep360)")
    p.add_argument("--episode", default="ep1_500frames", help="Deep360 episode folder (default: ep1_500frames)")
    p.add_argument("--capture", default="", metavar="EFFECTS",
                   help="native layout: render as real cameras record it, comma-separated effects of "
                        "plain, exposure, white_balance, gamma, noise, jpeg, calibration, or photometric / all "
                        "(shared/spec/capture-mode.md); rig.json then carries the calibration error, "
                        "rig_exact.json and the range files the exact rig")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="render a recording of one scene: N frames in OUT/frames/<cam>/<frame>.png with ground truth "
                        "in OUT/range/<cam>/<frame>.npy (native layout only; --scenes 1)")
    p.add_argument("--motion", choices=MOTIONS, default="static",
                   help="with --frames: static (nothing moves), walk (a person walks a circle around the rig, "
                        "1.2 m/s at 10 frames/s) or rig (the rig moves through the scene, 6 cm and 2 deg per frame; "
                        "true poses in OUT/poses.json); default static")
    p.set_defaults(func=run)
    return p


def scene_seed(seed: int, index: int) -> int:
    """The seed of scene ``index`` of a run with base ``seed`` (independent of the worker count)."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(index)]).generate_state(1)[0])


def _load_rig(args):
    from ..rig import load_rig
    from ..synth.rigs import ALIASES, BUILTIN_RIGS, builtin_rig

    if args.rig in BUILTIN_RIGS or args.rig in ALIASES:
        return builtin_rig(args.rig, baseline=args.baseline, rotate=args.rotate, seed=args.seed)
    if not Path(args.rig).suffix == ".json" and not Path(args.rig).exists():
        raise InputError(f"unknown rig (built-in: {', '.join([*BUILTIN_RIGS, *ALIASES])}, or a RIG.json)", args.rig)
    if args.baseline is not None or args.rotate:
        raise InputError("--baseline and --rotate apply to built-in rigs only", args.rig)
    return load_rig(args.rig)


def _render_one(task: tuple) -> str:
    """Render and write scene ``index``; returns its split-file line (native, 3d60) or frame name (deep360)."""
    import cv2

    from ..rig import rig_from_json
    from ..synth import make_scene, write_3d60, write_deep360, write_native

    cv2.setNumThreads(1)
    index, seed, rig_json, opts = task
    rig = rig_from_json(rig_json)
    scene = make_scene(seed, opts["kind"], rig)
    out, height, ss, split = Path(opts["out"]), opts["height"], opts["supersample"], opts["split"]
    if opts["layout"] == "native":
        from ..synth.capture import parse_effects

        capture = parse_effects(opts.get("capture", ""))
        return write_native(out, f"scene{index:05d}", scene, rig, height, split, ss, capture).as_posix()
    if opts["layout"] == "deep360":
        write_deep360(out, index, scene, rig, height, opts["episode"], split, ss)
        return f"{index:06d}"
    return write_3d60(out, index, f"synth{opts['seed']}", scene, rig, height, supersample=ss)


def _render_frame(task: tuple) -> str:
    """Render and write frame ``index`` of a recording; returns its name."""
    import cv2

    from ..rig import rig_from_json
    from ..synth.recording import frame_name, write_recording_frame

    cv2.setNumThreads(1)
    index, rig_json, scene, walk, opts = task[:5]
    path = task[5] if len(task) > 5 else None
    write_recording_frame(opts["out"], index, scene, rig_from_json(rig_json), opts["height"], opts["motion"], walk,
                          opts["capture"], opts["supersample"], path)
    return frame_name(index)


def _map(function, tasks: list, workers: int, desc: str, unit: str) -> list:
    """``[function(t) for t in tasks]``, in order, in ``workers`` processes, with a progress bar."""
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc=desc, unit=unit)
    results = []
    if workers == 1:
        for t in tasks:
            results.append(function(t))
            bar.update()
    else:
        with multiprocessing.get_context("spawn").Pool(min(workers, len(tasks))) as pool:
            for r in pool.imap(function, tasks):  # imap keeps the task order
                results.append(r)
                bar.update()
    bar.close()
    return results


def run_recording(args, rig, height: int, out: Path) -> int:
    """``synth --frames N``: one scene (the seed's scene 0) as a recording (:mod:`mcpdepth.synth.recording`)."""
    from ..synth import make_scene
    from ..synth.capture import parse_effects
    from ..synth.motion import plan_rig_path, plan_walk
    from ..synth.recording import write_recording_rig

    seed = scene_seed(args.seed, 0)
    scene = make_scene(seed, args.kind, rig)
    try:
        walk = plan_walk(scene, rig, args.frames, seed) if args.motion == "walk" else None
    except ValueError as e:
        raise InputError(f"--motion walk: {e} (try another --seed)") from None
    try:
        path = plan_rig_path(scene, rig, args.frames, seed) if args.motion == "rig" else None
    except ValueError as e:
        raise InputError(f"--motion rig: {e} in {args.frames} frames (try another --seed or fewer --frames)") from None
    capture = parse_effects(args.capture)
    scene = write_recording_rig(out, scene, rig, height, args.frames, args.motion, walk, capture, path)
    opts = {"out": str(out), "height": height, "motion": args.motion, "capture": capture,
            "supersample": args.supersample}
    tasks = [(k, rig.to_json(), scene, walk, opts) + ((path,) if path is not None else ()) for k in range(args.frames)]
    names = _map(_render_frame, tasks, args.workers, "synth frames", "frame")
    print(f"wrote {len(names)} frame(s) ({scene.kind} scene, motion {args.motion}) to {out}: "
          f"mcpdepth predict --rig {out / 'rig.json'} --out OUT --frames "
          + " ".join(str(out / "frames" / c.name) for c in rig.cameras))
    return 0


def run(args) -> int:
    if args.scenes < 1:
        raise InputError(f"--scenes must be >= 1, got {args.scenes}")
    if args.workers < 1 or args.supersample < 1:
        raise InputError("--workers and --supersample must be >= 1")
    height = args.height if args.height is not None else DEFAULT_HEIGHT[args.layout]
    if height < 4:
        raise InputError(f"--height must be >= 4, got {height}")
    rig = _load_rig(args)
    need = RIG_CAMERAS.get(args.layout)
    if need and len(rig.cameras) != need:
        raise InputError(f"the {args.layout} layout needs a {need}-camera rig, {args.rig} has {len(rig.cameras)}",
                         str(rig.path) if rig.path else None)
    from ..synth.capture import parse_effects

    try:
        parse_effects(args.capture)
    except ValueError as e:
        raise InputError(f"--capture: {e}") from None
    if args.capture and args.layout != "native":
        raise InputError("--capture is for the native layout")
    if args.frames is not None:
        if args.frames < 1:
            raise InputError(f"--frames must be >= 1, got {args.frames}")
        if args.layout != "native" or args.scenes != 1:
            raise InputError("--frames renders one scene in the recording layout: leave out --layout and --scenes")
        return run_recording(args, rig, height, check_writable_dir(args.out))
    if args.motion != "static":
        raise InputError("--motion is for --frames")
    out = check_writable_dir(args.out)
    split = args.split or DEFAULT_SPLIT[args.layout]
    opts = {"kind": args.kind, "out": str(out), "height": height, "supersample": args.supersample, "split": split,
            "layout": args.layout, "episode": args.episode, "seed": args.seed, "capture": args.capture}
    tasks = [(i, scene_seed(args.seed, i), rig.to_json(), opts) for i in range(args.scenes)]
    lines = _map(_render_one, tasks, args.workers, f"synth {args.layout}", "scene")
    if args.layout != "deep360":
        from ..synth import write_split

        write_split(out, split, lines)
    print(f"wrote {len(lines)} scene(s) to {out} ({args.layout} layout, split {split})")
    return 0
