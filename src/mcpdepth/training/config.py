"""Training configuration: typed sections with the paper's defaults, a JSON file, and ``key=value`` overrides.

``mcpdepth train stereo|fusion --config FILE a.b=value ...`` resolves the configuration in three layers:
the stage's defaults (:func:`default_config`), the JSON file, then the overrides (values parsed as JSON
when they can be, else kept as strings). The resolved configuration is saved beside every checkpoint
(:func:`config_to_json`), and :func:`config_from_dict` reads it back, so a run is reproducible from its folder.

Paper defaults (stage 1): Adam, lr 1e-3, x0.1 after epoch 45, 55 epochs, batch 4 (global, over all
processes), loss 0.5/0.7/1.0 x smooth-L1 on the three hourglass outputs. Stage 2: lr 1e-4, 150 epochs,
SILog loss. Epoch numbers in ``milestones`` count from 0: ``[45]`` means epochs 45.. run at lr x gamma.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ..errors import InputError

Stage = Literal["stereo", "fusion"]
STAGES: tuple[str, ...] = ("stereo", "fusion")


@dataclass
class DataConfig:
    """Which dataset, where, and how much of it."""

    #: deep360 | 3d60 | sd360 | native
    kind: str = "deep360"
    root: str = ""
    train_split: str = "training"
    val_split: str = "validation"
    #: pair images the stereo net sees: cylindrical (the paper) or cassini
    projection: str = "cylindrical"
    #: keep only the first N items of each split (0 = all); for smoke runs and tests
    limit: int = 0
    #: DataLoader worker processes per training process
    workers: int = 2
    #: random horizontal shift of both views along the 360° axis (rows); a pure rotation about the baseline
    ring_shift: bool = False
    #: Deep360: read the soiled images (``rgb_soiled/``) instead of ``rgb/``
    soiled: bool = False
    #: 3D60 / native, stage 1: also each pair the other way round, both images mirrored (the reference's 3D60
    #: training); the fusion always uses the pairs one way
    both_directions: bool = False


@dataclass
class ModelConfig:
    #: stage 1: a name of mcpdepth.stereo's registry ("mcp", "mcp-lite", ...)
    name: str = "mcp"
    #: maximum disparity in pixels of the pair images (272 for Deep360 cylindrical, 192 Cassini, 256 3D60)
    max_disp: int = 272
    #: stage 1: StereoConfig fields overriding the registry entry, e.g. {"attention": false}
    options: dict = field(default_factory=dict)
    #: stage 1: PSMNet checkpoint (.tar/.pth) or project safetensors to start from; empty = from scratch
    pretrained: str = ""
    #: stage 2: maximum depth in meters (sigmoid x max_depth); Deep360 1000, 3D60 20
    max_depth: float = 1000.0
    #: stage 2: the stereo model whose predictions feed fusion ("" with matcher="sgbm" for the classical one)
    stereo_weights: str = ""
    #: stage 2: where the cache of per-pair aligned range + confidence lives ("" = <run.out>/cache)
    cache_dir: str = ""
    #: stage 2: "net" (stereo_weights) or "sgbm"
    matcher: str = "net"
    #: stage 2: the net also matches each pair mirrored and averages (predict's --flip-average)
    flip_average: bool = False
    #: stage 2: the fusion network's head, "range" (the paper's sigmoid x max_depth) or "select" (weights over
    #: the pairs' candidates and the classical fusion; see mcpdepth.fusion.network)
    fusion_head: str = "range"
    #: stage 2: "unet" (the project's network, fusion/network.py, with ``fusion_head``) or "mode" (the paper's
    #: own MODE ModeFusion, fusion/mode.py: four channel counts, each twice the one before; range head)
    fusion_arch: str = "unet"
    #: stage 2: channels of the fusion network's scales
    fusion_channels: list[int] = field(default_factory=lambda: [32, 64, 128, 256])
    #: stage 2: "silog" (the paper's, MODE's) or "log_l1" (mean |log pred - log gt|, what AbsRel measures)
    fusion_loss: str = "silog"
    #: stage 2, select head: bound of its log-range correction (the output stays within exp(+-this) of the candidates)
    fusion_residual: float = 0.2


@dataclass
class OptimConfig:
    lr: float = 1e-3
    milestones: list[int] = field(default_factory=lambda: [45])
    gamma: float = 0.1
    epochs: int = 55
    #: global batch (summed over all processes); must be divisible by the world size
    batch_size: int = 4
    weight_decay: float = 0.0
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    #: Adam's epsilon; gradients far below it (e.g. of a bias ahead of a softmax, which is exactly 0 in
    #: exact arithmetic) then stay small updates instead of being normalized into +-lr steps
    eps: float = 1e-8
    #: stage 1: weights of the smooth-L1 losses of the three hourglass outputs
    loss_weights: list[float] = field(default_factory=lambda: [0.5, 0.7, 1.0])
    #: stage 1, IGEV-Stereo models: the sequence loss's decay (the official 0.9; see training.stereo.sequence_loss_terms)
    loss_gamma: float = 0.9
    #: stage 1: > 0 weighs each pixel's smooth-L1 by ``floor / max(gt, floor)`` (px): a disparity error then
    #: counts as the relative range error it causes (``|dr| / r = |dd| / d``), capped at ``floor``; 0 = PSMNet's
    #: plain loss, where far points (disparities of a pixel or less) hardly count
    relative_loss_floor: float = 0.0
    #: clip the global gradient norm (0 = off)
    grad_clip: float = 0.0


@dataclass
class RunConfig:
    out: str = "runs/train"
    seed: int = 0
    #: auto | cpu | cuda | cuda:N (under torchrun each process takes cuda:LOCAL_RANK)
    device: str = "auto"
    #: mixed precision on CUDA (float16 autocast + GradScaler)
    amp: bool = True
    #: bfloat16 autocast on CPU
    cpu_bf16: bool = False
    #: checkpoint every N optimizer steps (0 = at the end of every epoch only)
    checkpoint_every: int = 0
    #: stop after N optimizer steps in total (0 = run all epochs); a checkpoint is written when stopping
    max_steps: int = 0
    #: fault injection for tests: SIGKILL this process after N steps, without a checkpoint (0 = off)
    kill_after_steps: int = 0
    #: validate every N epochs (0 = never)
    val_every: int = 1
    #: log a CSV row every N steps
    log_every: int = 10
    tensorboard: bool = True
    progress: bool = True
    #: BatchNorm: "train" (batch statistics), "frozen" (running statistics; identical under any world
    #: size) or "sync" (SyncBatchNorm across processes; CUDA only)
    batchnorm: str = "train"


@dataclass
class TrainConfig:
    stage: str = "stereo"
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)


def default_config(stage: str) -> TrainConfig:
    """The paper's defaults for ``stage`` ("stereo" or "fusion")."""
    if stage not in STAGES:
        raise InputError(f"unknown training stage {stage!r} (known: {', '.join(STAGES)})")
    cfg = TrainConfig(stage=stage)
    if stage == "fusion":
        cfg.optim = OptimConfig(lr=1e-4, milestones=[], epochs=150)
        cfg.run.out = "runs/fusion"
    else:
        cfg.run.out = "runs/stereo"
    return cfg


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def config_to_json(cfg: TrainConfig) -> str:
    return json.dumps(config_to_dict(cfg), indent=2, sort_keys=True)


