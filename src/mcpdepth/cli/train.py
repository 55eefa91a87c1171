"""``mcpdepth train stereo|fusion --config FILE [key=value ...] [--resume]``: train one stage of the method.

Runs as one process, or as many under ``torchrun --nproc_per_node N -m mcpdepth train ...`` (DDP; NCCL
on CUDA, gloo on the CPU). The resolved configuration is printed to ``<run.out>/config.json`` and saved
beside every checkpoint; ``--resume`` continues from ``<run.out>/checkpoints/latest``.
"""

from __future__ import annotations

import argparse

from ..training.config import STAGES, load_config


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("train", help="train the stereo network (stage 1) or the fusion network (stage 2)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("stage", choices=STAGES, help="stereo (stage 1) or fusion (stage 2)")
    p.add_argument("--config", help="JSON training config (see configs/); the paper's defaults otherwise")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                   help="config overrides, e.g. optim.lr=1e-4 data.root=/data/Deep360 run.out=runs/a")
    p.add_argument("--out", help="run folder (same as run.out=...)")
    p.add_argument("--resume", action="store_true", help="continue from the run folder's latest checkpoint")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    overrides = list(args.overrides) + ([f"run.out={args.out}"] if args.out else [])
    cfg = load_config(args.stage, args.config, overrides)
    if args.print_config:
        from ..training.config import config_to_json

        print(config_to_json(cfg))
        return 0
    from ..training.ddp import init_distributed, shutdown
    from ..training.loop import fit

    ctx = init_distributed(cfg.run.device)
    try:
        if args.stage == "stereo":
            from ..training.stereo import StereoTask

            task = StereoTask(cfg)
        else:
            from ..training.fusion import FusionTask

            task = FusionTask(cfg, ctx)
        result = fit(cfg, task, ctx, resume=args.resume)
    finally:
        shutdown()
    if ctx.is_main:
        last = result.history[-1] if result.history else {}
        shown = ", ".join(f"{k}={v:.4g}" for k, v in last.items() if k not in ("epoch", "seconds"))
        print(f"trained {args.stage}: epoch {result.position.epoch}, step {result.position.global_step}"
              + (f"; last validation: {shown}" if shown else "") + f"; run folder {result.out}"
              + (f"; weights {result.weights}" if result.weights else ""))
    return 0
