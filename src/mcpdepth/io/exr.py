"""OpenEXR read and write through the ASWF ``OpenEXR`` package: any compression, half or full float.

3D60 stores depth as single-channel float EXR (``Y``) and normals as ``R, G, B``; its files may be ZIP- or
PIZ-compressed and half float. OpenCV's wheels may lack the EXR codec, and its EXR support depends on an
environment variable, so the project reads and writes EXR with the OpenEXR bindings alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .atomic import atomic_path

__all__ = ["read_exr", "write_exr", "COMPRESSIONS"]

#: compression names accepted by :func:`write_exr`
COMPRESSIONS = ("none", "zip", "zips", "piz", "rle")


def read_exr(path: str | Path) -> np.ndarray:
    """An EXR image as float32: ``(H, W)`` for one channel, else ``(H, W, C)`` in the order R, G, B, then the
    other channels alphabetically. Half-float channels are widened; any compression OpenEXR knows is read."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise InputError("EXR file not found", str(path))
    try:
        with OpenEXR.File(str(path)) as f:
            channels = {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
    except Exception as e:  # the bindings raise RuntimeError/ValueError with the library's message
        raise InputError(f"not a readable OpenEXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})",
                         str(path)) from None
    planes = {}
    for name, px in channels.items():
        if px.ndim == 3:  # an interleaved RGB(A) channel group: split into its components
            for k, sub in zip("RGBA", np.moveaxis(px, -1, 0)):
                planes[f"{name}.{k}" if len(channels) > 1 else k] = sub
        else:
            planes[name] = px
    if not planes:
        raise InputError("EXR file has no channels", str(path))
    names = sorted(planes, key=lambda n: ("RGB".index(n) if n in ("R", "G", "B") else 3, n))
    if len(names) == 1:
        return planes[names[0]].astype(np.float32)
    return np.stack([planes[n] for n in names], axis=-1).astype(np.float32)


def write_exr(path: str | Path, image: np.ndarray, compression: str = "zip", half: bool = False) -> Path:
    """Write ``(H, W)`` (channel ``Y``) or ``(H, W, 3)`` (channels ``R, G, B``) float data as a scanline EXR,
    atomically. ``compression`` is one of :data:`COMPRESSIONS`; ``half`` stores 16-bit floats."""
    import OpenEXR

    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(f"write_exr takes (H, W) or (H, W, 3) arrays, got {image.shape}")
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    dtype = np.float16 if half else np.float32
    data = np.ascontiguousarray(image.astype(dtype))
    channels = {"Y": data} if data.ndim == 2 else {c: np.ascontiguousarray(data[..., i]) for i, c in enumerate("RGB")}
    kinds = {"none": OpenEXR.NO_COMPRESSION, "zip": OpenEXR.ZIP_COMPRESSION, "zips": OpenEXR.ZIPS_COMPRESSION,
             "piz": OpenEXR.PIZ_COMPRESSION, "rle": OpenEXR.RLE_COMPRESSION}
    header = {"compression": kinds[compression], "type": OpenEXR.scanlineimage}
    path = Path(path)
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, channels) as f:
            f.write(str(tmp))
    return path
