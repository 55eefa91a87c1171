"""Deterministic weights and inputs of the stage-1 reference-parity fixture (docs/reference-parity.md).

Shared by ``scripts/make_reference_parity_fixtures.py`` (which runs the reference MCPDepth network on them,
outside this project's code) and ``tests/test_reference_parity_stage1.py`` (which runs this project's
network on them). Both regenerate the same numbers, so the fixture stores the reference's outputs, the key
layout of its state dict and its BatchNorm running statistics (measured by the script on the input: 46 KB),
not the 21 MB of weights.

Every value comes from a counter-based integer hash (SplitMix64 in numpy ``uint64`` arithmetic, exact on
every platform), keyed by the tensor's name and a seed: no RNG stream of torch or numpy is involved, the
values do not depend on the order of the keys, and ``uniform`` returns multiples of 2^-24 (exact in
float32). The scalings below are exact float operations, so the weights are bit-identical everywhere
(:func:`state_digest` checks that).

Run as a script to print the parity figures of another fixture (for instance one made at the reference's
native attention size, 1024 x 256)::

    python tests/reference_parity.py /tmp/stage1_1024x256.npz
"""

from __future__ import annotations

import hashlib
import math
import zlib
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch

FIXTURE_DIR = Path(__file__).resolve().parent / "fixtures" / "reference_parity"
STAGE1_FIXTURE = FIXTURE_DIR / "stage1.npz"

#: scale of the score convolutions (``classif*.2``) relative to variance ``1 / fan_in``
SCORE_GAIN = 3.0
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64's output function on a ``uint64`` array (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + _GOLDEN
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def uniform(stream: str, seed: int, n: int) -> np.ndarray:
    """``n`` pseudo-random float64 values in ``[0, 1)``, multiples of 2^-24, for the named ``stream``.

    Element ``i`` is a hash of ``(crc32(stream), seed, i)``: the same on every machine and numpy version.
    """
    base = _splitmix64(np.array([zlib.crc32(stream.encode()) | (int(seed) << 32)], dtype=np.uint64))[0]
    with np.errstate(over="ignore"):
        z = _splitmix64(np.arange(n, dtype=np.uint64) + base)
    return (z >> np.uint64(40)).astype(np.float64) / float(1 << 24)


def _signed(stream: str, seed: int, shape: Sequence[int]) -> np.ndarray:
    """Values in ``[-1, 1)`` of ``shape`` (float64)."""
    return (2.0 * uniform(stream, seed, math.prod(shape)) - 1.0).reshape(tuple(shape))


def reference_tensor(key: str, shape: Sequence[int], dtype: str, seed: int) -> torch.Tensor:
    """The fixture's formula value of one tensor of the reference network's state dict.

    Rules by the key's ending and the tensor's rank (the reference's layout, ``module.`` prefix removed):

    - ``num_batches_tracked``: 1000 (unused in eval); ``distance_matrix``: the reference's own buffer for a
      ``K x K`` table (``key - query + K - 1``, flattened), K from its length;
    - ``running_mean``: uniform in ``[-0.25, 0.25)``; ``running_var``: uniform in ``[0.5, 2)`` (the fixture
      replaces both by its stored statistics, see :func:`reference_state_dict`);
    - other 1-D ``weight`` (BN scale): uniform in ``[0.5, 1.5)``; 1-D ``bias``: uniform in ``[-0.2, 0.2)``;
    - ``rel_encoding``: uniform with unit variance (the reference initializes it with ``randn``);
    - convolution weights (rank >= 3): uniform with variance ``1 / fan_in``, ``fan_in = prod(shape[1:])``,
      times :data:`SCORE_GAIN` for the last convolution of each ``classif`` (sets how peaked the softmax
      over disparity is).

    Raises:
        ValueError: a key these rules do not cover (the layout has changed).
    """
    shape = tuple(int(s) for s in shape)
    if dtype == "int64":
        if key.endswith("num_batches_tracked"):
            return torch.full(shape, 1000, dtype=torch.int64)
        if key.endswith("distance_matrix"):
            k = math.isqrt(math.prod(shape))
            if k * k != math.prod(shape):
                raise ValueError(f"{key}: {shape} is not a flattened square table")
            idx = np.arange(k)
            return torch.from_numpy((idx[None, :] - idx[:, None] + k - 1).reshape(shape).astype(np.int64))
        raise ValueError(f"no rule for the integer tensor {key}")
    if dtype != "float32":
        raise ValueError(f"no rule for {key} of dtype {dtype}")
    if key.endswith("running_mean"):
        v = 0.25 * _signed(key, seed, shape)
    elif key.endswith("running_var"):
        v = 0.5 + 1.5 * uniform(key, seed, math.prod(shape)).reshape(shape)
    elif len(shape) == 1 and key.endswith("weight"):
        v = 0.5 + uniform(key, seed, math.prod(shape)).reshape(shape)
    elif len(shape) == 1 and key.endswith("bias"):
        v = 0.2 * _signed(key, seed, shape)
    elif key.endswith("rel_encoding"):
        v = math.sqrt(3.0) * _signed(key, seed, shape)
    elif len(shape) >= 3 and key.endswith("weight"):
        gain = SCORE_GAIN if key.startswith("classif") and key.endswith(".2.weight") else 1.0
        v = gain * math.sqrt(3.0 / math.prod(shape[1:])) * _signed(key, seed, shape)
    else:
        raise ValueError(f"no rule for {key} of shape {shape}")
    return torch.from_numpy(v.astype(np.float32))


