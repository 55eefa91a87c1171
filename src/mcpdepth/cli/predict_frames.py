"""``predict --frames``: every frame of a recording into ``OUT/<frame>/`` (:mod:`mcpdepth.sequence`).

This process reads (or decodes) each frame's images, self-calibrates the rig once on the first one, applies
``--temporal`` in frame order and writes the outputs. The prediction itself runs here (``--workers 1``) or
in ``--workers N`` worker processes, each holding its own warm matcher and sampling maps, N frames at a time.

Worker processes rather than threads: the completion's fast global smoother (OpenCV) gives other last bits
on another OpenCV thread count, and OpenCV runs a parallel loop serially when its pool is busy with another
thread's; each worker is a process like a separate ``predict`` call (spawned, OpenCV's default threads, the
parent's torch threads shared among them), so every frame is bit-identical to a separate ``predict
--no-refine`` call with the rig used.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

#: a worker's state: the arguments, the (self-calibrated) rig, and the setup built on its first frame
_WORKER: dict = {}


def _init_worker(args, rig, torch_threads: int | None = None) -> None:
    if torch_threads is not None:
        # the workers share the parent's torch threads: N workers each on all of them oversubscribe the cores,
        # and OpenMP's spinning then eats what the second worker gains (docs/results.md section k)
        import torch

        torch.set_num_threads(torch_threads)
    _WORKER.clear()
    _WORKER.update(args=args, rig=rig, setup=None)


def _predict_frame(images: dict, slim: bool = True):
    """One frame's :class:`~mcpdepth.pipeline.Prediction` with the worker's rig and setup; ``slim`` keeps of
    the pairs only what the outputs need (their names and aligned ranges), to send back cheaply."""
    from ..pipeline import predict
    from .predict import _setup

    args, rig = _WORKER["args"], _WORKER["rig"]
    if _WORKER["setup"] is None:  # from the first frame: sizes, matcher, fusion
        _WORKER["setup"] = _setup(args, rig, images)
    setup = _WORKER["setup"]
    pred = predict(rig, images, setup.matcher, setup.config, device=args.device, fusion_model=setup.fusion_model)
    if slim:
        keep = [dataclasses.replace(r, left=None, right=None, disparity=None, confidence=None) for r in pred.pairs]
        pred = dataclasses.replace(pred, pairs=keep if args.pairs else [])
    return pred


def _worker_predict(images: dict):
    return _predict_frame(images, slim=True)


def run_frames(args, rig, out: Path) -> int:
    """``predict --frames`` (see the module)."""
    from ..pipeline import write_outputs
    from ..sequence import FrameLoader, match_frames, run_pipelined
    from .predict import _setup, write_glb_output

    workers = int(getattr(args, "workers", 1) or 1)
    frames = match_frames(args.frames, rig.names)
    loader = FrameLoader(rig, frames)  # video frame sizes checked here, before any work
    state: dict = {"rig": rig, "refined": args.no_refine, "pool": None, "setup": None}
    earlier = out / "rig_refined.json"
    if not args.no_refine and earlier.is_file() and any((out / f.name).is_dir() for f in frames):
        # a resumed run: the frames already there were made with this calibration, the rest must be too
        from ..rig import load_rig

        refined = load_rig(earlier)
        if (refined.names, refined.reference) == (rig.names, rig.reference):
            state["rig"], state["refined"] = refined, True
            if not args.quiet:
                print(f"resuming with {earlier}, the calibration of the frames already there (delete it to "
                      "calibrate again)")
    steady = None
    motion = getattr(args, "temporal_motion", "static")
    if args.temporal > 1 or (args.temporal and motion != "static"):
        from ..temporal import TemporalFilter

        steady = TemporalFilter(frames=args.temporal, motion=motion)
    previous: list[str] = []  # the last frame the filter saw (motion.json's "from")

    def load(frame):
        images = loader(frame)
        if state["setup"] is None:  # from the first readable frame: sizes, matcher, fusion (said once, here)
            state["setup"] = _setup(args, rig, images)
        if not state["refined"]:  # once, on the first readable frame: the rig does not move on itself
            from ..calibration.refine import refine_rig

            refinement = refine_rig(rig, images, pair_height=min(state["setup"].pair_height, 512),
                                    subpixel_height=state["setup"].pair_height)
            state["rig"], state["refined"] = refinement.rig, True
            refinement.rig.write(out / "rig_refined.json")
            if not args.quiet:
                print(f"frame {frame.name}: {refinement.summary()} (kept for every frame; rig_refined.json)")
        return images

    def submit(images):
        if workers == 1:
            from ..sequence import _inline

            if _WORKER.get("rig") is not state["rig"]:
                _init_worker(args, state["rig"])
                _WORKER["setup"] = state["setup"]
            return _inline(lambda im: _predict_frame(im, slim=False))(images)
        if state["pool"] is None:  # after the self-calibration: the workers get the rig it gave
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            import torch

            share = max(1, torch.get_num_threads() // workers)
            state["pool"] = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_init_worker,
                                                initargs=(_quiet_copy(args), state["rig"], share))
        return state["pool"].submit(_worker_predict, images)

    def finish(frame, pred, folder: Path) -> None:
        if steady is not None:
            depth, conf = steady.update(pred.depth, pred.confidence)
            pred = dataclasses.replace(pred, depth=depth, confidence=conf)
            if steady.motion != "static":
                _report_motion(steady.last_motion, frame.name, previous[-1] if previous else None, folder)
            previous[:] = [frame.name]
        write_outputs(pred, folder, exr=args.exr, pairs=args.pairs)
        if args.glb:
            write_glb_output(pred, folder)

    try:
        result = run_pipelined(frames, out, load, submit, finish, in_flight=1 if workers == 1 else workers + 1,
                               progress=not args.quiet and sys.stderr.isatty())
    except BaseException:
        if state["pool"] is not None:  # do not wait for the frames the workers are on
            state["pool"].shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        loader.close()
        _WORKER.clear()
    if state["pool"] is not None:
        state["pool"].shutdown(wait=True)
    if not args.quiet:
        moving = (f"; ego-motion not estimated for {steady.failures} frame(s) (passed unfiltered)"
                  if steady is not None and steady.motion != "static" else "")
        print(f"{len(frames)} frames: {len(result['done'])} written, {len(result['skipped'])} already there, "
              f"{len(result['failed'])} skipped; {result['seconds_per_frame']:.1f} s per frame{moving}; "
              f"in {out}/<frame>/")
    return 0


def _report_motion(estimate, name: str, source: str | None, folder: Path) -> None:
    """``--temporal-motion estimate``: the frame's motion from the previous one into ``folder/motion.json``
    (``X_cur = R X_prev + t``, m, the reference camera's frame; ``ok`` false and ``reason`` where it could not be
    estimated; no motion on the filter's first frame), and one line on standard error for a failure."""
    import json

    from ..io.atomic import write_text_atomic

    data = {"from": source, "convention": "X_cur = rotation @ X_prev + translation (m, reference camera frame)"}
    data.update(estimate.to_json() if estimate is not None else {"ok": None, "reason": "first frame"})
    write_text_atomic(folder / "motion.json", json.dumps(data) + "\n")
    if estimate is not None and not estimate.ok:
        from tqdm import tqdm

        tqdm.write(f"frame {name}: ego-motion from frame {source} not estimated ({estimate.reason}): history "
                   "dropped, frame unfiltered", file=sys.stderr)


def _quiet_copy(args):
    """``args`` with ``quiet`` set and nothing a worker cannot receive (the arguments are plain values)."""
    import argparse

    copy = argparse.Namespace(**{k: v for k, v in vars(args).items() if k != "func"})
    copy.quiet = True  # the parent says what is to be said, once
    return copy
