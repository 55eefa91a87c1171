"""Weights shipped with the package (issue 8): CPU-trained on synthetic ``mcpdepth synth`` data.

- ``stereo_mcp-lite_cyl128.safetensors`` (+ ``.json``): ``mcp-lite`` with circular attention, trained on
  128 x 64 cylindrical pairs (64 x 128 ERP cameras), max disparity 48 px. See ``docs/results.md``.
- ``fusion_square128.safetensors`` (+ ``.json``), when present: the fusion network of the 4-camera square rig
  in the reference camera's 64 x 128 ERP grid.

The file names keep the ``stereo`` / ``fusion`` words that :func:`mcpdepth.matching.factory.shipped_weights`
looks for.
"""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent
#: shipped file per kind
FILES = {"stereo": "stereo_mcp-lite_cyl128.safetensors", "fusion": "fusion_square128.safetensors"}
#: the pair image size (H ring x W) the shipped stereo net was trained at
STEREO_PAIR_SIZE = (128, 64)


def shipped_weights(kind: str = "stereo") -> Path | None:
    """Path of the shipped ``kind`` weights (``"stereo"`` or ``"fusion"``), or None when not shipped.

    The JSON config sits beside it (same name, ``.json``); load with :func:`mcpdepth.stereo.load_model`
    or :func:`mcpdepth.fusion.load_fusion_net`.
    """
    if kind not in FILES:
        raise ValueError(f"unknown weights kind {kind!r} (known: {', '.join(FILES)})")
    path = WEIGHTS_DIR / FILES[kind]
    return path if path.is_file() and path.with_suffix(".json").is_file() else None
