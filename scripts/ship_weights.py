"""Turn a training checkpoint of a run into the shipped weights format (safetensors + JSON config).

    python scripts/ship_weights.py stereo RUN_DIR/checkpoints/step_N OUT.safetensors [--trained-pair-height 128]
    python scripts/ship_weights.py fusion RUN_DIR/checkpoints/step_N OUT.safetensors

The checkpoint folder holds ``model.safetensors`` and the run's ``config.json``; a bare ``model.safetensors``
copy works too when ``--config`` names the run's config. The model is rebuilt from the run's
configuration, its tensors are loaded strictly, and it is saved with the project's writers (atomic).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("stage", choices=("stereo", "fusion"))
    p.add_argument("checkpoint", help="a checkpoint folder, or a model.safetensors copy (with --config)")
    p.add_argument("out", help="output .safetensors (the .json config is written beside it)")
    p.add_argument("--config", help="the run's config.json (default: the one in the checkpoint folder)")
    p.add_argument("--trained-pair-height", type=int, default=None,
                   help="stereo: record the pair height the run trained at (the training's own export does)")
    args = p.parse_args()
    from mcpdepth.training.checkpoint import load_model_state
    from mcpdepth.training.config import config_from_dict

    ck = Path(args.checkpoint)
    cfg_file = Path(args.config) if args.config else (ck if ck.is_dir() else ck.parent) / "config.json"
    cfg = config_from_dict(json.loads(cfg_file.read_text()), args.stage, str(cfg_file))
    if args.stage == "stereo":
        from mcpdepth.stereo import save_model
        from mcpdepth.training.stereo import StereoTask

        model = StereoTask(cfg).build_model()
        model.load_state_dict(load_model_state(ck), strict=True)
        if args.trained_pair_height:
            model.config.trained_pair_height = int(args.trained_pair_height)
        print(save_model(model, args.out))
    else:
        from mcpdepth.fusion import save_fusion_net
        from mcpdepth.training.ddp import init_distributed
        from mcpdepth.training.fusion import FusionTask

        model = FusionTask(cfg, init_distributed("cpu")).build_model()
        model.load_state_dict(load_model_state(ck), strict=True)
        print(save_fusion_net(model, args.out))


if __name__ == "__main__":
    main()
