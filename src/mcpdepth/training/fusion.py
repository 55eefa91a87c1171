"""Stage 2: the fusion network, trained on stage-1 predictions cached on disk.

The cache step (:func:`build_cache`) runs a stereo model (``model.stereo_weights``) or SGBM over every
frame of a split, turns each pair's disparity into range, aligns it with the reference view
(:func:`mcpdepth.fusion.splat_pair`: lift, move, z-buffered forward splat) and writes one ``.npz`` per
frame: ``range`` and ``confidence`` ``(P, Hg, Wg)`` float32, ``panoramas`` ``(M, 3, Hg, Wg)`` uint8 (each
camera's colors in the grid's orientation) and ``gt`` ``(Hg, Wg)`` float32 range (0 = unknown). Files
are written atomically and existing ones are skipped, so an interrupted cache step resumes; under DDP
each process caches its shard of the frames.

Native datasets are cached by the pipeline itself (:func:`build_pipeline_cache`): every frame with its own
rig, through :func:`mcpdepth.pipeline.predict` with the classical fusion, so the network trains on exactly
what ``predict --fusion net`` feeds it. Those files also hold ``precision`` ``(P, H, W)`` (the relative
precision of each candidate) and the classical fusion's ``prior`` and ``prior_confidence`` ``(H, W)``, the
inputs of the "select" head.

The reference grid (:class:`FusionLayout`): Deep360 fuses in pair 12's Cassini image, where its depth
maps live (as MODE and the paper do); ERP-view datasets (3D60, native) fuse in the reference camera's
ERP. Validation resamples both prediction and truth to the reference camera's ERP (nearest) and uses
:func:`mcpdepth.metrics.depth_metrics` on ``gt <= max_depth``, as the paper evaluates depth.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import InputError
from ..geometry.base import Projection
from ..geometry.cassini import Cassini
from ..geometry.erp import ERP
from ..geometry.remap import build_map, remap
from ..io.images import read_npy, write_npz
from ..metrics import depth_metrics, mean_metrics
from ..rig import Camera, StereoPair
from .config import TrainConfig
from .data import make_pair_dataset
from .ddp import DistContext, barrier, shard_indices


@dataclass(frozen=True)
class FusionLayout:
    """Where a dataset's frames are fused: the pairs, the cameras, the reference and its grid."""

    pairs: tuple[StereoPair, ...]
    cameras: tuple[Camera, ...]
    reference: Camera
    grid: Projection
    #: reference camera frame -> grid frame (None: identity)
    rotation_to_grid: np.ndarray | None

    @property
    def periodic_axis(self) -> str:
        return self.grid.periodic_axis

    def erp(self) -> ERP:
        """The reference camera's ERP of the grid's resolution (the paper evaluates depth there)."""
        h = self.grid.height if isinstance(self.grid, ERP) else self.grid.height // 2
        return ERP(h, 2 * h)

    def to_erp(self, x: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """A grid map ``(..., Hg, Wg)`` (torch) or ``(Hg, Wg)`` (numpy) resampled nearest into :meth:`erp`."""
        if isinstance(self.grid, ERP):
            return x
        return remap(x, build_map(self.grid, self.erp(), rotation=self.rotation_to_grid), mode="nearest")


def layout_for(kind: str, dataset: Dataset) -> FusionLayout:
    """The layout of a pair dataset of ``kind``: Deep360's Cassini grid, or the reference camera's ERP.

    ERP-view datasets (3D60, native) fuse their own pairs (``dataset.pairs``) with the first pair's left
    camera as the reference; the grid has half as many rows as the pair images (the ERP's own size).
    """
    sample = dataset[0]
    if kind == "deep360":
        from ..datasets.frames import deep360_pairs
        from ..fusion import pair_grid_rotation

        pairs = tuple(deep360_pairs())
        h, w = sample["disp_cassini"].shape
        rotation = pair_grid_rotation(pairs[0], pairs[0].left)
        return FusionLayout(pairs, _cameras(pairs), pairs[0].left, Cassini(h, w), rotation)
    pairs = tuple(getattr(dataset, "pairs", ()))
    if len(pairs) < 2:
        raise InputError(f"data.kind={kind!r} has fewer than 2 pairs: nothing to fuse")
    h = sample["disp_cassini"].shape[0] // 2
    return FusionLayout(pairs, _cameras(pairs), pairs[0].left, ERP(h, 2 * h), None)


def _cameras(pairs: tuple[StereoPair, ...]) -> tuple[Camera, ...]:
    return tuple({c.name: c for p in pairs for c in (p.left, p.right)}.values())


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)