def bn_stat_keys(layout: Sequence[tuple[str, Sequence[int], str]]) -> list[tuple[str, int]]:
    """``(key, size)`` of every BN ``running_mean`` / ``running_var`` of a layout, in layout order."""
    return [(k, math.prod(s)) for k, s, _ in layout if k.endswith(("running_mean", "running_var"))]


def pack_bn_stats(state: Mapping[str, torch.Tensor], layout: Sequence[tuple[str, Sequence[int], str]]) -> np.ndarray:
    """The BN running statistics of ``state`` as one float32 vector (order of :func:`bn_stat_keys`)."""
    return np.concatenate([state[k].detach().cpu().reshape(-1).numpy().astype(np.float32)
                           for k, _ in bn_stat_keys(layout)])


def reference_state_dict(layout: Sequence[tuple[str, Sequence[int], str]], seed: int,
                         bn_stats: np.ndarray | None = None) -> dict[str, torch.Tensor]:
    """The fixture's reference state dict: ``(key, shape, dtype)`` per entry -> tensors.

    Every tensor from :func:`reference_tensor`, except the BN running statistics when ``bn_stats`` (a vector
    from :func:`pack_bn_stats`) is given: those are taken from it.
    """
    state = {key: reference_tensor(key, shape, dtype, seed) for key, shape, dtype in layout}
    if bn_stats is not None:
        pos = 0
        for key, n in bn_stat_keys(layout):
            state[key] = torch.from_numpy(np.array(bn_stats[pos:pos + n], dtype=np.float32)).view(state[key].shape)
            pos += n
        if pos != len(bn_stats):
            raise ValueError(f"bn_stats holds {len(bn_stats)} values, the layout {pos}")
    return state


