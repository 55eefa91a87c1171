"""Checkpoints that survive a kill at any moment, and that load without unpickling.

A checkpoint is a folder ``<out>/checkpoints/step_<global step>/`` holding

- ``model.safetensors``: the model's state dict (the unwrapped module, never ``module.``-prefixed);
- ``state.pt``: optimizer, scheduler, grad scaler, RNG states and the position in the run (epoch,
  step in the epoch, global step) — plain tensors and Python scalars only, so it loads with
  ``torch.load(..., weights_only=True)``;
- ``config.json``: the resolved training configuration.

The folder is written under a temporary name and renamed into place; ``<out>/checkpoints/latest`` (one
line, the folder's name) is replaced atomically afterwards, so ``latest`` always names a complete
checkpoint. Older checkpoints beyond ``keep`` are removed.
"""

from __future__ import annotations

import os
import random
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from ..errors import InputError
from ..io.atomic import atomic_path, write_text_atomic

MODEL_FILE = "model.safetensors"
STATE_FILE = "state.pt"
CONFIG_FILE = "config.json"
LATEST = "latest"


@dataclass
class Position:
    """Where a run is: ``epoch`` (0-based) and ``step_in_epoch`` batches of it done, ``global_step`` in all."""

    epoch: int = 0
    step_in_epoch: int = 0
    global_step: int = 0


def model_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The state dict of ``model`` (unwrapping DDP), as contiguous CPU tensors that share no storage."""
    module = model.module if hasattr(model, "module") else model
    return {k: v.detach().to("cpu", copy=True).contiguous() for k, v in module.state_dict().items()}


def rng_state() -> dict[str, Any]:
    """Python, numpy and torch (CPU and every CUDA device) RNG states, as tensors and scalars."""
    np_state = np.random.get_state()
    py_version, py_internal, py_gauss = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(np_state[1].astype(np.int64)),
        "numpy_pos": int(np_state[2]), "numpy_has_gauss": int(np_state[3]), "numpy_gauss": float(np_state[4]),
        "python": torch.tensor(py_internal, dtype=torch.int64), "python_version": int(py_version),
        "python_gauss": py_gauss,
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(("MT19937", state["numpy_keys"].numpy().astype(np.uint32), state["numpy_pos"],
                         state["numpy_has_gauss"], state["numpy_gauss"]))
    random.setstate((state["python_version"], tuple(int(x) for x in state["python"].tolist()), state["python_gauss"]))
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(out: str | Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    scheduler: Any, position: Position, config_json: str, scaler: Any = None,
                    extra: dict[str, Any] | None = None, keep: int = 2) -> Path:
    """Write a checkpoint folder atomically under ``<out>/checkpoints`` and point ``latest`` at it."""
    root = Path(out) / "checkpoints"
    name = f"step_{position.global_step:08d}"
    final = root / name
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".{name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    state = {
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict() if scheduler is not None else {},
        "scaler": scaler.state_dict() if scaler is not None else {},
        "rng": rng_state(),
        "epoch": position.epoch, "step_in_epoch": position.step_in_epoch, "global_step": position.global_step,
        "extra": extra or {},
    }
    with atomic_path(tmp / MODEL_FILE) as p:
        save_file(model_state(model), str(p), metadata={"format": "pt", "global_step": str(position.global_step)})
    with atomic_path(tmp / STATE_FILE) as p:
        torch.save(state, p)
    write_text_atomic(tmp / CONFIG_FILE, config_json)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    write_text_atomic(root / LATEST, name + "\n")
    _prune(root, keep, protect=name)
    return final


def _prune(root: Path, keep: int, protect: str) -> None:
    done = sorted(p for p in root.glob("step_*") if p.is_dir())
    for p in done[:-keep] if keep > 0 else []:
        if p.name != protect:
            shutil.rmtree(p, ignore_errors=True)


def latest_checkpoint(out: str | Path) -> Path | None:
    """The folder ``latest`` names under ``<out>/checkpoints``, or None when there is none."""
    pointer = Path(out) / "checkpoints" / LATEST
    if not pointer.is_file():
        return None
    folder = pointer.parent / pointer.read_text().strip()
    return folder if (folder / STATE_FILE).is_file() and (folder / MODEL_FILE).is_file() else None


def load_state(folder: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """``state.pt`` of a checkpoint folder, loaded with ``weights_only=True``."""
    path = Path(folder) / STATE_FILE
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise InputError("checkpoint state not found", str(path)) from None
    except Exception as e:  # corrupt file or a disallowed (pickled) object
        raise InputError(f"cannot load checkpoint state ({e.__class__.__name__})", str(path)) from None


def load_model_state(folder_or_file: str | Path, device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """The model tensors of a checkpoint folder (or a ``.safetensors`` file)."""
    path = Path(folder_or_file)
    if path.is_dir():
        path = path / MODEL_FILE
    if not path.is_file():
        raise InputError("model weights not found", str(path))
    try:
        return load_file(str(path), device=str(device))
    except Exception as e:
        raise InputError(f"not a readable safetensors file ({e.__class__.__name__})", str(path)) from None


def restore(folder: str | Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, scheduler: Any,
            scaler: Any = None, device: str | torch.device = "cpu") -> tuple[Position, dict[str, Any]]:
    """Load a checkpoint into the given objects (in place); returns its position and its ``extra`` dict."""
    module = model.module if hasattr(model, "module") else model
    module.load_state_dict(load_model_state(folder, device))
    state = load_state(folder)  # on the CPU: the optimizer moves its state to its parameters' device
    optimizer.load_state_dict(state["optimizer"])
    if scheduler is not None and state["scheduler"]:
        scheduler.load_state_dict(state["scheduler"])
    if scaler is not None and state["scaler"]:
        scaler.load_state_dict(state["scaler"])
    set_rng_state(state["rng"])
    pos = Position(state["epoch"], state["step_in_epoch"], state["global_step"])
    return pos, state.get("extra", {})