def _panorama_deep360(images: dict[str, np.ndarray], layout: FusionLayout) -> np.ndarray:
    """Each camera's colors in the Cassini grid, from the pair image of it whose pair frame is closest to the
    grid's (smallest rotation), turned into the grid frame.

    For Deep360 that is pair 12 for cameras 1 and 2 and pair 34 (the same rectifying rotation as 12) for
    cameras 3 and 4: ``12_rgb1, 12_rgb2, 34_rgb1, 34_rgb2`` as they are, the images MCPDepth's and MODE's
    fusion loaders take, with no resampling.
    """
    out = []
    rg = layout.rotation_to_grid if layout.rotation_to_grid is not None else np.eye(3)
    ref = np.asarray(layout.reference.rotation)
    for cam in layout.cameras:
        def grid_to_image(p):  # grid rays -> reference camera -> rig -> the pair frame of the image
            return np.asarray(p.rotation).T @ ref @ rg.T

        def angle(p):
            return float(np.arccos(np.clip((np.trace(grid_to_image(p)) - 1) / 2, -1, 1)))

        candidates = [(p, s) for p in layout.pairs for s, c in (("left", p.left), ("right", p.right))
                      if c.name == cam.name]
        pair, side = min(candidates, key=lambda ps: angle(ps[0]))  # the first of equals: dataset order
        img = images[f"{pair.name}:{side}"]
        src = Cassini(img.shape[0], img.shape[1])
        rot = grid_to_image(pair)
        if src == layout.grid and np.allclose(rot, np.eye(3), atol=1e-9):
            out.append(np.asarray(img))  # already in the grid's frame (its origin offset is ignored)
        else:
            out.append(remap(img, build_map(src, layout.grid, rotation=rot)))
    return np.stack(out).transpose(0, 3, 1, 2)


def stereo_weights(cfg: TrainConfig) -> str:
    """``model.stereo_weights``, the stage-1 network the cache runs; an InputError when it is not set."""
    if not cfg.model.stereo_weights:
        raise InputError("model.stereo_weights is not set (the stage-1 weights, or model.matcher=sgbm)")
    return cfg.model.stereo_weights


