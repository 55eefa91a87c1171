"""`mcpdepth train` as users run it: SIGKILL mid-epoch then --resume (both stages), and 2 gloo processes
(torchrun) vs 1. The killed runs are forked children of this process and the others run in it (on one thread,
as the torchrun workers do): only torchrun needs fresh interpreters (issue 23 item 9).

Both must end with the weights of the uninterrupted single-process run with the same global batch.
Adam's epsilon is raised to 0.1, above the float noise of any gradient: a gradient that is 0 in exact
arithmetic (a bias ahead of a softmax) and comes out as rounding noise then moves its weight by
``lr * noise / eps`` instead of being normalized into a +-lr step (with 1e-4 the two runs' weights differed
by 5 % of the update on an AVX2 CPU, 0.1 % with 0.1); a real gradient still moves its weight by O(lr). BatchNorm runs on running statistics (``run.batchnorm=frozen``): PyTorch has no SyncBatchNorm on the CPU,
and per-process batch statistics would legitimately differ from the single-process ones.
"""

import io
import os
import signal
import subprocess
import sys
import traceback
from contextlib import contextmanager, redirect_stdout
from pathlib import Path

import pytest
import torch

from mcpdepth.cli import main
from mcpdepth.training.checkpoint import load_model_state
from test_datasets_deep360 import write_deep360
from test_training_loop import MICRO

ARGS = ["data.workers=0", "model.name=mcp-lite", "model.max_disp=32", "optim.epochs=1", "optim.batch_size=2",
        "data.limit=4", "data.val_split=", "run.progress=false", "run.device=cpu", "run.batchnorm=frozen",
        "run.checkpoint_every=1", "run.log_every=1", "optim.eps=1e-1", MICRO]


def train(tree, out, *extra, launcher=(sys.executable, "-m", "mcpdepth")):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [*launcher, "train", "stereo", f"data.root={tree}", f"run.out={out}", *ARGS, *extra]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)


