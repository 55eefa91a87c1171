"""Image and array files: read with clear errors, write atomically."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .atomic import atomic_path


def read_image(path: str | Path, color: bool = True) -> np.ndarray:
    """Read an image file as RGB ``(H, W, 3)`` uint8/uint16 (``color``) or single channel ``(H, W)``.

    Raises InputError naming the file when it is missing, unreadable or not an image.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("image file not found", str(path))
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError("not a readable image (corrupt or unknown format)", str(path))
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if color:
        img = np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img[..., ::-1]
    elif img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(img)


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB ``(H, W, 3)`` or gray ``(H, W)`` uint8/uint16 image atomically (format from the suffix)."""
    path = Path(path)
    img = np.asarray(image)
    if img.ndim == 3:
        img = np.ascontiguousarray(img[..., ::-1])
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise InputError("could not encode image", str(path))
    return path


def write_npy(path: str | Path, array: np.ndarray) -> Path:
    path = Path(path)
    with atomic_path(path, suffix=".npy") as tmp:
        np.save(tmp, np.asarray(array))
    return path


def write_npz(path: str | Path, **arrays) -> Path:
    path = Path(path)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    return path


def read_npy(path: str | Path) -> np.ndarray:
    """Read a ``.npy`` (or the first array of a ``.npz``) without unpickling."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", str(path))
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise InputError(f"not a readable numpy file ({e})".splitlines()[0], str(path)) from None
    if isinstance(data, np.lib.npyio.NpzFile):
        with data:
            keys = list(data.keys())
            if not keys:
                raise InputError("empty .npz file", str(path))
            return data["arr_0"] if "arr_0" in keys else data[keys[0]]
    return data