def state_digest(state: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 over the sorted keys, shapes, dtypes and raw bytes of a state dict (hex)."""
    h = hashlib.sha256()
    for key in sorted(state):
        t = state[key].detach().cpu().contiguous()
        h.update(f"{key}:{tuple(t.shape)}:{t.dtype}\n".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def stereo_pair(height: int, width: int, seed: int, shift: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The fixture's input pair: RGB in ``[0, 1)`` of shape ``(1, 3, H, W)``, float32.

    ``left`` is hash noise averaged over 2 x 2 blocks (some spatial structure); ``right`` is ``left`` moved
    ``shift`` columns toward column 0 (a constant disparity ``shift``), wrapping around.
    """
    noise = uniform("stereo_pair/left", seed, 3 * height * width).reshape(1, 3, height // 2, 2, width // 2, 2)
    blocks = noise.mean(axis=(3, 5))                                          # (1, 3, H/2, W/2)
    fine = uniform("stereo_pair/detail", seed, 3 * height * width).reshape(1, 3, height, width)
    left = 0.75 * np.repeat(np.repeat(blocks, 2, axis=2), 2, axis=3) + 0.25 * fine
    right = np.roll(left, -int(shift), axis=3)
    return torch.from_numpy(left.astype(np.float32)), torch.from_numpy(right.astype(np.float32))


def layout_to_arrays(layout: Sequence[tuple[str, Sequence[int], str]]) -> dict[str, np.ndarray]:
    """A state-dict layout as plain arrays for ``np.savez`` (keys, dtypes, ranks, concatenated dims)."""
    return {"layout_keys": np.array([k for k, _, _ in layout]),
            "layout_dtypes": np.array([d for _, _, d in layout]),
            "layout_ndim": np.array([len(s) for _, s, _ in layout], dtype=np.int64),
            "layout_dims": np.array([int(n) for _, s, _ in layout for n in s], dtype=np.int64)}


def layout_from_arrays(data: Mapping[str, np.ndarray]) -> list[tuple[str, tuple[int, ...], str]]:
    """Inverse of :func:`layout_to_arrays`."""
    dims, pos, out = data["layout_dims"].tolist(), 0, []
    for key, dtype, nd in zip(data["layout_keys"].tolist(), data["layout_dtypes"].tolist(),
                              data["layout_ndim"].tolist()):
        out.append((str(key), tuple(dims[pos:pos + nd]), str(dtype)))
        pos += nd
    return out


def write_reference_checkpoint(state: Mapping[str, torch.Tensor], path: Path) -> Path:
    """Save ``state`` as the reference's training script does under DataParallel (``module.`` keys)."""
    torch.save({"epoch": 0, "state_dict": {"module." + k: v for k, v in state.items()}}, str(path))
    return path


def load_fixture(path: Path = STAGE1_FIXTURE) -> dict[str, np.ndarray]:
    """The fixture's arrays (``allow_pickle=False``)."""
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def project_outputs(fixture: Mapping[str, np.ndarray], workdir: Path,
                    perturb: Mapping[str, float] | None = None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Run this project's network on the fixture's weights and input, loaded as a user would.

    Writes the regenerated reference state dict to ``workdir/reference.tar``, loads it with
    :func:`mcpdepth.stereo.load_reference_checkpoint` into ``create_model("mcp-deep360",
    attention_wrap=False, circular_padding=False, max_disparity=<fixture>)``, and runs it in eval mode.

    Args:
        perturb: optional ``{project key: factor}`` applied to the loaded tensors (for controls).

    Returns:
        disparity and confidence ``(H, W)`` float32, and the loaded keys.

    Raises:
        AssertionError: the regenerated weights differ from those the fixture was made with.
    """
    from mcpdepth.stereo import create_model, load_reference_checkpoint

    state = reference_state_dict(layout_from_arrays(fixture), int(fixture["seed"]), fixture["bn_stats"])
    digest = state_digest(state)
    assert digest == str(fixture["weights_sha256"]), "regenerated weights differ from the fixture's"
    ckpt = write_reference_checkpoint(state, Path(workdir) / "reference.tar")
    del state
    model = create_model("mcp-deep360", attention_wrap=False, circular_padding=False,
                         max_disparity=int(fixture["max_disp"])).eval()
    loaded = load_reference_checkpoint(model, ckpt)
    if perturb:
        own = model.state_dict()
        with torch.no_grad():
            for key, factor in perturb.items():
                own[key].mul_(factor)
    left, right = stereo_pair(int(fixture["height"]), int(fixture["width"]), int(fixture["seed"]),
                              int(fixture["shift"]))
    with torch.no_grad():
        disp, conf = model(left, right)
    return disp[0].numpy(), conf[0].numpy(), loaded


def parity_figures(fixture: Mapping[str, np.ndarray], disp: np.ndarray, conf: np.ndarray) -> dict[str, float]:
    """Mean / p99 / max |delta disparity| (px) and the confidence comparison.

    The confidence is compared where both round the disparity alike and the three-hypothesis window lies
    inside ``[0, max_disp - 1]``: at the ends the reference's ``grid_sample(padding_mode='border')`` counts
    the end hypothesis twice, this project takes three distinct ones (``confidence_from_probabilities``).
    """
    ref_d = fixture["disparity"].astype(np.float64)
    ref_c = fixture["confidence"].astype(np.float64)
    delta = np.abs(disp.astype(np.float64) - ref_d)
    md = int(fixture["max_disp"])
    rounded = np.round(ref_d)
    inside = (rounded >= 1) & (rounded <= md - 2) & (np.round(disp) == rounded)
    dc = np.abs(conf.astype(np.float64) - ref_c)[inside]
    return {"mean_abs_px": float(delta.mean()), "p99_abs_px": float(np.percentile(delta, 99)),
            "max_abs_px": float(delta.max()), "conf_pixels": int(inside.sum()), "conf_excluded": int((~inside).sum()),
            "conf_mean_abs": float(dc.mean()) if dc.size else float("nan"),
            "conf_max_abs": float(dc.max()) if dc.size else float("nan")}


if __name__ == "__main__":
    import sys
    import tempfile

    fix = load_fixture(Path(sys.argv[1]) if len(sys.argv) > 1 else STAGE1_FIXTURE)
    with tempfile.TemporaryDirectory() as tmp:
        d, c, _ = project_outputs(fix, Path(tmp))
    for name, value in parity_figures(fix, d, c).items():
        print(f"{name}: {value:.3g}" if isinstance(value, float) else f"{name}: {value}")
