"""Check a weights file before reading it: the file the user gave, named in every error, and never unpickled."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError

#: suffixes of the pickle checkpoints that PyTorch writes (PSMNet, the reference MCPDepth, IGEV)
LEGACY_SUFFIXES = (".tar", ".pth", ".pt", ".ckpt", ".bin")


def check_weights_file(path: str | Path) -> Path:
    """``path`` if it is a readable safetensors file; else an InputError naming ``path`` and the real problem.

    A legacy pickle checkpoint is refused by its suffix (it is never unpickled here; legacy checkpoints
    are read with ``torch.load(weights_only=True)`` by ``export-onnx --weights`` and training's
    ``model.pretrained``); any other suffix, a missing file or bytes that are not safetensors are said so.
    """
    from safetensors import SafetensorError, safe_open

    given = Path(path)
    if given.suffix.lower() in LEGACY_SUFFIXES:
        raise InputError(f"a legacy pickle checkpoint ({given.suffix}): predict reads only .safetensors weights; "
                         "legacy checkpoints are read with torch.load(weights_only=True) by export-onnx "
                         "--weights and by training's model.pretrained", str(given))
    if given.suffix != ".safetensors":
        raise InputError(f"not a weights file (expected .safetensors, got {given.suffix or 'no suffix'!r})",
                         str(given))
    if not given.is_file():
        raise InputError("weights file not found", str(given))
    try:
        with safe_open(str(given), framework="pt"):
            pass
    except (OSError, SafetensorError, ValueError) as e:
        raise InputError(f"not a safetensors file ({str(e).splitlines()[0] if str(e) else type(e).__name__})",
                         str(given)) from None
    return given
