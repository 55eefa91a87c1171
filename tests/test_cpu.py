"""The CPU capability probe answers what the library really does, and ``auto`` precision follows it."""

import pytest
import torch

from mcpdepth import cpu


def _onednn_bf16_raises() -> bool:
    try:
        with torch.no_grad():
            torch.ops.mkldnn._convolution_pointwise(torch.ones(1, 4, 5, 5, 5, dtype=torch.bfloat16),
                                                    torch.ones(4, 4, 3, 3, 3, dtype=torch.bfloat16), None,
                                                    [1, 1, 1], [1, 1, 1], [1, 1, 1], 1, "none", [], "")
    except RuntimeError:
        return True
    return False


def test_probe_agrees_with_a_direct_bf16_convolution():
    # on an AVX2-only CPU the call raises and the probe says no; on AVX-512/AMX both succeed
    assert cpu.bf16_convolution_native() == (torch.backends.mkldnn.is_available() and not _onednn_bf16_raises())


def test_capabilities_are_json_and_name_the_cpu():
    import json

    caps = cpu.cpu_capabilities()
    assert json.loads(json.dumps(caps)) == caps
    assert caps["cpu"] and caps["isa"] == torch.backends.cpu.get_cpu_capability()
    assert ("native bf16 convolution: yes" in cpu.describe_cpu()) == caps["bf16_conv"]


@pytest.mark.parametrize("native, expected", [(True, "bf16"), (False, "fp32")])
def test_auto_precision_follows_the_probe(monkeypatch, native, expected):
    monkeypatch.setattr(cpu, "bf16_convolution_native", lambda: native)
    assert cpu.resolve_precision("auto", "cpu") == expected
    assert cpu.resolve_precision("auto", "cuda") == "fp32"
    assert cpu.resolve_precision("fp32", "cpu") == "fp32" and cpu.resolve_precision("bf16", "cpu") == "bf16"
    with pytest.raises(ValueError, match="fp8"):
        cpu.resolve_precision("fp8")
