"""Regenerate the result tables of ``docs/results.md`` (issue 8) on held-out synthetic test scenes.

Test sets are ``mcpdepth synth`` native folders (``--split test``); models are stereo safetensors
(``mcpdepth.stereo.save_model``). Tables, each printed as markdown:

- ``zeroshot`` (a): perspective matchers (SGBM, a perspective-trained net) on Cassini, cube-face and
  cylindrical pair images of the test pairs, each scored in its own pixel domain (disparity metrics,
  ``0 < gt <= max_disp``), plus the range AbsRel of the same pixels so the domains can be compared;
- ``projection`` (b): a net trained on cylindrical pairs and one trained on Cassini pairs, each on its own
  projection, both scored in the Cassini domain on the cylinder's central columns;
- ``ablation`` (c): cylindrical nets on cylindrical pairs, scored as the paper does (disparity taken into
  the Cassini domain, central columns), and again with both views rolled half a turn along the ring
  (the seam moved to the middle: circular attention/padding is unchanged by it, linear offsets are not);
- ``pipeline`` (d, and the issue's target): the whole method (``mcpdepth.pipeline.predict``, classical
  fusion) with SGBM and with a net, per test rig, range metrics in the reference ERP against the rendered
  range (sky excluded), with the single best pair (oracle choice per scene) beside the fused result;
- ``timing`` (e): seconds per stage of the pipeline on this machine.

Usage (prints the tables, then ONE JSON line with every number)::

    python benchmarks/results.py --test ROOT [ROOT ...] --net cyl=W.safetensors --net persp=W2.safetensors \
        --tables zeroshot,ablation,pipeline,timing [--scenes 6] [--threads 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from mcpdepth.datasets.base import cassini_of, erp_pair_to_projection, erp_range_to_cassini_disparity, read_rgb
from mcpdepth.datasets.native import read_range, scan_frames
from mcpdepth.geometry.perspective import Perspective
from mcpdepth.geometry.stereo import (cassini_disparity_to_range, cylindrical_disparity_to_range,
                                      zdepth_to_range)
from mcpdepth.matching.network import NetworkMatcher
from mcpdepth.matching.sgbm import SGBMMatcher
from mcpdepth.metrics import depth_metrics, disparity_metrics, mean_metrics
from mcpdepth.pairs import pair_projection, rectify
from mcpdepth.synth.perspective import view_rotation
from mcpdepth.training.stereo import central_columns, to_cassini

#: evaluated depth range (m): the sky (1000 m) is left out
MAX_DEPTH = 500.0
DISP_KEYS = ("mae", "rmse", "px1", "px3", "d1", "absrel", "coverage")
DEPTH_KEYS = ("mae", "rmse", "absrel", "sqrel", "sqrel_paper", "silog", "delta1", "coverage")


def load_net(path: str | Path, flip_average: bool = False) -> NetworkMatcher:
    """A stereo net for inference (BN folded, fp32, CPU); ``flip_average`` as in ``predict --flip-average``."""
    from mcpdepth.stereo import load_model, prepare_for_inference

    return NetworkMatcher(prepare_for_inference(load_model(path), "fp32", "cpu"), flip_average)


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """``(H, W, 3)`` uint8 -> ``(1, 3, H, W)`` float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float() / 255.0


def match(matcher, left: np.ndarray, right: np.ndarray, max_disp: int) -> np.ndarray:
    """Disparity ``(H, W)`` float32 of one pair of uint8 images."""
    disp, _ = matcher.match(to_tensor(left), to_tensor(right), float(max_disp))
    return disp[0].float().numpy()


def as_missing(disp: np.ndarray) -> np.ndarray:
    """SGBM writes 0 where it found no match: NaN there, so the metrics count it in ``coverage``, not as error."""
    return np.where(disp > 0, disp, np.nan)


def test_items(roots: list[str], scenes: int):
    """``(set name, rig, frame)`` for the first ``scenes`` frames of each test root."""
    for root in roots:
        frames, rig = scan_frames(root, "test")
        for frame in frames[:scenes]:
            yield Path(root).name, rig, frame