class Matcher:
    """Stage-1 predictions for the cache: a trained stereo network or SGBM; ``(disp, conf)`` ``(H, W)`` each."""

    def __init__(self, cfg: TrainConfig, device: torch.device):
        self.device, self.max_disp = device, cfg.model.max_disp
        if cfg.model.matcher == "sgbm":
            from ..matching import SGBMMatcher

            self.sgbm, self.net = SGBMMatcher(), None
        else:
            from ..matching.network import NetworkMatcher
            from ..stereo import load_model

            self.sgbm = None
            self.net = NetworkMatcher(load_model(stereo_weights(cfg), device), cfg.model.flip_average)

    @torch.no_grad()
    def __call__(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        l, r = left[None].to(self.device), right[None].to(self.device)
        disp, conf = (self.net if self.net is not None else self.sgbm).match(l, r, self.max_disp)
        return disp[0].float(), conf[0].float()


def _to_uint8(image: torch.Tensor) -> np.ndarray:
    """``(3, H, W)`` float in [0, 1] -> uint8, channels first."""
    return (image.clamp(0, 1) * 255 + 0.5).to(torch.uint8).cpu().numpy()


def build_cache(cfg: TrainConfig, split: str, ctx: DistContext, cache_dir: str | Path) -> Path:
    """Write the fusion inputs of every frame of ``split`` under ``cache_dir/split`` (skipping finished ones)."""
    from ..fusion import panoramas_in_grid, splat_pair

    pairs_ds = make_pair_dataset(_unlimited(cfg.data), split)
    out = Path(cache_dir) / _safe_name(split or "all")
    layout = layout_for(cfg.data.kind, pairs_ds)
    n_pairs = len(layout.pairs)
    n_frames = len(pairs_ds) // n_pairs
    if cfg.data.limit:
        n_frames = min(n_frames, cfg.data.limit)
    todo = [f for f in shard_indices(n_frames, ctx)
            if not (out / f"{_frame_name(pairs_ds, f, n_pairs)}.npz").is_file()]
    matcher = Matcher(cfg, ctx.device) if todo else None
    from ..pairs import pair_projection

    for f in todo:
        ranges, confs, images = [], [], {}
        for k, pair in enumerate(layout.pairs):
            from ..datasets.base import MirroredPair

            frame_k, item_k = pairs_ds.items[f * n_pairs + k]
            if isinstance(item_k, MirroredPair):  # the cache takes items as (frame, pair) in the layout's order
                raise InputError(f"the fusion takes each pair one way, got {item_k.name}", str(frame_k.name))
            s = pairs_ds[f * n_pairs + k]
            proj = pair_projection(s["disp"].shape[0], cfg.data.projection, width=s["disp"].shape[1])
            disp, conf = matcher(s["left"], s["right"])
            rng, c = splat_pair(disp.cpu(), conf.cpu(), pair, proj, layout.reference, layout.grid,
                                layout.rotation_to_grid)
            ranges.append(rng.numpy())
            confs.append(c.numpy())
            if cfg.data.kind == "deep360":
                images[f"{pair.name}:left"] = _cassini_image(pairs_ds, f * n_pairs + k, "rgb1")
                images[f"{pair.name}:right"] = _cassini_image(pairs_ds, f * n_pairs + k, "rgb2")
        frame = pairs_ds.items[f * n_pairs][0]
        if cfg.data.kind == "deep360":
            pano = _panorama_deep360(images, layout)
            gt = np.asarray(read_npy(frame.depth), np.float32) if frame.depth is not None else None
        else:
            pano = np.stack([_to_uint8(panoramas_in_grid(_erp_image(frame, cam), cam, layout.reference, layout.grid,
                                                         layout.rotation_to_grid)) for cam in layout.cameras])
            gt = pairs_ds.read_range(frame.ranges[layout.reference.name], layout.reference.name) \
                if layout.reference.name in frame.ranges else None
        if gt is None:
            raise InputError("fusion needs the reference camera's ground-truth depth", str(frame.name))
        write_npz(out / f"{_frame_name(pairs_ds, f, n_pairs)}.npz", range=np.stack(ranges).astype(np.float32),
                  confidence=np.stack(confs).astype(np.float32), panoramas=pano.astype(np.uint8),
                  gt=np.where(np.isfinite(gt) & (gt > 0), gt, 0).astype(np.float32))
    barrier(ctx)
    return out


def build_pipeline_cache(cfg: TrainConfig, split: str, ctx: DistContext, cache_dir: str | Path) -> Path:
    """The fusion inputs of every native frame of ``split``, made by :func:`mcpdepth.pipeline.predict` (resumable).

    Each frame uses its own ``rig.json``; all must have the first frame's number of cameras and pairs.
    The pipeline runs with its defaults, ``max_disparity = model.max_disp / ERP width``.
    """
    from ..datasets.native import read_range, scan_rig_frames
    from ..datasets.base import read_rgb
    from ..fusion import panoramas_in_grid
    from ..matching.factory import create_matcher
    from ..fusion.precision import relative_precision
    from ..pipeline import PipelineConfig, predict

    items = scan_rig_frames(cfg.data.root, split)
    if cfg.data.limit:
        items = items[: cfg.data.limit]
    out = Path(cache_dir) / _safe_name(split or "all")
    shape = (len(items[0][1].cameras), len(items[0][1].pairs()))
    todo = [i for i in shard_indices(len(items), ctx) if not (out / f"{_safe_name(items[i][0].name)}.npz").is_file()]
    matcher = None
    if todo:
        weights = stereo_weights(cfg) if cfg.model.matcher == "net" else None
        matcher = create_matcher(cfg.model.matcher, weights, str(ctx.device), "fp32", cfg.model.flip_average)
    for i in todo:
        frame, rig = items[i]
        if (len(rig.cameras), len(rig.pairs())) != shape:
            raise InputError(f"frame has {len(rig.cameras)} cameras / {len(rig.pairs())} pairs, the first frame "
                             f"{shape[0]} / {shape[1]}: one fusion network fits one layout", str(frame.name))
        ref = rig.reference_camera
        if ref.name not in frame.ranges:
            raise InputError("fusion needs the reference camera's ground-truth range", str(frame.name))
        images = {c: read_rgb(p) for c, p in frame.images.items()}
        gt = read_range(frame.ranges[ref.name])
        pred = predict(rig, images, matcher, PipelineConfig(max_disparity=cfg.model.max_disp / gt.shape[1]),
                       device=ctx.device)
        ranges = np.stack([p.range for p in pred.pairs]).astype(np.float32)
        precision = relative_precision(torch.from_numpy(ranges), [p.pair for p in pred.pairs], ref, pred.grid)
        pano = np.stack([_to_uint8(panoramas_in_grid(_erp_image(frame, cam), cam, ref, pred.grid)) for cam in rig.cameras])
        write_npz(out / f"{_safe_name(frame.name)}.npz", range=ranges,
                  confidence=np.stack([p.range_confidence for p in pred.pairs]).astype(np.float32),
                  precision=precision.numpy().astype(np.float32), prior=pred.depth.astype(np.float32),
                  prior_confidence=pred.confidence.astype(np.float32), panoramas=pano.astype(np.uint8),
                  gt=np.where(np.isfinite(gt) & (gt > 0), gt, 0).astype(np.float32))
    barrier(ctx)
    return out


def cache_settings(cfg: TrainConfig) -> dict:
    """What the cached inputs depend on besides the frames: the stage-1 matcher, its weights and options."""
    import hashlib

    weights = cfg.model.stereo_weights if cfg.model.matcher == "net" else ""
    digest = hashlib.sha256(Path(weights).read_bytes()).hexdigest() if weights and Path(weights).is_file() else ""
    return {"data_kind": cfg.data.kind, "projection": cfg.data.projection, "matcher": cfg.model.matcher,
            "stereo_weights_sha256": digest, "flip_average": bool(cfg.model.flip_average),
            "max_disp": int(cfg.model.max_disp)}


def check_cache_settings(cfg: TrainConfig, cache_dir: str | Path, ctx: DistContext) -> None:
    """Refuse a cache built with other stage-1 settings (it would silently train on other inputs).

    The settings live in ``cache_dir/settings.json``, written by the first run that uses the folder.
    """
    import json

    path = Path(cache_dir) / "settings.json"
    want = cache_settings(cfg)
    if path.is_file():
        try:
            have = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"unreadable cache settings ({e})", str(path)) from None
        diff = [f"{k} {have.get(k)!r} -> {v!r}" for k, v in want.items() if have.get(k) != v]
        if diff:
            raise InputError("the fusion cache was built with other settings (" + ", ".join(diff)
                             + "): set another model.cache_dir or delete this one", str(path))
    elif ctx.is_main:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(want, indent=1))
        tmp.replace(path)


