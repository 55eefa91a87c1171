"""Minimal OpenEXR files: single-part, scanline, uncompressed, 32-bit float channels (write and read back).

For 3D60's depth (one channel ``Y``) and normal maps (channels ``B, G, R``) when the installed OpenCV
has no EXR codec (the opencv-python-headless wheels may be built without OpenEXR). The files follow
the OpenEXR 2 layout: magic, version, header attributes, a line offset table, one scanline per block.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import atomic_path

_MAGIC = 20000630
_FLOAT = 2


def _attr(name: str, kind: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value


def encode_exr(image: np.ndarray) -> bytes:
    """EXR bytes of a float ``(H, W)`` image (channel ``Y``) or ``(H, W, 3)`` RGB image (channels R, G, B)."""
    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        channels = {"Y": img}
    elif img.ndim == 3 and img.shape[2] == 3:
        channels = {"R": img[..., 0], "G": img[..., 1], "B": img[..., 2]}
    else:
        raise ValueError(f"EXR image must be (H, W) or (H, W, 3), got {img.shape}")
    h, w = img.shape[:2]
    names = sorted(channels)  # the format stores channels in alphabetical order
    chlist = b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", _FLOAT, 0, 1, 1) for n in names) + b"\0"
    window = struct.pack("<iiii", 0, 0, w - 1, h - 1)
    header = (struct.pack("<ii", _MAGIC, 2) + _attr("channels", "chlist", chlist)
              + _attr("compression", "compression", b"\0") + _attr("dataWindow", "box2i", window)
              + _attr("displayWindow", "box2i", window) + _attr("lineOrder", "lineOrder", b"\0")
              + _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
              + _attr("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0))
              + _attr("screenWindowWidth", "float", struct.pack("<f", 1.0)) + b"\0")
    line_bytes = 4 * w * len(names)
    block = 8 + line_bytes
    first = len(header) + 8 * h
    offsets = np.arange(h, dtype=np.uint64) * np.uint64(block) + np.uint64(first)
    data = np.stack([channels[n] for n in names], 1).astype("<f4")  # (H, C, W)
    lines = np.zeros((h, block), np.uint8)
    lines[:, :8] = np.stack([np.arange(h, dtype="<i4"), np.full(h, line_bytes, "<i4")], 1).view(np.uint8)
    lines[:, 8:] = data.reshape(h, -1).view(np.uint8)
    return header + offsets.astype("<u8").tobytes() + lines.tobytes()


def write_exr(path: str | Path, image: np.ndarray) -> Path:
    """Write :func:`encode_exr` of ``image`` to ``path`` atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(encode_exr(image))
    return path


def read_exr(path: str | Path) -> np.ndarray:
    """Read an uncompressed float EXR written by :func:`write_exr`: ``(H, W)`` for one channel, else
    ``(H, W, C)`` with channels in the order R, G, B (others alphabetical)."""
    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError:
        raise InputError("EXR file not found or unreadable", str(path)) from None
    if len(buf) < 8 or struct.unpack_from("<i", buf)[0] != _MAGIC:
        raise InputError("not an OpenEXR file", str(path))
    pos, attrs = 8, {}
    while buf[pos] != 0:
        name_end = buf.index(b"\0", pos)
        kind_end = buf.index(b"\0", name_end + 1)
        (size,) = struct.unpack_from("<i", buf, kind_end + 1)
        start = kind_end + 5
        attrs[buf[pos:name_end].decode()] = buf[start:start + size]
        pos = start + size
    pos += 1
    if attrs.get("compression") != b"\0":
        raise InputError("only uncompressed EXR files can be read without OpenCV's EXR codec", str(path))
    names, chl = [], attrs["channels"]
    i = 0
    while chl[i] != 0:
        end = chl.index(b"\0", i)
        if struct.unpack_from("<i", chl, end + 1)[0] != _FLOAT:
            raise InputError("only 32-bit float EXR channels are supported", str(path))
        names.append(chl[i:end].decode())
        i = end + 17
    x0, y0, x1, y1 = struct.unpack("<iiii", attrs["dataWindow"])
    h, w = y1 - y0 + 1, x1 - x0 + 1
    offsets = np.frombuffer(buf, "<u8", h, pos).astype(np.int64)
    rows = np.stack([np.frombuffer(buf, "<f4", w * len(names), int(o) + 8) for o in offsets])
    planes = rows.reshape(h, len(names), w)
    if len(names) == 1:
        return planes[:, 0].copy()
    order = sorted(range(len(names)), key=lambda k: ("RGB".index(names[k]) if names[k] in ("R", "G", "B") else 3,
                                                     names[k]))
    return np.stack([planes[:, k] for k in order], -1)