def pair_views(rig, frame):
    """``(pair, left ERP, right ERP, left range)`` for every pair of a frame."""
    for pair in rig.pairs():
        yield (pair, read_rgb(frame.images[pair.left.name]), read_rgb(frame.images[pair.right.name]),
               read_range(frame.ranges[pair.left.name]))


def _range_absrel(pred_range: np.ndarray, gt_range: np.ndarray, mask: np.ndarray) -> float:
    return depth_metrics(pred_range, gt_range, MAX_DEPTH, mask)["absrel"]


def face_pair(pair, theta: float):
    """The pair with its frame turned by ``theta`` about the baseline: a cube face looks along its z."""
    return dataclasses.replace(pair, rotation=view_rotation(pair, theta))


def zeroshot_rows(matchers: dict, roots: list[str], scenes: int, max_disp: int, face: int) -> dict:
    """Table (a): every matcher on Cassini, cube-face and cylindrical pairs, in each domain's own pixels."""
    rows: dict = {}
    for _, rig, frame in test_items(roots, scenes):
        for pair, left, right, rng in pair_views(rig, frame):
            h = left.shape[1]
            cyl, cas = pair_projection(h, "cylindrical"), pair_projection(h, "cassini")
            persp = Perspective.from_fov(face, face, 90.0)
            views = {}
            for name, proj in (("cassini", cas), ("cylindrical", cyl)):
                li, ri, d = erp_pair_to_projection(left, right, rng, pair, proj)
                r_gt = rectify(np.asarray(rng, np.float64), pair.left, pair, proj, mode="nearest")
                views[name] = [(li, ri, d, r_gt, proj)]
            faces = []
            for k in range(4):
                fp = face_pair(pair, k * math.pi / 2)
                li, ri = rectify(left, pair.left, fp, persp), rectify(right, pair.right, fp, persp)
                r_gt = rectify(np.asarray(rng, np.float64), pair.left, fp, persp, mode="nearest")
                rays, _ = persp.pixel_to_ray(*np.meshgrid(np.arange(face), np.arange(face)))
                z = r_gt * rays[..., 2]
                d = np.where(r_gt > 0, persp.fx * pair.baseline / np.where(z > 0, z, 1.0), 0.0)
                faces.append((li, ri, d, r_gt, persp))
            views["cube"] = faces
            for mname, m in matchers.items():
                for vname, items in views.items():
                    for li, ri, d, r_gt, proj in items:
                        pred = match(m, li, ri, max_disp)
                        row = disparity_metrics(as_missing(pred), d, max_disparity=max_disp)
                        ok = (d > 0) & (d <= max_disp)
                        if vname == "cylindrical":
                            r_p = cylindrical_disparity_to_range(pred.astype(np.float64), proj, pair.baseline)
                        elif vname == "cassini":
                            r_p = cassini_disparity_to_range(pred.astype(np.float64), proj, pair.baseline)
                        else:
                            rays, _ = proj.pixel_to_ray(*np.meshgrid(np.arange(face), np.arange(face)))
                            z = np.where(pred > 0, proj.fx * pair.baseline / np.where(pred > 0, pred, 1.0), 0.0)
                            r_p = zdepth_to_range(z, rays)
                        r_p = np.nan_to_num(r_p)
                        row["absrel"] = _range_absrel(r_p, r_gt, ok)
                        rows.setdefault((mname, vname), []).append(row)
    return {f"{m} on {v}": mean_metrics(r) for (m, v), r in rows.items()}


