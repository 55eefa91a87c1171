"""Shared test helpers."""

import os

# OpenMP threads that spin while they wait stall everything when the CPU is shared or oversubscribed (the
# 2-core test machine runs several jobs): tests/test_cli_predict.py took 121 s with spinning threads and 38 s
# with passive ones (both 2 threads, load 4, issue 23 item 9). Set before torch loads; a value of yours is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

from mcpdepth.stereo import create_model  # noqa: E402


def calibrated_stereo(name="mcp-lite", batch=2, height=64, width=48, shift=3, max_disparity=32, **kw):
    """A seeded stereo model in eval mode whose BatchNorm statistics come from one shifted random pair.

    Returns ``(model, left, right)``: ``left`` is ``(batch, 3, height, width)`` noise and ``right`` the
    same rolled ``shift`` columns left (a constant disparity), so outputs are not those of raw init.
    """
    torch.manual_seed(0)
    model = create_model(name, max_disparity=max_disparity, **kw)
    g = torch.Generator().manual_seed(0)
    left = torch.rand(batch, 3, height, width, generator=g)
    right = torch.roll(left, -shift, dims=3)
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.momentum = None  # cumulative average: the statistics of this one batch
    with torch.no_grad():
        model.train()(left, right)
    return model.eval(), left, right


def _native_bf16() -> bool:
    from mcpdepth.cpu import bf16_convolution_native

    return bf16_convolution_native()


#: for tests of oneDNN's bf16 kernels themselves; the bf16 numerics are tested on every CPU (reference kernels)
requires_native_bf16 = __import__("pytest").mark.skipif(
    not _native_bf16(), reason="this CPU's oneDNN has no bf16 convolution (needs AVX512-BF16/AMX, AVX-NE-CONVERT "
                               "or AVX-512 BW/VL/DQ)")