@contextmanager
def one_thread():
    """Runs in this process on one thread, as the subprocesses do (OMP_NUM_THREADS=1)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def train_here(*argv: str) -> int:
    """``mcpdepth train ...`` in this process (an interpreter start-up less, issue 23 item 9), on one thread."""
    with one_thread():
        return main(["train", *map(str, argv)])


def train_killed(*argv: str) -> int:
    """``mcpdepth train ...`` in a forked child (a process of its own to kill, without a fresh interpreter's
    start-up); returns the signal that ended it (0 when it exited instead)."""
    with one_thread():
        pid = os.fork()
        if pid == 0:  # the child: run.kill_after_steps must SIGKILL it mid-run
            try:
                main(["train", *map(str, argv)])
            except BaseException:
                traceback.print_exc()
            finally:
                os._exit(3)
    _, status = os.waitpid(pid, 0)
    return os.WTERMSIG(status) if os.WIFSIGNALED(status) else 0


def final_weights(out: Path) -> dict:
    return load_model_state(out / "stereo.safetensors")


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    tree = write_deep360(tmp_path_factory.mktemp("deep360"), splits=(("training", 1),))
    out = tmp_path_factory.mktemp("baseline")
    printed = io.StringIO()
    with redirect_stdout(printed):
        assert train_here("stereo", f"data.root={tree}", f"run.out={out}", *ARGS) == 0
    assert "trained stereo: epoch 1, step 2" in printed.getvalue()
    return tree, final_weights(out), out


def assert_same(a: dict, b: dict, atol: float) -> None:
    assert a.keys() == b.keys()
    for k in a:
        err = (a[k].float() - b[k].float()).abs().max().item() if a[k].numel() else 0.0
        assert err <= atol, f"{k}: max |difference| {err:.3g} > {atol}"


def test_sigkill_mid_epoch_then_resume(baseline, tmp_path):
    tree, expected, _ = baseline
    run = ["stereo", f"data.root={tree}", f"run.out={tmp_path}", *ARGS]
    assert train_killed(*run, "run.kill_after_steps=2") == signal.SIGKILL  # after step 2, never checkpointed
    assert (tmp_path / "checkpoints" / "latest").read_text().strip() == "step_00000001"
    assert not (tmp_path / "stereo.safetensors").exists()
    assert train_here(*run, "--resume") == 0
    assert_same(final_weights(tmp_path), expected, atol=0)


def test_two_gloo_processes_match_one(baseline, tmp_path):
    tree, expected, baseline_out = baseline
    # --standalone: torchrun takes a free port itself (a port picked here could be taken before it binds)
    launcher = (sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                "-m", "mcpdepth")
    r = train(tree, tmp_path, launcher=launcher)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.count("trained stereo") == 1  # only rank 0 reports
    losses = lambda p: [float(r.split(",")[-1]) for r in (p / "log.csv").read_text().splitlines() if ",loss," in r]  # noqa: E731
    (first, second), (first_1, second_1) = losses(tmp_path), losses(baseline_out)
    # step 1 runs identical weights on the same two samples; only the order of float32 sums differs (the
    # batch of 2 vs two of 1, the all-reduce): a random-walk rounding error of eps32 * sqrt(n) over the
    # n ~ 1e4 terms of the loss's sums is ~1e-5 of the loss
    eps32 = torch.finfo(torch.float32).eps
    assert first == pytest.approx(first_1, rel=eps32 * 1e2)
    # step 2 runs weights that differ by that noise after Adam's normalization (checked below). A wrong
    # shard or average would change the step itself, i.e. move the loss by the order of |L2 - L1|; float
    # noise moves it by the weights' relative difference (below) times that
    assert abs(second - second_1) < 0.01 * abs(second_1 - first_1)
    # weights: the training update agrees to 3 % of its norm. Float noise in the gradients moves a weight by
    # lr * noise / eps (eps = 0.1 is far above the noise): below 1 % with AVX2, 1.004 % on an AVX-512 Zen 5
    # (its kernels sum in another order); a gradient averaged wrongly (x2, x1/2) or taken from the wrong shard
    # changes every real update by O(lr), tens of percent of the update's norm
    from mcpdepth.stereo import MCPStereo, load_model

    model_a, model_b = load_model(baseline_out / "stereo.safetensors"), load_model(tmp_path / "stereo.safetensors")
    torch.manual_seed(0)  # run.seed: the loop's initial weights
    init = MCPStereo(model_a.config).state_dict()
    keys = [k for k, v in init.items() if v.is_floating_point() and "running" not in k]
    flat = lambda d: torch.cat([d[k].flatten().float() for k in keys])  # noqa: E731
    wa, wb, w0 = flat(expected), flat(final_weights(tmp_path)), flat(init)
    assert (wa - w0).norm() > 0.01 and (wa - wb).norm() < 0.03 * (wa - w0).norm()
    # and the two trained models compute the same disparities: relative to the training's own change, as the
    # weights above
    from mcpdepth.datasets.deep360 import Deep360Pairs

    s = Deep360Pairs(tree, "training")[0]
    model_0 = MCPStereo(model_a.config)
    model_0.load_state_dict(init)
    with torch.no_grad():
        da, db, d0 = (m.eval()(s["left"][None], s["right"][None])[0] for m in (model_a, model_b, model_0))
    # within 3 % of what the two steps changed them by (0.8 % on the AVX-512 Zen 5; 1.7 % of the disparities)
    assert da.std() > 0 and (da - db).abs().mean() < 0.03 * (da - d0).abs().mean()


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    # in-process: two interpreter start-ups less (issue 23, item 9)
    assert main(["train", "stereo", "optim.lr=oops"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "optim.lr" in err and "Traceback" not in err
    assert main(["train", "stereo", f"run.out={tmp_path}", "--resume", f"data.root={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err and "Traceback" not in err


def test_overrides_may_follow_options(capsys):
    assert main(["train", "stereo", "--print-config", "optim.lr=0.0007"]) == 0
    assert "0.0007" in capsys.readouterr().out


#: stage 2 on SGBM's cache of a 2-frame Deep360 tree: 2 steps of one frame, a checkpoint after each
FUSION_ARGS = ["data.workers=0", "data.limit=2", "data.val_split=", "model.matcher=sgbm", "model.max_disp=16",
               "model.fusion_channels=[4,8]", "optim.epochs=1", "optim.batch_size=1", "run.progress=false",
               "run.device=cpu", "run.checkpoint_every=1", "run.log_every=1"]


def test_fusion_stage_sigkill_mid_epoch_then_resume(tmp_path, monkeypatch):
    """Stage 2 killed after step 2 of 2 (its checkpoint never written), then ``--resume``: the weights of the
    uninterrupted run, bit for bit. The runs share one cache (the cache step's own resume is tested in
    test_training_loop).

    Control, in the test: the same resume with a restore that leaves Adam's moments fresh (as a checkpoint
    without the optimizer would) must end elsewhere: it did, by up to 3.3e-4 in some weight (0 for the real one).
    """
    import shutil

    import mcpdepth.training.loop as loop

    tree = write_deep360(tmp_path / "deep360", splits=(("training", 2),))
    common = [f"data.root={tree}", f"model.cache_dir={tmp_path / 'cache'}", *FUSION_ARGS]
    assert train_here("fusion", f"run.out={tmp_path / 'full'}", *common) == 0
    run = ["fusion", f"run.out={tmp_path / 'part'}", *common]
    assert train_killed(*run, "run.kill_after_steps=2") == signal.SIGKILL
    assert (tmp_path / "part" / "checkpoints" / "latest").read_text().strip() == "step_00000001"
    assert not (tmp_path / "part" / "fusion.safetensors").exists()
    shutil.copytree(tmp_path / "part", tmp_path / "control")
    assert train_here(*run, "--resume") == 0
    expected = load_model_state(tmp_path / "full" / "fusion.safetensors")
    assert_same(load_model_state(tmp_path / "part" / "fusion.safetensors"), expected, atol=0)

    real_restore = loop.restore

    def restore_without_optimizer(folder, model, optimizer, *rest):
        fresh = torch.optim.Adam([torch.nn.Parameter(p.detach().clone()) for g in optimizer.param_groups
                                  for p in g["params"]], lr=optimizer.param_groups[0]["lr"])
        return real_restore(folder, model, fresh, *rest)

    monkeypatch.setattr(loop, "restore", restore_without_optimizer)
    assert train_here("fusion", f"run.out={tmp_path / 'control'}", *common, "--resume") == 0
    with pytest.raises(AssertionError, match="max |difference|"):
        assert_same(load_model_state(tmp_path / "control" / "fusion.safetensors"), expected, atol=0)
