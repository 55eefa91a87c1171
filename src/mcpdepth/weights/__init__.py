"""Weights shipped with the package (issue 8): CPU-trained on synthetic ``mcpdepth synth`` data.

- ``stereo_mcp-lite_cyl128.safetensors`` (+ ``.json``): ``mcp-lite`` with circular attention, trained on
  128 x 64 cylindrical pairs (64 x 128 ERP cameras), max disparity 48 px. See ``docs/results.md``.
- ``fusion_square128.safetensors`` and ``fusion_triangle128.safetensors`` (+ ``.json``), when present: the
  fusion networks ("select" head) of 4-camera / 6-pair and 3-camera / 3-pair rigs, in the reference camera's
  64 x 128 ERP grid; :func:`shipped_fusion_weights` picks the one that fits a rig.

The file names keep the ``stereo`` / ``fusion`` words that :func:`mcpdepth.matching.factory.shipped_weights`
looks for.
"""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent
#: shipped file per kind ("fusion": the square rig's)
FILES = {"stereo": "stereo_mcp-lite_cyl128.safetensors", "fusion": "fusion_square128.safetensors"}
#: every shipped fusion network, one per rig layout (cameras, pairs)
FUSION_FILES = ("fusion_square128.safetensors", "fusion_triangle128.safetensors")
#: the pair image size (H ring x W) the shipped stereo net was trained at
STEREO_PAIR_SIZE = (128, 64)
#: the reference ERP grid (H x W) the shipped fusion networks were trained in
FUSION_GRID = (64, 128)


def shipped_weights(kind: str = "stereo") -> Path | None:
    """Path of the shipped ``kind`` weights (``"stereo"`` or ``"fusion"``), or None when not shipped.

    The JSON config sits beside it (same name, ``.json``); load with :func:`mcpdepth.stereo.load_model`
    or :func:`mcpdepth.fusion.load_fusion_net`.
    """
    if kind not in FILES:
        raise ValueError(f"unknown weights kind {kind!r} (known: {', '.join(FILES)})")
    path = WEIGHTS_DIR / FILES[kind]
    return path if path.is_file() and path.with_suffix(".json").is_file() else None


def shipped_fusion_weights(n_cameras: int, n_pairs: int) -> Path | None:
    """The shipped fusion network for rigs of ``n_cameras`` cameras and ``n_pairs`` pairs, or None."""
    import json

    for name in FUSION_FILES:
        path = WEIGHTS_DIR / name
        try:
            cfg = json.loads(path.with_suffix(".json").read_text())
        except (OSError, ValueError):
            continue
        if path.is_file() and (cfg.get("n_cameras"), cfg.get("n_pairs")) == (n_cameras, n_pairs):
            return path
    return None
