"""The one training loop both stages share: epochs, DDP, AMP, checkpoints, resume, logging, validation.

A stage is a :class:`Task`: it builds the model and the datasets, turns a batch into a loss *sum* and
the *count* it is normalized by, and validates. The loop normalizes by the count summed over all
processes (``loss = sum * world / global_count``, DDP then averages gradients over the world), so
N processes with the same global batch take the same steps as one process, even where the number of
valid pixels differs between them.

Determinism: the data order of each epoch comes from ``(seed, epoch)`` (:func:`.ddp.epoch_batches`),
per-sample augmentation from ``(seed, epoch, index)``, and the RNG states are checkpointed, so a run
resumed from a checkpoint takes the steps the uninterrupted run takes.
"""

from __future__ import annotations

import bisect
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch
from torch.utils.data import DataLoader, Dataset

from ..errors import InputError
from ..io.atomic import write_text_atomic
from .checkpoint import CONFIG_FILE, Position, latest_checkpoint, restore, save_checkpoint
from .config import TrainConfig, config_to_json
from .ddp import (DistContext, all_reduce_sum, barrier, epoch_batches, local_batch_size, wrap_model)
from .log import RunLog


class Task(Protocol):
    """What a training stage provides to :func:`fit`."""

    def build_model(self) -> torch.nn.Module: ...

    def train_dataset(self) -> Dataset: ...

    def val_dataset(self) -> Dataset | None: ...

    def augment(self, sample: dict, generator: torch.Generator) -> dict:
        """Random augmentation of one training sample, drawing only from ``generator``."""
        ...

    def loss_terms(self, model: torch.nn.Module, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss_sum, count)``: the batch's loss is ``loss_sum / count`` (count is not differentiated)."""
        ...

    def validate(self, model: torch.nn.Module, dataset: Dataset, device: torch.device) -> dict[str, float]: ...

    def export(self, model: torch.nn.Module, out: Path) -> Path | None:
        """Write the final weights in the stage's inference format; returns the path."""
        ...


class _Keyed(Dataset):
    """Dataset indexed by ``(index, epoch)`` keys so augmentation is a pure function of seed, epoch and index."""

    def __init__(self, base: Dataset, task: Task, seed: int):
        self.base, self.task, self.seed = base, task, seed

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, key: tuple[int, int]) -> dict:
        index, epoch = key
        g = torch.Generator().manual_seed(((self.seed * 1_000_003 + epoch) * 10_000_019 + index) % (2**63))
        return self.task.augment(self.base[index], g)


@dataclass
class FitResult:
    position: Position
    out: Path
    weights: Path | None
    history: list[dict[str, float]]


def lr_factor(milestones: list[int], gamma: float):
    """``gamma ** (number of milestones <= epoch)``: the paper's step schedule (x0.1 after epoch 45)."""
    ms = sorted(int(m) for m in milestones)
    return lambda epoch: gamma ** bisect.bisect_right(ms, epoch)


def _set_batchnorm(model: torch.nn.Module, policy: str) -> None:
    if policy == "frozen":
        for m in model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()


def _autocast(cfg: TrainConfig, device: torch.device):
    if device.type == "cuda" and cfg.run.amp:
        return torch.autocast("cuda", dtype=torch.float16)
    if device.type == "cpu" and cfg.run.cpu_bf16:
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return torch.autocast(device.type, enabled=False)


def _to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch


def _progress(iterable, total: int, enabled: bool, desc: str):
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, dynamic_ncols=True, leave=False)


