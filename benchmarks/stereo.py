"""Stereo network speed on this machine: latency per pair (fp32, bf16, onnxruntime), peak RSS, FLOPs.

    python benchmarks/stereo.py --config mcp-deep360 [--repeats 3] [--weights W.safetensors]
    python benchmarks/stereo.py --config mcp-deep360 --stages [--modes fp32,bf16]   # per-stage CPU time
    python benchmarks/stereo.py --config igev-deep360 --iters 32 --modes fp32@1,onnx@1   # IGEV-Stereo (issue 20)

``--modes`` takes any of fp32, bf16, bf16-3d (the precisions of ``prepare_for_inference``), fp32-nchw (fp32
without the channels-last layouts), onnx and onnx-int8 (onnxruntime's static QDQ quantization, int8
weights per channel and uint8 activations calibrated on three synthetic pairs); ``MODE@N`` runs a mode on
N threads (default: torch's). The int8 calibration keeps every activation of the graph: for
mcp-deep360 at 1024 x 512 it needs more than this machine's 24 GB (the worker is killed and the mode left
out). Modes this CPU lacks (bf16 without a native bf16 convolution,
``mcpdepth.cpu``) are left out of the run and of the JSON, which says why in ``skipped``.
``--stages`` instead times each stage of one forward (features, attention, volume with its first convolution, rest of the 3D stem,
hourglasses, regression) as CPU seconds on one thread: the figure to compare on a shared machine.

Each precision runs in its own subprocess so its peak RSS is its own. Latency is the best of
``--repeats`` runs after one warm-up (the CPU is shared: best-of-N is the least noisy figure).
The JSON names the CPU and its capabilities, and gives fp32's rate as a fraction of the CPU's peak FMA
rate: ``cores x GHz x FLOP/cycle``, the FLOP/cycle from torch's vector ISA (two FMA pipes: AVX2 8 lanes,
32 FLOP/cycle; AVX-512 16 lanes, 64; assumed, as no library reports the pipe count) and the clock the OS
reports, which in a VM may be the nominal rather than the boost clock); and as a fraction of a measured
fp32 ``torch.mm`` rate (2048 x 2048). Both use the FLOPs the model executes.
IGEV-Stereo configs (``igev-*``) run ``--iters`` ConvGRU updates (default: the config's ``iters``; the ONNX
graph unrolls that many); ``bf16`` runs their convolutions in bf16, the rest in fp32
(``stereo.inference.bf16_convolutions``; ``bf16-3d`` is the same for them); no ``--stages`` breakdown. Without ``--weights`` the model is randomly initialized with BN statistics set from the input; random
weights make the bf16-vs-fp32 difference larger than trained ones would. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def _pair(height: int, width: int, shift: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A smooth random texture and the same texture shifted by ``shift`` columns (constant disparity)."""
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(1, 3, height // 8, width // 8 + 8, generator=g)
    tex = torch.nn.functional.interpolate(coarse, size=(height, width + 64), mode="bicubic", align_corners=False)
    tex = (tex + 0.1 * torch.rand(tex.shape, generator=g)).clamp(0, 1)
    return tex[..., 32:32 + width].contiguous(), tex[..., 32 + shift:32 + shift + width].contiguous()


def _is_igev(args) -> bool:
    return args.config.startswith("igev-")


def _overrides(args) -> dict:
    """Config fields from the command line: ``--max-disparity``, and ``--iters`` for IGEV."""
    out = {"max_disparity": args.max_disparity} if args.max_disparity else {}
    if args.iters is not None and _is_igev(args):
        out["iters"] = args.iters
    return out


def _model_iters(args) -> int:
    """The update count an IGEV run used."""
    from mcpdepth.stereo import model_config

    return args.iters if args.iters is not None else model_config(args.config).iters


def _model(args):
    from mcpdepth.stereo import create_model, load_model

    torch.manual_seed(0)
    if args.weights:
        model = load_model(args.weights)
        if args.iters is not None and hasattr(model.config, "iters"):
            model.config.iters = args.iters
        return model
    model = create_model(args.config, **_overrides(args))
    # BN statistics from a small copy of the input (random-init running stats saturate the softmax)
    left, right = _pair(max(64, args.height // 4 // 32 * 32), max(64, args.width // 4 // 32 * 32), 2)
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.momentum = None
    with torch.no_grad():
        model.train()(torch.cat([left, left.flip(2)]), torch.cat([right, right.flip(2)]))
    return model.eval()


def _worker(args) -> dict:
    from mcpdepth.stereo import prepare_for_inference

    mode, _, threads = args.worker.partition("@")
    if threads:
        torch.set_num_threads(int(threads))
    left, right = _pair(args.height, args.width, args.shift)
    times = []
    if mode.startswith("onnx"):
        from mcpdepth.export.onnx import OnnxStereo

        runner = OnnxStereo(args.onnx, threads=int(threads or 0))
        ln, rn = left.numpy(), right.numpy()
        run = lambda: runner(ln, rn)[0]  # noqa: E731
    else:
        precision = "fp32" if mode == "fp32-nchw" else mode
        model = prepare_for_inference(_model(args), precision, channels_last=mode != "fp32-nchw")
        run = lambda: model(left, right)[0].numpy()  # noqa: E731
    with torch.inference_mode():
        disp = run()  # warm-up (oneDNN primitive creation)
        for _ in range(args.repeats):
            t = time.perf_counter()
            disp = run()
            times.append(time.perf_counter() - t)
    np.save(args.out_disp, disp)
    return {"mode": args.worker, "threads": torch.get_num_threads(), "best_s": min(times), "times_s": times,
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def _stages(args) -> dict:
    """CPU seconds per stage of one forward on one thread (second of two runs: the first builds kernels)."""
    from mcpdepth.stereo import prepare_for_inference
    from mcpdepth.stereo.config import FEATURE_STRIDE
    from mcpdepth.stereo.model import IMAGENET_MEAN, IMAGENET_STD
    from mcpdepth.stereo.regression import regress_disparity

    torch.set_num_threads(1)
    mode = args.worker.split(":")[1].split("@")[0]
    model = prepare_for_inference(_model(args), "fp32" if mode == "fp32-nchw" else mode,
                                  channels_last=mode != "fp32-nchw")
    cfg = model.config
    left, right = _pair(args.height, args.width, args.shift)
    x = (torch.cat([left, right]) - torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)) / torch.tensor(IMAGENET_STD).view(
        1, 3, 1, 1)
    out: dict[str, float] = {}

    def timed(name, fn):
        t = time.process_time()
        result = fn()
        out[name] = round(time.process_time() - t, 3)
        return result

    with torch.inference_mode():
        for _ in range(2):
            f = timed("features", lambda: model.feature_extraction(x))
            if model.attention is not None:
                f = timed("attention", lambda: model.attention(f))
            dtype = model.volume.dres0[0][0].weight.dtype
            levels = cfg.max_disparity // FEATURE_STRIDE
            # the volume and its first convolution, computed together (as stem_from_features does)
            x0 = timed("volume", lambda: model.volume.first_conv_from_features(f[:1].to(dtype), f[1:].to(dtype),
                                                                               levels))
            cost0 = timed("stem", lambda: model.volume.stem_after_first_conv(x0))
            del x0
            scores = timed("hourglasses", lambda: model.volume.head(cost0))
            del cost0
            timed("regression", lambda: regress_disparity(scores[-1], cfg.max_disparity, args.height, args.width,
                                                          cfg.circular_padding, cfg.regression_tile_rows))
            del scores
    out["total"] = round(sum(out.values()), 3)
    return {"mode": args.worker, "cpu_s": out}


def _flops(args) -> tuple[float, float]:
    """Forward FLOPs (2 x multiply-adds of convolutions and matrix products) counted on the meta device.

    Returns ``(network, executed)``: the network's own FLOPs (the plain graph, its first 3D convolution
    run on the concatenation volume, as PSMNet and the ONNX export compute it) and those the model
    executes (that convolution computed from the features, see ``concat_volume_conv``).
    """
    from torch.utils.flop_counter import FlopCounterMode

    from mcpdepth.stereo import create_model

    counts = []
    with torch.device("meta"):
        model = create_model(args.config, **_overrides(args)).eval()
        x = torch.empty(1, 3, args.height, args.width)
        for fused in ((False,) if _is_igev(args) else (False, True)):
            if not _is_igev(args):
                model.volume.fuse_first_conv = fused
            with FlopCounterMode(display=False) as counter, torch.no_grad():
                model(x, x)
            counts.append(float(counter.get_total_flops()))
    return counts[0], counts[-1]


def _quantize_int8(fp32_onnx: Path, out: Path, args) -> None:
    """onnxruntime static quantization (QDQ, per-channel int8 weights, uint8 activations) on 3 synthetic pairs."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    class Pairs(CalibrationDataReader):
        def __init__(self):
            pairs = [_pair(args.height, args.width, shift, seed=k) for k, shift in enumerate((2, args.shift, 30))]
            self.items = iter([{"left": a.numpy(), "right": b.numpy()} for a, b in pairs])

        def get_next(self):
            return next(self.items, None)

    quantize_static(str(fp32_onnx), str(out), Pairs(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)


def peak_rates(threads: int) -> dict:
    """The CPU's peak fp32 FMA rate (GFLOP/s; ISA-derived, see the module docstring) and a measured GEMM rate."""
    from mcpdepth.cpu import cpu_capabilities

    isa = torch.backends.cpu.get_cpu_capability()
    flop_per_cycle = 64 if "AVX512" in isa else 32 if "AVX2" in isa else 16
    mhz = 0.0
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        found = [float(line.split(":")[1]) for line in cpuinfo.read_text().splitlines() if line.startswith("cpu MHz")]
        mhz = max(found) if found else 0.0
    cores = min(threads, os.cpu_count() or 1)
    a = torch.randn(2048, 2048)
    torch.mm(a, a)
    best = float("inf")
    for _ in range(3):  # best of 3 rounds of 5: the least disturbed by the rest of the machine
        t = time.perf_counter()
        for _ in range(5):
            torch.mm(a, a)
        best = min(best, time.perf_counter() - t)
    gemm = 5 * 2 * 2048 ** 3 / best / 1e9
    return {**cpu_capabilities(), "clock_mhz": mhz, "flop_per_cycle": flop_per_cycle,
            "peak_gflops": round(cores * mhz / 1e3 * flop_per_cycle, 1), "gemm_gflops": round(gemm, 1)}


def _spawn(args, mode: str, tmp: Path, extra: list[str]) -> dict:
    cmd = [sys.executable, __file__, "--config", args.config, "--height", str(args.height), "--width", str(args.width),
           "--repeats", str(args.repeats), "--shift", str(args.shift), "--worker", mode,
           "--out-disp", str(tmp / f"{mode}.npy"), *extra]
    if args.weights:
        cmd += ["--weights", args.weights]
    if args.max_disparity:
        cmd += ["--max-disparity", str(args.max_disparity)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode:
        sys.stderr.write(res.stderr[-3000:])
        return {"error": (res.stderr.strip().splitlines() or ["exit %d" % res.returncode])[-1][:300]}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="mcp-deep360")
    p.add_argument("--weights")
    p.add_argument("--height", type=int)
    p.add_argument("--width", type=int)
    p.add_argument("--max-disparity", type=int)
    p.add_argument("--iters", type=int, help="IGEV configs: ConvGRU updates (default: the config's)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--shift", type=int, default=24, help="disparity of the synthetic pair (pixels)")
    p.add_argument("--modes", default="fp32,bf16,onnx", help="comma-separated MODE or MODE@THREADS (see above)")
    p.add_argument("--stages", action="store_true", help="per-stage CPU seconds on one thread instead of latency")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--out-disp", help=argparse.SUPPRESS)
    p.add_argument("--onnx", help=argparse.SUPPRESS)
    args = p.parse_args()
    from mcpdepth.stereo import native_size

    h0, w0 = native_size(args.config)
    args.height, args.width = args.height or h0, args.width or w0
    if args.worker:
        if args.worker == "export":
            from mcpdepth.export.onnx import export_onnx

            export_onnx(_model(args), args.onnx, args.height, args.width)
            print(json.dumps({"mode": "export"}))
        elif args.worker == "quantize":
            _quantize_int8(Path(args.onnx), Path(args.onnx).with_name("model_int8.onnx"), args)
            print(json.dumps({"mode": "quantize"}))
        else:
            print(json.dumps(_stages(args) if args.worker.startswith("stages:") else _worker(args)))
        return

    from mcpdepth.cpu import bf16_convolution_native, describe_cpu

    modes, skipped = [], {}
    if args.stages and _is_igev(args):
        raise SystemExit("--stages times PSMNet's stages; IGEV configs have no breakdown yet")
    for mode in args.modes.split(","):
        if mode.split("@")[0].startswith("bf16") and not bf16_convolution_native():
            skipped[mode] = "this CPU's oneDNN has no native bf16 convolution (AVX512-BF16/AMX, AVX-NE-CONVERT)"
        else:
            modes.append(mode)
    print(describe_cpu())
    for mode, why in skipped.items():
        print(f"{mode}: left out: {why}")
    if args.stages:
        stages = {}
        with tempfile.TemporaryDirectory() as tmp:
            for mode in [m for m in modes if not m.startswith("onnx")]:
                r = _spawn(args, f"stages:{mode}", Path(tmp), [])
                if "error" in r:
                    skipped[mode] = r["error"]
                    continue
                stages[mode] = r["cpu_s"]
                print(f"{mode:>7}: " + ", ".join(f"{k} {v:.2f} s" for k, v in stages[mode].items()))
        print(json.dumps({"config": args.config, "height": args.height, "width": args.width, "threads": 1,
                          "load_avg": round(os.getloadavg()[0], 2), "stage_cpu_s": stages, "skipped": skipped}))
        return
    flops, executed = _flops(args)
    peaks = peak_rates(torch.get_num_threads())
    print(f"{args.config} {args.height}x{args.width}: {flops / 1e9:.0f} GFLOP per pair ({executed / 1e9:.0f} executed "
          f"by the model); torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, load average {os.getloadavg()[0]:.1f}")
    print(f"peak fp32 FMA rate {peaks['peak_gflops']:.0f} GFLOP/s ({peaks['isa']}, {peaks['flop_per_cycle']} FLOP/cycle "
          f"x {peaks['clock_mhz']:.0f} MHz x {min(torch.get_num_threads(), os.cpu_count() or 1)} cores); "
          f"measured fp32 GEMM {peaks['gemm_gflops']:.0f} GFLOP/s")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        onnx_file = tmp / "model.onnx"
        for mode in modes:
            extra = []
            if mode.startswith("onnx"):
                if not onnx_file.is_file():
                    _spawn(args, "export", tmp, ["--onnx", str(onnx_file)])
                graph = onnx_file
                if mode.split("@")[0] == "onnx-int8":
                    graph = tmp / "model_int8.onnx"
                    if not graph.is_file():  # in a worker: the calibration may run out of memory
                        q = _spawn(args, "quantize", tmp, ["--onnx", str(onnx_file)])
                        if "error" in q:
                            skipped[mode] = f"quantization failed: {q['error']}"
                            print(f"{mode:>9}: {skipped[mode]}")
                            continue
                extra = ["--onnx", str(graph)]
            r = _spawn(args, mode, tmp, extra)
            if "error" in r:
                skipped[mode] = r["error"]
                print(f"{mode:>9}: failed: {r['error']}")
                continue
            results[mode] = r
            print(f"{mode:>9}: best {r['best_s']:.2f} s of {[round(t, 2) for t in r['times_s']]}, "
                  f"{flops / r['best_s'] / 1e9:.0f} GFLOP/s, peak RSS {r['peak_rss_gb']:.2f} GB")
        disp = {m: np.load(tmp / f"{m}.npy") for m in results}
    ref = next((m for m in results if m.split("@")[0] == "fp32"), None)
    diff = {m: float(np.abs(disp[m] - disp[ref]).mean()) for m in results if m != ref and ref is not None}
    for m, d in diff.items():
        print(f"{m} vs {ref}: mean |d disparity| {d:.4f} px")
    summary = {"config": args.config, "height": args.height, "width": args.width, "gflops": round(flops / 1e9, 1),
               **({"iters": _model_iters(args)} if _is_igev(args) else {}),
               "gflops_executed": round(executed / 1e9, 1), "repeats": args.repeats,
               "load_avg": round(os.getloadavg()[0], 2), **peaks}
    for m in results:
        summary[f"{m}_s"] = round(results[m]["best_s"], 3)
        summary[f"{m}_peak_rss_gb"] = round(results[m]["peak_rss_gb"], 3)
        summary[f"{m}_gflops_per_s"] = round(flops / results[m]["best_s"] / 1e9, 1)
    if ref is not None:
        summary["peak_rss_gb"] = summary[f"{ref}_peak_rss_gb"]
        rate = executed / results[ref]["best_s"] / 1e9  # what the model computes (its fused first 3D conv)
        summary["fp32_executed_gflops_per_s"] = round(rate, 1)
        summary["fp32_fraction_of_peak"] = round(rate / peaks["peak_gflops"], 3) if peaks["peak_gflops"] else None
        summary["fp32_fraction_of_gemm"] = round(rate / peaks["gemm_gflops"], 3)
        print(f"{ref}: {rate:.0f} GFLOP/s executed = {summary['fp32_fraction_of_peak']} of the peak FMA rate at the "
              f"OS's clock, {summary['fp32_fraction_of_gemm']} of the measured torch.mm rate")
    for m, d in diff.items():
        summary[f"{m}_mean_abs_diff_px"] = round(d, 5)
    summary["skipped"] = skipped
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