def build_fusion_cache(cfg: TrainConfig, split: str, ctx: DistContext, cache_dir: str | Path) -> Path:
    """:func:`build_pipeline_cache` for native data (each frame its own rig), else :func:`build_cache`."""
    check_cache_settings(cfg, cache_dir, ctx)
    build = build_pipeline_cache if cfg.data.kind == "native" else build_cache
    return build(cfg, split, ctx, cache_dir)


def _unlimited(data):
    """All of the split, each pair one way (the fusion's frames are the pairs' left views)."""
    from dataclasses import replace

    return replace(data, limit=0, both_directions=False)


def _frame_name(pairs_ds, f: int, n_pairs: int) -> str:
    return _safe_name(pairs_ds.items[f * n_pairs][0].name)


def _cassini_image(pairs_ds, index: int, side: str) -> np.ndarray:
    from ..datasets.base import read_rgb

    frame, code = pairs_ds.items[index]
    return read_rgb(frame.pairs[code][0 if side == "rgb1" else 1])


def _erp_image(frame, cam: Camera) -> torch.Tensor:
    from ..datasets.base import image_tensor, read_rgb

    return image_tensor(read_rgb(frame.images[cam.name]))


class FusionCache(Dataset):
    """The cached fusion inputs of one split: items ``{range, confidence, panoramas, gt, name}`` as tensors."""

    def __init__(self, folder: str | Path):
        self.files = sorted(Path(folder).glob("*.npz"))
        if not self.files:
            raise InputError("no cached fusion inputs", str(folder))

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> dict:
        path = self.files[index]
        with np.load(path, allow_pickle=False) as z:
            item = {"range": torch.from_numpy(z["range"]), "confidence": torch.from_numpy(z["confidence"]),
                    "panoramas": torch.from_numpy(z["panoramas"]).flatten(0, 1).float() / 255.0,
                    "gt": torch.from_numpy(z["gt"]), "name": path.stem}
            for key in SELECT_INPUTS:
                if key in z.files:
                    item[key] = torch.from_numpy(z[key])
        return item


#: the extra cached inputs of the "select" head (:func:`build_pipeline_cache` writes them)
SELECT_INPUTS = ("precision", "prior", "prior_confidence")


