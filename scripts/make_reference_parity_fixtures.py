"""Make the stage-1 parity fixture: the reference MCPDepth network's disparity for fixed weights and input.

Runs the REFERENCE code (Qjizhi/MCPDepth: ``models/mode_disparity.py``, ``models/submodule.py``,
``models/axial_layer.py``; kept outside this repository) on CPU: its ``ModeDisparity(conv='Regular',
out_conf=True)`` with the deterministic weights of ``tests/reference_parity.py`` on that module's fixed input
pair, and writes ``tests/fixtures/reference_parity/stage1.npz``:

- ``disparity`` (H, W) float32 and ``confidence`` (H, W) float16 (the reference's ``out_conf`` map; half
  precision keeps the file under 500 KB);
- ``bn_stats``: every BatchNorm's running mean and variance (11.5 k values), measured by one train-mode
  forward of the reference on the input (four views) before the eval run: statistics that match the
  activations keep the random network well-conditioned (formula statistics make it blow up or go flat);
- the state dict's layout as the reference builds it (keys, shapes, dtypes) and the SHA-256 of the whole
  state dict (formula weights + ``bn_stats``), so the test regenerates exactly these weights;
- size, seed, shift, max_disp, the attention rows used, the reference commits and the SHA-256 of the three
  reference files that ran.

    python scripts/make_reference_parity_fixtures.py --reference-code /path/to/MCPDepth

The reference's attention (``Axial_Layer(kernel_size=256)``) only runs on feature maps of exactly 256 rows
(input height 1024), and PSMNet's pyramid pooling (64 x 64 windows at 1/4) needs 256 input columns. The
default 256 x 256 input therefore runs the reference with its ``height_block`` replaced by the reference's
own ``Axial_Layer`` class built with ``kernel_size=64`` and holding the centre 127 columns of the 511-column
table: the relative-position table is indexed by ``key - query + K - 1``, so for 64 rows this gives exactly
the values the 256-row table gives. ``--height 1024`` runs the reference unchanged (no replacement).

The reference calls ``.cuda()`` in its forward; this script runs it on CPU with ``torch.Tensor.cuda``
returning the tensor itself, and hides CUDA devices (its ``axial_layer.py`` moves modules to CUDA when one is
visible). Inputs are normalized with the ImageNet statistics as the reference's loader
(``transforms.Normalize``) does. See docs/reference-parity.md.
"""

from __future__ import annotations

import os

os.environ["CUDA_VISIBLE_DEVICES"] = ""  # before torch: the reference's axial_layer.py picks CUDA if visible

import argparse  # noqa: E402
import hashlib  # noqa: E402
import importlib  # noqa: E402
import importlib.util  # noqa: E402
import sys  # noqa: E402
import types  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REFERENCE_FILES = ("models/mode_disparity.py", "models/submodule.py", "models/axial_layer.py")
#: commits whose stored versions of REFERENCE_FILES the committed fixture was made from (docs/reference-parity.md)
REFERENCE_COMMITS = {"models/mode_disparity.py": "40a2e98d4378723b4a1bbb138a0dcf8bdf609685",
                     "models/submodule.py": "d9ac264de2b8c8bfe510f0ebbe83c53c015381f3",
                     "models/axial_layer.py": "59447c531f3245d814d726ea274e9bc2e27ee13f"}