def ablation_rows(matchers: dict, roots: list[str], scenes: int, max_disp: int) -> dict:
    """Table (c): cylindrical pairs, paper protocol (Cassini domain, central columns); also rolled by H/2."""
    rows: dict = {}
    for _, rig, frame in test_items(roots, scenes):
        for pair, left, right, rng in pair_views(rig, frame):
            h = left.shape[1]
            cyl = pair_projection(h, "cylindrical")
            li, ri, _ = erp_pair_to_projection(left, right, rng, pair, cyl)
            gt = erp_range_to_cassini_disparity(rng, pair, cassini_of(h))
            mask = central_columns(gt.shape[-1], cyl)[None, :].expand(gt.shape).numpy()
            for mname, m in matchers.items():
                for shift in (0, h // 2):
                    pred = match(m, np.roll(li, shift, 0), np.roll(ri, shift, 0), max_disp)
                    pred = np.roll(pred, -shift, 0)
                    cas = to_cassini(torch.from_numpy(pred)[None], "cylindrical", gt.shape[-1])[0].numpy()
                    key = (mname, "rolled H/2" if shift else "as rendered")
                    rows.setdefault(key, []).append(disparity_metrics(as_missing(cas), gt, max_disparity=max_disp,
                                                                      mask=mask))
    return {f"{m} ({v})": mean_metrics(r) for (m, v), r in rows.items()}


def projection_rows(nets: dict, roots: list[str], scenes: int, max_disp: int) -> dict:
    """Table (b): each net on its own pair projection (``nets[name] = (matcher, "cylindrical"|"cassini")``).

    Both are scored in the Cassini domain against the same ground truth, on the central columns the
    cylinder covers (the paper's protocol); the Cassini net is also scored on all columns.
    """
    rows: dict = {}
    for _, rig, frame in test_items(roots, scenes):
        for pair, left, right, rng in pair_views(rig, frame):
            h = left.shape[1]
            cas_proj = cassini_of(h)
            gt = erp_range_to_cassini_disparity(rng, pair, cas_proj)
            central = central_columns(gt.shape[-1], pair_projection(h, "cylindrical"))[None, :].expand(gt.shape).numpy()
            for name, (m, kind) in nets.items():
                li, ri, _ = erp_pair_to_projection(left, right, rng, pair, pair_projection(h, kind))
                pred = match(m, li, ri, max_disp)
                cas = to_cassini(torch.from_numpy(pred)[None], kind, gt.shape[-1])[0].numpy()
                rows.setdefault(f"{name} on {kind}, central columns", []).append(
                    disparity_metrics(as_missing(cas), gt, max_disparity=max_disp, mask=central))
                if kind == "cassini":
                    rows.setdefault(f"{name} on {kind}, all columns", []).append(
                        disparity_metrics(as_missing(cas), gt, max_disparity=max_disp))
    return {k: mean_metrics(r) for k, r in rows.items()}


def pipeline_rows(matchers: dict, roots: list[str], scenes: int, max_disp: int, timings: dict,
                  min_confidence: float | None = None, fusion_models=()) -> dict:
    """Table (d): fused range vs the single best pair, per test set and matcher; fills ``timings``.

    ``min_confidence`` adds rows of the nets with that confidence floor; ``fusion_models`` (a list) adds
    learned fusion rows, each test set with the first network of its rig's camera and pair count.
    """
    from mcpdepth.pipeline import PipelineConfig, predict

    rows: dict = {}
    for set_name, rig, frame in test_items(roots, scenes):
        images = {c: read_rgb(p) for c, p in frame.images.items()}
        ref = rig.reference_camera.name
        gt = read_range(frame.ranges[ref])
        h = gt.shape[1]
        sgbm_depth = None  # SGBM's fused range of this frame, when "sgbm" runs before the nets
        for mname, m in matchers.items():
            for min_conf in ([None, min_confidence] if min_confidence and mname != "sgbm" else [None]):
                config = PipelineConfig(max_disparity=max_disp / h)
                if min_conf is not None:
                    config = dataclasses.replace(config, min_confidence=min_conf)
                label = mname if min_conf is None else f"{mname} (min_confidence {min_conf})"
                t0 = time.perf_counter()
                pred = predict(rig, images, m, config)
                timings.setdefault(label, []).append(time.perf_counter() - t0)
                per_pair = [depth_metrics(p.range, gt, MAX_DEPTH) for p in pred.pairs]
                rows.setdefault((set_name, label, "fused (classical)"), []).append(depth_metrics(pred.depth, gt, MAX_DEPTH))
                if mname == "sgbm" and min_conf is None:
                    sgbm_depth = pred.depth
                rows.setdefault((set_name, label, "best single pair"), []).append(best_pair(per_pair))
                layout = (len(rig.pairs()), len(rig.cameras))
                fusion_model = next((f for f in fusion_models if (f.config.n_pairs, f.config.n_cameras) == layout), None)
                if fusion_model is not None and mname != "sgbm":
                    fused_net = predict(rig, images, m, dataclasses.replace(config, fusion="net"),
                                        fusion_model=fusion_model)
                    rows.setdefault((set_name, label, "fused (learned)"), []).append(
                        depth_metrics(fused_net.depth, gt, MAX_DEPTH))
                    if sgbm_depth is not None:
                        # both on the pixels both cover: SGBM leaves its hardest pixels out, a net covers all
                        both = (sgbm_depth > 0) & (fused_net.depth > 0)
                        share = depth_metrics(np.where(both, 1.0, 0.0), gt, MAX_DEPTH)["coverage"]
                        for key, depth in (("fused (learned), common pixels", fused_net.depth),
                                           ("SGBM on the same pixels", sgbm_depth)):
                            # coverage: the common pixels' share of all evaluated pixels
                            row = {**depth_metrics(depth, gt, MAX_DEPTH, mask=both), "coverage": share}
                            rows.setdefault((set_name, label, key), []).append(row)
    return {f"{s} / {m} / {k}": mean_metrics(r) for (s, m, k), r in rows.items()}


def best_pair(per_pair: list[dict], min_coverage: float = 0.5) -> dict:
    """The single pair a user would keep: lowest AbsRel among pairs covering ``min_coverage`` of the pixels.

    Without the coverage floor the oracle would pick a pair that saw only its easiest pixels.
    """
    wide = [r for r in per_pair if r["coverage"] >= min_coverage and not math.isnan(r["absrel"])]
    if not wide:
        return max(per_pair, key=lambda r: r["coverage"])
    return min(wide, key=lambda r: r["absrel"])


def stage_timing(matchers: dict, root: str, max_disp: int, repeats: int = 3) -> dict:
    """Table (e): seconds per stage for one frame of ``root`` (median of ``repeats``)."""
    from mcpdepth.fusion.classical import fuse_classical
    from mcpdepth.fusion.splat import splat_pair
    from mcpdepth.geometry.erp import ERP
    from mcpdepth.pairs import rectify_pair

    frames, rig = scan_frames(root, "test")
    frame = frames[0]
    images = {c: read_rgb(p) for c, p in frame.images.items()}
    h = next(iter(images.values())).shape[1]
    cyl = pair_projection(h, "cylindrical")
    grid = ERP(h // 2, h)
    ref = rig.reference_camera
    out: dict = {}

    def clock(name, fn):
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            result = fn()
            ts.append(time.perf_counter() - t0)
        out[name] = float(np.median(ts))
        return result

    pairs = rig.pairs()
    rect = clock("rectify (all pairs)", lambda: [rectify_pair(images[p.left.name], images[p.right.name], p, cyl)
                                                 for p in pairs])
    for mname, m in matchers.items():
        disps = clock(f"match {mname} (all pairs)", lambda: [match(m, l, r, max_disp) for l, r in rect])
    conf = [torch.ones(d.shape) for d in disps]
    splats = clock("splat (all pairs)", lambda: [splat_pair(torch.from_numpy(d), c, p, cyl, ref, grid)
                                                 for d, c, p in zip(disps, conf, pairs)])
    ranges = torch.stack([s[0] for s in splats])[None]
    confs = torch.stack([s[1] for s in splats])[None]
    clock("fuse classical", lambda: fuse_classical(ranges, confs))
    out["pairs"] = len(pairs)
    out["pair size"] = f"{cyl.height}x{cyl.width}"
    return out


def markdown(rows: dict, keys: tuple[str, ...], first: str) -> str:
    head = f"| {first} | " + " | ".join(keys) + " |"
    lines = [head, "|" + "---|" * (len(keys) + 1)]
    for name, r in rows.items():
        cells = []
        for k in keys:
            v = r.get(k, math.nan)
            cells.append(f"{100 * v:.1f}" if k == "coverage" else f"{v:.3f}" if k in ("absrel", "sqrel_paper", "silog")
                         else f"{v:.2f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--test", nargs="+", required=True, help="native test roots (mcpdepth synth --split test)")
    p.add_argument("--net", action="append", default=[], metavar="NAME=WEIGHTS", help="a stereo net (repeatable)")
    p.add_argument("--flip-average", action="append", default=[], metavar="NAME=WEIGHTS",
                   help="a stereo net run with predict's --flip-average (repeatable)")
    p.add_argument("--tables", default="zeroshot,projection,ablation,pipeline,timing")
    p.add_argument("--zeroshot", default="sgbm,persp", help="matchers of the zero-shot table")
    p.add_argument("--ablation", default="", help="nets of the ablation table (default: all cylindrical nets)")
    p.add_argument("--pipeline", default="sgbm,cyl", help="matchers of the pipeline table")
    p.add_argument("--projection", default="cyl=cylindrical,cas=cassini", help="NAME=PROJECTION nets of table (b)")
    p.add_argument("--min-confidence", type=float, help="also run the nets with this pipeline min_confidence")
    p.add_argument("--fusion-weights", nargs="+", default=[],
                   help="fusion nets: add learned-fusion rows (each test set with the net that fits its rig)")
    p.add_argument("--scenes", type=int, default=6, help="frames per test root")
    p.add_argument("--max-disp", type=int, default=48)
    p.add_argument("--face", type=int, default=64, help="cube face size (90° FoV)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    nets = dict(n.split("=", 1) for n in args.net)
    flipped = dict(n.split("=", 1) for n in args.flip_average)
    pool = {"sgbm": SGBMMatcher(), **{k: load_net(v) for k, v in nets.items()},
            **{k: load_net(v, flip_average=True) for k, v in flipped.items()}}
    nets = {**nets, **{k: f"{v} (flip-average)" for k, v in flipped.items()}}
    pick = lambda names: {n: pool[n] for n in names.split(",") if n}  # noqa: E731
    tables = args.tables.split(",")
    result: dict = {"scenes_per_set": args.scenes, "test": [Path(t).name for t in args.test], "nets": nets}
    if "zeroshot" in tables:
        rows = zeroshot_rows(pick(args.zeroshot), args.test, args.scenes, args.max_disp, args.face)
        print("\n(a) zero-shot on panoramas (disparity in each domain's pixels; absrel = range)\n")
        print(markdown(rows, DISP_KEYS, "matcher on pairs"))
        result["zeroshot"] = rows
    if "projection" in tables:
        spec = dict(x.split("=", 1) for x in args.projection.split(","))
        rows = projection_rows({n: (pool[n], k) for n, k in spec.items()}, args.test, args.scenes, args.max_disp)
        print("\n(b) learned model, Cassini vs cylindrical pairs (Cassini domain)\n")
        print(markdown(rows, DISP_KEYS[:-2] + ("coverage",), "model"))
        result["projection"] = rows
    if "ablation" in tables:
        names = args.ablation or ",".join(n for n in nets if n != "persp")
        rows = ablation_rows(pick(names), args.test, args.scenes, args.max_disp)
        print("\n(c) cylindrical nets, Cassini domain, central columns\n")
        print(markdown(rows, DISP_KEYS[:-2] + ("coverage",), "model"))
        result["ablation"] = rows
    timings: dict = {}
    if "pipeline" in tables:
        from mcpdepth.fusion import load_fusion_net

        fusion = [load_fusion_net(w).eval() for w in args.fusion_weights]
        rows = pipeline_rows(pick(args.pipeline), args.test, args.scenes, args.max_disp, timings,
                             args.min_confidence, fusion)
        print("\n(d) pipeline, range in the reference ERP (sky excluded)\n")
        print(markdown(rows, DEPTH_KEYS, "test set / matcher / output"))
        result["pipeline"] = rows
        result["pipeline_seconds_per_frame"] = {k: float(np.median(v)) for k, v in timings.items()}
    if "timing" in tables:
        t = stage_timing(pick(args.pipeline), args.test[0], args.max_disp)
        print("\n(e) seconds per stage, one frame\n")
        print("\n".join(f"- {k}: {v:.4f}" if isinstance(v, float) else f"- {k}: {v}" for k, v in t.items()))
        result["timing"] = t
    print(json.dumps(result, default=float))


if __name__ == "__main__":
    main()
