"""What this CPU can do, asked of the libraries (never guessed from the vendor's name).

The one capability the project branches on is a native bf16 convolution: oneDNN runs bf16 convolutions
only where the CPU has AVX512-BF16/AMX or AVX-NE-CONVERT (or at least AVX-512 BW/VL/DQ); elsewhere (e.g.
an AVX2-only AMD EPYC) ``torch.ops.mkldnn._convolution_pointwise`` raises. :func:`bf16_convolution_native`
probes it once, on tiny 2D and 3D inputs, and caches the answer for the process.
"""

from __future__ import annotations

import functools
import os
import platform
from pathlib import Path

import torch

#: the network precisions a user can ask for; ``auto`` picks per device (:func:`resolve_precision`)
USER_PRECISIONS = ("auto", "fp32", "bf16")


@functools.lru_cache(maxsize=None)
def bf16_convolution_native() -> bool:
    """True when oneDNN runs bf16 2D and 3D convolutions on this CPU (a one-time probe, cached)."""
    if not torch.backends.mkldnn.is_available():
        return False
    try:
        with torch.no_grad():
            for dims in (2, 3):
                x = torch.ones((1, 8) + (4,) * dims, dtype=torch.bfloat16)
                w = torch.ones((8, 8) + (3,) * dims, dtype=torch.bfloat16)
                torch.ops.mkldnn._convolution_pointwise(x, w, None, [1] * dims, [1] * dims, [1] * dims, 1,
                                                        "none", [], "")
    except RuntimeError:
        return False
    return True


def cpu_model_name() -> str:
    """The CPU's marketing name as the OS reports it (for logs only; nothing branches on it)."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def cpu_capabilities() -> dict:
    """A JSON-able summary: model name, architecture, torch's vector ISA, bf16 convolution, cores, threads."""
    return {"cpu": cpu_model_name(), "arch": platform.machine(),
            "isa": torch.backends.cpu.get_cpu_capability(),
            "bf16_conv": bf16_convolution_native(),
            "cores": os.cpu_count(), "torch_threads": torch.get_num_threads()}


def describe_cpu() -> str:
    """One line for logs and CI: ``AMD EPYC (x86_64), AVX2, bf16 convolution: no (fp32), 2 cores``."""
    c = cpu_capabilities()
    bf16 = "yes (bf16)" if c["bf16_conv"] else "no (fp32)"
    return f"{c['cpu']} ({c['arch']}), {c['isa']}, native bf16 convolution: {bf16}, {c['cores']} cores"


def resolve_precision(precision: str, device: str | torch.device = "cpu") -> str:
    """``auto`` -> ``bf16`` on a CPU with native bf16 convolutions, else ``fp32``; others pass unchanged.

    Raises ValueError for an unknown name. An explicit ``bf16`` is not checked here (the CLI refuses it on
    a CPU without native bf16; the library then runs PyTorch's slow reference kernels, see ``stereo.ring``).
    """
    if precision not in USER_PRECISIONS:
        raise ValueError(f"precision must be one of {USER_PRECISIONS}, got {precision!r}")
    if precision != "auto":
        return precision
    return "bf16" if torch.device(device).type == "cpu" and bf16_convolution_native() else "fp32"