#: the reference loader's normalization (PSMNet's get_transform: ToTensor + Normalize)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _parity_helpers() -> types.ModuleType:
    """``tests/reference_parity.py`` imported by path (the generator the test shares)."""
    spec = importlib.util.spec_from_file_location("reference_parity", ROOT / "tests" / "reference_parity.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _import_reference(code: Path) -> types.ModuleType:
    """The reference's ``models.mode_disparity`` from a checkout at ``code``.

    The package's ``__init__.py`` is bypassed (in the reference it imports the fusion network and its
    helpers too); ``models.basic`` (the CUDA spherical convolution, unused by ``conv='Regular'``) is
    replaced by a stub when it cannot be imported.
    """
    models = code / "models"
    missing = [f for f in REFERENCE_FILES if not (code / f).is_file()]
    if missing:
        raise SystemExit(f"{code} lacks {', '.join(missing)} (expected a checkout of Qjizhi/MCPDepth)")
    package = types.ModuleType("models")
    package.__path__ = [str(models)]
    sys.modules["models"] = package
    try:
        importlib.import_module("models.basic")
    except Exception as e:  # noqa: BLE001 - any failure of the CUDA extension's import
        print(f"models.basic not importable ({type(e).__name__}: {e}); using a stub SphereConv")
        stub = types.ModuleType("models.basic")

        class SphereConv:  # noqa: D401 - stand-in
            def __init__(self, *args, **kwargs):
                raise NotImplementedError("SphereConv (CUDA) is not available; use conv='Regular'")

        stub.SphereConv = SphereConv
        sys.modules["models.basic"] = stub
    return importlib.import_module("models.mode_disparity")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _attention_for_rows(model: torch.nn.Module, rows: int) -> int:
    """Replace the reference's 256-row ``height_block`` by its own class for ``rows`` rows (see module doc).

    Returns the kernel size the reference attention runs with.
    """
    block = model.attention.height_block
    span = int(block.kernel_size)
    if rows == span:
        return span
    if rows > span:
        raise SystemExit(f"the reference attention holds offsets up to {span - 1} rows; {rows} feature rows need more")
    small = type(block)(in_channels=block.depth, num_heads=block.num_heads, kernel_size=rows)
    own = small.state_dict()
    with torch.no_grad():
        for key, value in block.state_dict().items():
            if key == "rel_encoding":
                own[key].copy_(value[:, span - rows: span + rows - 1])   # offsets -(rows-1) .. rows-1
            elif key != "distance_matrix":                              # its own rows x rows buffer
                own[key].copy_(value)
    model.attention.height_block = small.eval()
    return rows


def _calibrate_bn(model: torch.nn.Module, left: torch.Tensor, right: torch.Tensor) -> None:
    """Set every BN's running statistics to those of one train-mode forward on ``(left, right)`` (in place;
    left and right views go through the features separately, their statistics averaged).

    The formula statistics of ``tests/reference_parity.py`` know nothing of the activations' scale, so with
    them the 40-odd layers either blow up or flatten the scores; statistics measured on the input keep
    every layer near unit scale, and are far from 0 / 1.
    """
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.reset_running_stats()
            m.momentum = None  # cumulative average: the statistics of this forward
    model.train()
    with torch.no_grad():
        model(left, right)
    model.eval()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--reference-code", required=True, type=Path, help="a checkout of Qjizhi/MCPDepth")
    p.add_argument("--height", type=int, default=256, help="input rows (multiple of 16, 256..1024)")
    p.add_argument("--width", type=int, default=256, help="input columns (multiple of 16, >= 256)")
    p.add_argument("--max-disp", type=int, default=48, help="hypotheses 0..max_disp-1 (multiple of 16)")
    p.add_argument("--seed", type=int, default=22)
    p.add_argument("--shift", type=int, default=6, help="right image = left moved this many columns")
    p.add_argument("--out", type=Path, default=ROOT / "tests" / "fixtures" / "reference_parity" / "stage1.npz")
    args = p.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    helpers = _parity_helpers()
    code = args.reference_code.resolve()
    reference = _import_reference(code)

    torch.Tensor.cuda = lambda self, *a, **k: self  # the reference's forward calls .cuda(): stay on CPU

    def build() -> torch.nn.Module:
        return reference.ModeDisparity(args.max_disp, conv="Regular", in_height=args.height, in_width=args.width,
                                       out_conf=True)

    model = build()
    layout = [(k, tuple(v.shape), str(v.dtype).replace("torch.", "")) for k, v in model.state_dict().items()]
    left, right = helpers.stereo_pair(args.height, args.width, args.seed, args.shift)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    left_n, right_n = (left - mean) / std, (right - mean) / std

    # 1. formula weights; BN statistics measured on the fixture pair (stored in the fixture)
    model.load_state_dict(helpers.reference_state_dict(layout, args.seed), strict=True)
    _attention_for_rows(model, args.height // 4)
    # a batch of 4 views (the pair both ways, and upside down): PSMNet's coarsest pooling is 1 x 1 here
    views = torch.cat([left_n, right_n, left_n.flip(2), right_n.flip(2)])
    _calibrate_bn(model, views, views[[1, 0, 3, 2]])
    bn_stats = helpers.pack_bn_stats(model.state_dict(), layout)
    # 2. the fixture's state dict, exactly as the test regenerates it, into a fresh reference network
    state = helpers.reference_state_dict(layout, args.seed, bn_stats)
    model = build()
    model.load_state_dict(state, strict=True)
    model.eval()
    kernel = _attention_for_rows(model, args.height // 4)
    with torch.no_grad():
        disp, conf = model(left_n, right_n)
    disp, conf = disp[0, 0].numpy().astype(np.float32), conf[0, 0].numpy()

    args.out.parent.mkdir(parents=True, exist_ok=True)
    files = {f: _sha256(code / f) for f in REFERENCE_FILES}
    np.savez_compressed(
        args.out, disparity=disp, confidence=conf.astype(np.float16),
        height=np.int64(args.height), width=np.int64(args.width), max_disp=np.int64(args.max_disp),
        seed=np.int64(args.seed), shift=np.int64(args.shift), attention_kernel=np.int64(kernel),
        bn_stats=bn_stats, weights_sha256=np.array(helpers.state_digest(state)),
        reference_files=np.array(list(files)), reference_sha256=np.array(list(files.values())),
        reference_commits=np.array([REFERENCE_COMMITS[f] for f in files]),
        torch_version=np.array(torch.__version__), **helpers.layout_to_arrays(layout))
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KiB): disparity {disp.min():.2f}..{disp.max():.2f} "
          f"(mean {disp.mean():.2f}, std {disp.std():.2f}), confidence {conf.min():.3f}..{conf.max():.3f}, "
          f"attention rows {kernel}")
    for f, h in files.items():
        print(f"  {f}: sha256 {h}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