def fit(cfg: TrainConfig, task: Task, ctx: DistContext, resume: bool = False) -> FitResult:
    """Train ``task`` as ``cfg`` says, in this process (one of ``ctx.world_size``); returns where it stopped.

    With ``resume`` the run continues from ``<run.out>/checkpoints/latest`` (InputError when there is none).
    """
    out = Path(cfg.run.out)
    torch.manual_seed(cfg.run.seed)  # same initial weights in every process (DDP broadcasts them anyway)
    model = wrap_model(task.build_model(), ctx, cfg.run.batchnorm)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=cfg.optim.lr, betas=tuple(cfg.optim.betas),
                                 eps=cfg.optim.eps, weight_decay=cfg.optim.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor(cfg.optim.milestones, cfg.optim.gamma))
    scaler = torch.amp.GradScaler("cuda", enabled=ctx.device.type == "cuda" and cfg.run.amp)
    pos = Position()
    if resume:
        folder = latest_checkpoint(out)
        if folder is None:
            raise InputError("--resume: no checkpoint to resume from", str(out / "checkpoints"))
        pos, _ = restore(folder, model, optimizer, scheduler, scaler, ctx.device)
    config_json = config_to_json(cfg)
    if ctx.is_main:
        write_text_atomic(out / CONFIG_FILE, config_json)
    log = RunLog(out, enabled=ctx.is_main, tensorboard=cfg.run.tensorboard,
                 resume_step=pos.global_step if resume else None)
    train_set = _Keyed(task.train_dataset(), task, cfg.run.seed)
    val_set = task.val_dataset() if cfg.run.val_every > 0 else None
    local_batch_size(cfg.optim.batch_size, ctx)
    n_batches = len(train_set) // cfg.optim.batch_size
    if n_batches == 0:
        raise InputError(f"the training set has {len(train_set)} items, fewer than one batch of "
                         f"{cfg.optim.batch_size}", cfg.data.root or None)
    history: list[dict[str, float]] = []

    def checkpoint() -> None:
        if ctx.is_main:
            save_checkpoint(out, model, optimizer, scheduler, pos, config_json, scaler)
        barrier(ctx)

    stop = False
    for epoch in range(pos.epoch, cfg.optim.epochs):
        batches = epoch_batches(len(train_set), cfg.optim.batch_size, epoch, cfg.run.seed, ctx.rank, ctx.world_size)
        keyed = [[(i, epoch) for i in b] for b in batches[pos.step_in_epoch:]]
        loader = DataLoader(train_set, batch_sampler=keyed, num_workers=cfg.data.workers,
                            pin_memory=ctx.device.type == "cuda", persistent_workers=False)
        model.train()
        _set_batchnorm(model, cfg.run.batchnorm)
        t0, running, n_run = time.perf_counter(), 0.0, 0
        bar = _progress(loader, len(keyed), ctx.is_main and cfg.run.progress, f"epoch {epoch + 1}/{cfg.optim.epochs}")
        for batch in bar:
            batch = _to_device(batch, ctx.device)
            with _autocast(cfg, ctx.device):
                loss_sum, count = task.loss_terms(model, batch)
            total = all_reduce_sum(count.detach().float().reshape(1), ctx).clamp_min(1.0)
            loss = loss_sum.float() * ctx.world_size / total[0]
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            if cfg.optim.grad_clip > 0:
                scaler.unscale_(optimizer)
                torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
            scaler.step(optimizer)
            scaler.update()
            pos.step_in_epoch += 1
            pos.global_step += 1
            value = float(all_reduce_sum(loss.detach().reshape(1), ctx)[0]) / ctx.world_size
            running, n_run = running + value, n_run + 1
            if hasattr(bar, "set_postfix"):
                bar.set_postfix(loss=f"{value:.4f}", lr=f"{optimizer.param_groups[0]['lr']:.2e}")
            if pos.global_step % max(cfg.run.log_every, 1) == 0:
                log.log("train", epoch, pos.global_step, {"loss": running / n_run,
                                                           "lr": optimizer.param_groups[0]["lr"]})
                running, n_run = 0.0, 0
            if cfg.run.kill_after_steps and pos.global_step >= cfg.run.kill_after_steps:
                os.kill(os.getpid(), signal.SIGKILL)  # fault injection: die without a checkpoint
            if cfg.run.max_steps and pos.global_step >= cfg.run.max_steps:
                stop = True
                break
            if cfg.run.checkpoint_every and pos.global_step % cfg.run.checkpoint_every == 0:
                checkpoint()
        if stop and pos.step_in_epoch < n_batches:
            checkpoint()
            break
        scheduler.step()
        pos = Position(epoch + 1, 0, pos.global_step)
        record: dict[str, float] = {"epoch": epoch, "seconds": time.perf_counter() - t0}
        if val_set is not None and (epoch + 1) % cfg.run.val_every == 0:
            if ctx.is_main:
                module = model.module if hasattr(model, "module") else model
                metrics = task.validate(module, val_set, ctx.device)
                log.log("val", epoch, pos.global_step, metrics)
                record.update(metrics)
            barrier(ctx)
        history.append(record)
        checkpoint()
        log.plot()
        if stop:
            break
    weights = None
    if ctx.is_main:
        log.plot()
        module = model.module if hasattr(model, "module") else model
        weights = task.export(module, out)
    log.close()
    barrier(ctx)
    return FitResult(position=pos, out=out, weights=weights, history=history)
