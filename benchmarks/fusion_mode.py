"""Benchmark of the reference fusion network's path in ``predict`` (issue 22), on CPU or any device.

Times, for Deep360's layout (4-camera 1 m square, 6 pairs of 1024 x 512 cylindrical pairs): the six pairs'
splats into the first pair's 1024 x 512 Cassini grid, the four cameras' colours turned into it, and the
reference ``ModeFusion`` (channels 32..256, random weights) as stored (BatchNorm separate, NCHW) and as
``predict`` runs it (:func:`mcpdepth.fusion.mode.for_inference`: BN folded, channels-last), with their
largest relative difference. Prints the figures, then ONE JSON line.

    .venv/bin/python benchmarks/fusion_mode.py [--repeat 2] [--threads N] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import time

import torch


def best(fn, repeat: int) -> float:
    fn()  # warm-up (allocations, oneDNN primitives)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    from mcpdepth.fusion import ModeFusionNet, panoramas_in_grid, splat_pair
    from mcpdepth.fusion.mode import for_inference
    from mcpdepth.fusion.splat import pair_grid_rotation
    from mcpdepth.geometry.cassini import Cassini
    from mcpdepth.pairs import pair_projection
    from mcpdepth.synth import builtin_rig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave as is)")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    rig = builtin_rig("square", baseline=1.0)
    ref, pairs = rig.reference_camera, rig.pairs()
    proj, grid = pair_projection(1024), Cassini(1024, 512)
    rot = pair_grid_rotation(pairs[0], ref)
    gen = torch.Generator().manual_seed(0)
    disp = (torch.rand(*proj.shape, generator=gen) * 30 + 2).to(dev)
    conf = torch.rand(*proj.shape, generator=gen).to(dev)
    image = torch.rand(3, 512, 1024, generator=gen).to(dev)

    def splats():
        return [splat_pair(disp, conf, p, proj, ref, grid, rotation_to_grid=rot) for p in pairs]

    def colours():
        return [panoramas_in_grid(image, c, ref, grid, rot) for c in rig.cameras]

    t_splat, t_colour = best(splats, args.repeat), best(colours, args.repeat)
    outs, pans = splats(), colours()
    inputs = (torch.stack([o[0] for o in outs])[None], torch.stack([o[1] for o in outs])[None], torch.cat(pans)[None])
    torch.manual_seed(0)
    net = ModeFusionNet().to(dev).eval()
    fast = for_inference(net)
    last = tuple(t.contiguous(memory_format=torch.channels_last) for t in inputs)
    with torch.no_grad():
        t_plain = best(lambda: net(*inputs), args.repeat)
        t_fast = best(lambda: fast(*last), args.repeat)
        diff = float(((net(*inputs) - fast(*last)).abs() / net(*inputs)).max())
    print(f"device {dev}, {torch.get_num_threads()} threads; 6 splats into the 1024x512 Cassini grid {t_splat:.2f} s, "
          f"4 cameras' colours {t_colour:.2f} s; ModeFusion 1024x512: as stored {t_plain:.2f} s, BN folded + "
          f"channels-last {t_fast:.2f} s ({t_plain / t_fast:.2f}x, max relative difference {diff:.1e})")
    print(json.dumps({"benchmark": "fusion_mode", "device": str(dev), "threads": torch.get_num_threads(),
                      "splat_seconds": t_splat, "colour_seconds": t_colour, "net_seconds_stored": t_plain,
                      "net_seconds_inference": t_fast, "speedup": t_plain / t_fast, "max_rel_diff": diff}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