def fusion_forward(model: torch.nn.Module, batch: dict) -> torch.Tensor:
    """The fusion network's range ``(B, H, W)`` on a batch of :class:`FusionCache` items."""
    head = getattr(getattr(model, "module", model), "config").head
    if head == "select":
        missing = [k for k in SELECT_INPUTS if k not in batch]
        if missing:
            raise InputError(f"the 'select' fusion head needs {', '.join(missing)} in the cache (native data, "
                             "built by the pipeline); delete the cache folder to rebuild it")
        return model(batch["range"], batch["confidence"], batch["panoramas"], precision=batch["precision"],
                     prior=batch["prior"], prior_confidence=batch["prior_confidence"])
    return model(batch["range"], batch["confidence"], batch["panoramas"])


class FusionTask:
    """The :class:`~mcpdepth.training.loop.Task` of stage 2 (SILog loss, per sample, averaged over the batch)."""

    def __init__(self, cfg: TrainConfig, ctx: DistContext):
        self.cfg, self.ctx = cfg, ctx
        self.cache = Path(cfg.model.cache_dir or Path(cfg.run.out) / "cache")
        self._layout: FusionLayout | None = None

    def layout(self) -> FusionLayout:
        if self._layout is None:
            self._layout = layout_for(self.cfg.data.kind, make_pair_dataset(_unlimited(self.cfg.data),
                                                                            self.cfg.data.train_split))
        return self._layout

    def build_model(self) -> torch.nn.Module:
        from ..fusion import FusionNet, ModeFusionNet

        lay, m = self.layout(), self.cfg.model
        if m.fusion_arch == "mode":  # the paper's network, with the project's ring padding (off only for parity)
            return ModeFusionNet(len(lay.pairs), len(lay.cameras), m.max_depth, tuple(m.fusion_channels),
                                 periodic_axis=lay.periodic_axis,
                                 grid="erp" if isinstance(lay.grid, ERP) else "cassini")
        return FusionNet(len(lay.pairs), len(lay.cameras), m.max_depth, tuple(m.fusion_channels),
                         periodic_axis=lay.periodic_axis, head=m.fusion_head,
                         residual=m.fusion_residual)

    def _cache(self, split: str) -> Path:
        return build_fusion_cache(self.cfg, split, self.ctx, self.cache)

    def train_dataset(self) -> Dataset:
        return FusionCache(self._cache(self.cfg.data.train_split))

    def val_dataset(self) -> Dataset | None:
        if not self.cfg.data.val_split:
            return None
        return FusionCache(self._cache(self.cfg.data.val_split))

    def augment(self, sample: dict, generator: torch.Generator) -> dict:
        """A random roll of every map along the grid's 360° axis (a rotation about it), when ``data.ring_shift``."""
        if not self.cfg.data.ring_shift:
            return sample
        dim = -1 if self.layout().periodic_axis == "u" else -2
        k = int(torch.randint(0, sample["gt"].shape[dim], (1,), generator=generator))
        return {key: torch.roll(v, k, dims=dim) if torch.is_tensor(v) else v for key, v in sample.items()}

    def loss_terms(self, model: torch.nn.Module, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        from ..fusion import log_l1_loss, silog_loss

        loss = log_l1_loss if self.cfg.model.fusion_loss == "log_l1" else silog_loss
        pred = fusion_forward(model, batch).float()
        gt = batch["gt"]
        mask = gt <= self.cfg.model.max_depth
        total = sum(loss(pred[i], gt[i], mask[i]) for i in range(pred.shape[0]))
        return total, torch.tensor(float(pred.shape[0]), device=pred.device)

    @torch.no_grad()
    def validate(self, model: torch.nn.Module, dataset: Dataset, device: torch.device) -> dict[str, float]:
        was = model.training
        model.eval()
        lay = self.layout()
        rows = []
        for i in range(len(dataset)):
            s = dataset[i]
            pred = fusion_forward(model, {k: v[None].to(device) for k, v in s.items() if torch.is_tensor(v)})
            p, t = lay.to_erp(pred[0].float().cpu()), lay.to_erp(s["gt"])
            rows.append(depth_metrics(p, t, max_depth=self.cfg.model.max_depth))
        model.train(was)
        return {k: v for k, v in mean_metrics(rows).items() if k != "n"}

    def export(self, model: torch.nn.Module, out: Path) -> Path | None:
        from ..fusion import save_fusion_net

        return save_fusion_net(model, Path(out) / "fusion.safetensors")
