"""Checkpoints: atomic folders, a ``latest`` pointer, weights_only state, exact restore of every RNG."""

import random

import numpy as np
import pytest
import torch

from mcpdepth.errors import InputError
from mcpdepth.training.checkpoint import Position, latest_checkpoint, load_state, restore, save_checkpoint


def make():
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4))
    opt = torch.optim.Adam(model.parameters(), lr=0.1)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda e: 0.5 ** e)
    return model, opt, sched


def step(model, opt):
    loss = model(torch.randn(5, 3)).square().mean()
    opt.zero_grad()
    loss.backward()
    opt.step()


def test_round_trip_continues_identically(tmp_path):
    model, opt, sched = make()
    step(model, opt)
    sched.step()
    folder = save_checkpoint(tmp_path, model, opt, sched, Position(1, 2, 7), "{}")
    assert latest_checkpoint(tmp_path) == folder and (folder / "config.json").read_text() == "{}"
    state = torch.load(folder / "state.pt", weights_only=True)  # plain tensors and scalars only
    assert state["global_step"] == 7 and state["step_in_epoch"] == 2
    random.random(), np.random.rand(), step(model, opt)  # what the uninterrupted run does next
    expected = [p.detach().clone() for p in model.parameters()]
    draws = (random.random(), float(np.random.rand()))

    model2, opt2, sched2 = make()
    pos, _ = restore(folder, model2, opt2, sched2)
    assert pos == Position(1, 2, 7) and sched2.last_epoch == 1
    random.random(), np.random.rand(), step(model2, opt2)
    for a, b in zip(expected, model2.parameters()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert (random.random(), float(np.random.rand())) == draws


def test_keeps_the_last_two_and_rejects_pickles(tmp_path):
    model, opt, sched = make()
    for g in (1, 2, 3):
        save_checkpoint(tmp_path, model, opt, sched, Position(0, g, g), "{}")
    names = sorted(p.name for p in (tmp_path / "checkpoints").glob("step_*"))
    assert names == ["step_00000002", "step_00000003"]
    assert latest_checkpoint(tmp_path).name == "step_00000003"
    evil = tmp_path / "evil"
    evil.mkdir()
    torch.save({"obj": object.__new__(Position)}, evil / "state.pt")
    with pytest.raises(InputError, match="cannot load checkpoint state"):
        load_state(evil)
    assert latest_checkpoint(tmp_path / "nothing") is None
