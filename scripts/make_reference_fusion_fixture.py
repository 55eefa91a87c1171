"""Make the stage-2 parity fixture: the reference ``ModeFusion``'s output for fixed weights and inputs.

Runs the REFERENCE code (MODE / MCPDepth ``models/mode_fusion.py``, kept outside this repository) on a
state dict of deterministic random weights with non-trivial BatchNorm statistics, and writes

- ``tests/fixtures/reference_parity/stage2.npz``: the weights under the reference's own key names
  (``w/<key>``), the inputs (6 pairs' ranges and confidences, 4 cameras' RGB in [0, 1]) and the reference's
  output range, for a small network (channels 4, 8, 16, 32; 32 x 16 grid) so the file stays small;
- ``tests/fixtures/reference_parity/stage2_layout.json``: every key and shape of Deep360's full-size network
  (``ModeFusion(1000, [32, 64, 128, 256], {'depth': 12, 'rgb': 12})``, as the reference's ``test_fusion.py``
  builds it) and its parameter count.

The reference takes ImageNet-normalized RGB (its ``get_transform_stage1``); this script normalizes the
fixture's [0, 1] images as ``torchvision.transforms.Normalize`` does before handing them over.

    python scripts/make_reference_fusion_fixture.py --reference /path/to/MCPDepth/models/mode_fusion.py

See docs/reference-parity.md for the reference commit and what the test compares.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path

import numpy as np
import torch

OUT = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "reference_parity"
MEAN = np.array([0.485, 0.456, 0.406], np.float32).reshape(1, 3, 1, 1)
STD = np.array([0.229, 0.224, 0.225], np.float32).reshape(1, 3, 1, 1)
SMALL = (4, 8, 16, 32)
FULL = (32, 64, 128, 256)
N_PAIRS, N_CAMERAS, H, W, MAX_DEPTH = 6, 4, 32, 16, 1000.0


def random_state(state: dict[str, torch.Tensor], seed: int = 22) -> dict[str, np.ndarray]:
    """Deterministic weights for every tensor of ``state`` (sorted keys, one numpy stream): convolutions
    He-normal as the reference initializes them, BN affine and running statistics away from 1 / 0, the last
    1x1 convolution small so that the sigmoid is not saturated."""
    rng = np.random.default_rng(seed)
    out = {}
    for key in sorted(state):
        shape = tuple(state[key].shape)
        if key.endswith("num_batches_tracked"):
            out[key] = np.array(100, np.int64)
        elif key.endswith("running_mean"):
            out[key] = rng.normal(0.0, 0.3, shape).astype(np.float32)
        elif key.endswith("running_var"):
            out[key] = rng.uniform(0.5, 2.0, shape).astype(np.float32)
        elif len(shape) == 1:  # BN weight / bias, conv bias
            base = 1.0 if key.endswith("weight") else 0.0
            out[key] = (base + rng.normal(0.0, 0.2, shape)).astype(np.float32)
        else:
            fan = int(np.prod(shape[2:])) * shape[0]
            out[key] = rng.normal(0.0, np.sqrt(2.0 / fan), shape).astype(np.float32)
    last = max(k for k in out if k.startswith("feature_extraction.depth_layer7") and k.endswith("weight")
               and out[k].ndim == 4)
    out[last] *= 0.25
    return out


def inputs(seed: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ranges 0.5-60 m with 10 % empty pixels, confidences in [0, 1] (0 where empty), RGB in [0, 1]."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 60.0, (1, N_PAIRS, H, W)).astype(np.float32)
    empty = rng.random((1, N_PAIRS, H, W)) < 0.1
    depth[empty] = 0.0
    conf = np.where(empty, 0.0, rng.random((1, N_PAIRS, H, W))).astype(np.float32)
    rgb = rng.random((1, 3 * N_CAMERAS, H, W)).astype(np.float32)
    return depth, conf, rgb


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", required=True, type=Path, help="the reference's models/mode_fusion.py")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    spec = importlib.util.spec_from_file_location("reference_mode_fusion", args.reference)
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)
    torch.set_num_threads(1)

    full = ref.ModeFusion(MAX_DEPTH, list(FULL), {"depth": 2 * N_PAIRS, "rgb": 3 * N_CAMERAS})
    layout = {"channels": list(FULL), "max_depth": MAX_DEPTH,
              "parameters": int(sum(p.numel() for p in full.parameters())),
              "state_dict": {k: list(v.shape) for k, v in full.state_dict().items()}}

    net = ref.ModeFusion(MAX_DEPTH, list(SMALL), {"depth": 2 * N_PAIRS, "rgb": 3 * N_CAMERAS}).eval()
    weights = random_state(net.state_dict())
    net.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
    depth, conf, rgb = inputs()
    normalized = (rgb.reshape(1, N_CAMERAS, 3, H, W) - MEAN[:, None]) / STD[:, None]
    with torch.no_grad():
        out = net([torch.from_numpy(depth[:, i:i + 1]) for i in range(N_PAIRS)],
                  [torch.from_numpy(conf[:, i:i + 1]) for i in range(N_PAIRS)],
                  [torch.from_numpy(np.ascontiguousarray(normalized[:, c])) for c in range(N_CAMERAS)])
    out = out.numpy()[:, 0]
    inside = float(((out > 0.01 * MAX_DEPTH) & (out < 0.99 * MAX_DEPTH)).mean())
    args.out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out / "stage2.npz", depth=depth, confidence=conf, rgb=rgb, output=out.astype(np.float32),
                        channels=np.array(SMALL), max_depth=np.array(MAX_DEPTH),
                        **{f"w/{k}": v for k, v in weights.items()})
    (args.out / "stage2_layout.json").write_text(json.dumps(layout, indent=1) + "\n")
    print(f"wrote {args.out / 'stage2.npz'}: output {out.shape}, {out.min():.1f}..{out.max():.1f} m, "
          f"{inside:.0%} of it away from the sigmoid's ends; full-size layout {len(layout['state_dict'])} tensors, "
          f"{layout['parameters']:,} parameters")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