def _merge(obj: Any, data: dict, where: str | None, prefix: str = "") -> None:
    """Set ``data``'s keys on the dataclass ``obj`` recursively; unknown keys and wrong types raise InputError."""
    if not isinstance(data, dict):
        raise InputError(f"{prefix.rstrip('.') or 'config'} must be an object", where)
    names = {f.name: f for f in dataclasses.fields(obj)}
    for key, value in data.items():
        if key not in names:
            raise InputError(f"unknown config key {prefix}{key!r} (known: {', '.join(names)})", where)
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            _merge(current, value, where, f"{prefix}{key}.")
            continue
        value = _coerce(value, current, f"{prefix}{key}", where)
        if isinstance(current, dict):  # e.g. model.options: keys are set one by one, the others kept
            value = _merged_dict(current, value)
        setattr(obj, key, value)


def _merged_dict(current: dict, value: dict) -> dict:
    """``current`` with ``value``'s keys set, nested objects merged the same way (a new dict)."""
    out = dict(current)
    for k, v in value.items():
        out[k] = _merged_dict(out[k], v) if isinstance(out.get(k), dict) and isinstance(v, dict) else v
    return out


def _coerce(value: Any, current: Any, name: str, where: str | None) -> Any:
    """Check ``value`` against the type of the default ``current`` (ints are accepted for floats)."""
    if isinstance(current, bool):
        ok = isinstance(value, bool)
    elif isinstance(current, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(current, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(current, list):
        ok = isinstance(value, list)
    elif isinstance(current, dict):
        ok = isinstance(value, dict)
    else:
        ok = isinstance(value, str)
    if not ok:
        raise InputError(f"config key {name!r} must be a {type(current).__name__}, got {value!r}", where)
    return value


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"optim.lr=1e-4"`` -> (["optim", "lr"], 1e-4); the value is JSON when it parses, else the raw string."""
    if "=" not in text:
        raise InputError(f"override {text!r} must look like key=value (e.g. optim.lr=1e-4)")
    key, raw = text.split("=", 1)
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip().split("."), value


def config_from_dict(data: dict, stage: str | None = None, where: str | None = None) -> TrainConfig:
    """A config from a (possibly partial) dict over the defaults of ``stage`` (default: ``data["stage"]``)."""
    if not isinstance(data, dict):
        raise InputError("a training config must be a JSON object", where)
    stage = stage or data.get("stage", "stereo")
    if data.get("stage", stage) != stage:
        raise InputError(f"config is for stage {data['stage']!r}, not {stage!r}", where)
    cfg = default_config(stage)
    _merge(cfg, {k: v for k, v in data.items() if k != "stage"}, where)
    return cfg


def load_config(stage: str, path: str | Path | None = None, overrides: list[str] | None = None) -> TrainConfig:
    """Stage defaults, then the JSON file ``path`` (optional), then ``key=value`` overrides."""
    data: dict = {}
    where = str(path) if path else None
    if path is not None:
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise InputError("config file not found", where) from None
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(f"cannot read config file ({e.__class__.__name__})", where) from None
        except json.JSONDecodeError as e:
            raise InputError(f"not valid JSON (line {e.lineno}: {e.msg})", where) from None
    cfg = config_from_dict(data, stage, where)
    for text in overrides or []:
        keys, value = parse_override(text)
        nested: Any = value
        for k in reversed(keys):
            nested = {k: nested}
        _merge(cfg, nested, f"override {text!r}")
    validate_config(cfg)
    return cfg


def validate_config(cfg: TrainConfig) -> None:
    """Reject values no run can use, naming the key."""
    checks = [
        (cfg.optim.batch_size >= 1, "optim.batch_size must be >= 1"),
        (cfg.optim.epochs >= 1, "optim.epochs must be >= 1"),
        (cfg.optim.lr > 0, "optim.lr must be > 0"),
        (len(cfg.optim.loss_weights) == 3 or cfg.stage != "stereo", "optim.loss_weights needs 3 weights"),
        (cfg.model.max_disp > 0, "model.max_disp must be > 0"),
        (cfg.optim.relative_loss_floor >= 0, "optim.relative_loss_floor must be >= 0"),
        (0 < cfg.optim.loss_gamma <= 1, "optim.loss_gamma must be in (0, 1]"),
        (cfg.run.batchnorm in ("train", "frozen", "sync"), "run.batchnorm must be train, frozen or sync"),
        (cfg.data.projection in ("cylindrical", "cassini"), "data.projection must be cylindrical or cassini"),
        (cfg.model.matcher in ("net", "sgbm"), "model.matcher must be net or sgbm"),
        (cfg.model.fusion_head in ("range", "select"), "model.fusion_head must be range or select"),
        (cfg.model.fusion_arch in ("unet", "mode"), "model.fusion_arch must be unet or mode"),
        (cfg.model.fusion_arch != "mode" or (cfg.model.fusion_head == "range" and len(cfg.model.fusion_channels) == 4
                                             and all(int(b) == 2 * int(a) for a, b in
                                                     zip(cfg.model.fusion_channels, cfg.model.fusion_channels[1:]))),
         "model.fusion_arch=mode needs model.fusion_head=range and four fusion_channels, each twice the one before"),
        (cfg.model.fusion_loss in ("silog", "log_l1"), "model.fusion_loss must be silog or log_l1"),
        (cfg.model.fusion_residual >= 0, "model.fusion_residual must be >= 0"),
        (not cfg.model.flip_average or cfg.model.matcher == "net", "model.flip_average needs model.matcher=net"),
        (len(cfg.model.fusion_channels) >= 2 and all(int(c) > 0 for c in cfg.model.fusion_channels),
         "model.fusion_channels needs >= 2 positive channel counts"),
    ]
    for ok, message in checks:
        if not ok:
            raise InputError(message)
