"""Import OpenCV calibration files (``cv2.FileStorage`` YAML/XML) into a rig JSON object.

Two layouts are read:

- **stereo** (what ``cv2.stereoCalibrate`` / ``cv2.fisheye.stereoCalibrate`` return, saved by name):
  ``K1, D1, K2, D2, R, T`` with ``X_2 = R X_1 + T``; camera 1 is the rig origin.
- **per camera**: top-level maps (e.g. ``cam0``, ``cam1``, ...) each holding ``K``, ``D`` and the
  extrinsics ``R`` (3x3 or a rotation vector) and ``T`` in OpenCV's sense, rig-to-camera:
  ``X_cam = R X_rig + T``. A map without ``R``/``T`` is the rig origin.

Optional nodes, at the top level or per camera: ``model`` (``"fisheye"`` -> ``opencv_fisheye``,
``"pinhole"``; default from the length of ``D``: 4 is fisheye), ``image_width``/``image_height``,
``fov_deg`` (fisheye). Translations are multiplied by ``units_to_m`` (e.g. 0.001 for millimetres).
A pinhole camera must be undistorted (``D`` zero): undistort its images first and pass the new ``K``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .ocamcalib import rotation_from_vector

#: distortion coefficients below this count as zero for a pinhole camera
ZERO_DISTORTION = 1e-9


class _Reader:
    """A FileStorage node reader whose errors name the file."""

    def __init__(self, path: Path):
        self.path = path
        if not path.is_file():
            raise InputError("calibration file not found", str(path))
        try:
            self.fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as e:  # OpenCV's Python binding reports some parse errors as SystemError
            msg = str(e).strip().splitlines()[-1] if str(e).strip() else "parse error"
            raise InputError(f"not an OpenCV calibration file ({msg[:120]})", str(path)) from None
        if not self.fs.isOpened():
            raise InputError("not an OpenCV calibration file", str(path))

    def keys(self, node=None) -> list[str]:
        node = self.fs.root() if node is None else node
        return list(node.keys()) if node.isMap() else []

    def node(self, name: str, parent=None):
        n = (self.fs if parent is None else parent).getNode(name)
        return None if n is None or n.empty() or n.isNone() else n

    def matrix(self, name: str, parent=None, shapes=((3, 3),), where: str = "") -> np.ndarray | None:
        n = self.node(name, parent)
        if n is None:
            return None
        m = n.mat() if not n.isSeq() else np.array([n.at(i).real() for i in range(n.size())])
        if m is None:
            raise InputError(f"{where}{name} is not a matrix", str(self.path))
        m = np.asarray(m, dtype=np.float64)
        for shape in shapes:
            if m.size == int(np.prod(shape)):
                m = m.reshape(shape)
                break
        else:
            raise InputError(f"{where}{name} must have shape {' or '.join(map(str, shapes))}, got {m.shape}",
                             str(self.path))
        if not np.all(np.isfinite(m)):
            raise InputError(f"{where}{name} contains NaN or infinity", str(self.path))
        return m

    def scalar(self, name: str, parent=None) -> float | None:
        n = self.node(name, parent)
        return None if n is None else float(n.real())

    def string(self, name: str, parent=None) -> str | None:
        n = self.node(name, parent)
        return None if n is None else (n.string() or None)


def _intrinsics(r: _Reader, K: np.ndarray, D: np.ndarray | None, model: str | None, size, fov_deg, where: str) -> dict:
    d = np.zeros(0) if D is None else D.ravel()
    model = (model or ("fisheye" if d.size == 4 else "pinhole")).lower()
    if abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or abs(K[2, 2] - 1) > 1e-9:
        raise InputError(f"{where}K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]", str(r.path))
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    if not (fx > 0 and fy > 0):
        raise InputError(f"{where}K has non-positive focal lengths ({fx:g}, {fy:g})", str(r.path))
    out: dict = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
    if model == "fisheye":
        if d.size != 4:
            raise InputError(f"{where}a fisheye D must hold 4 coefficients (k1..k4), got {d.size}", str(r.path))
        out = {"model": "opencv_fisheye", **out, "k": d.tolist(), "alpha": float(K[0, 1]) / fx}
        if fov_deg is not None:
            out["fov_deg"] = float(fov_deg)
    elif model == "pinhole":
        if np.abs(d).max(initial=0.0) > ZERO_DISTORTION:
            raise InputError(f"{where}pinhole distortion D is not zero: undistort the images "
                             "(cv2.undistort) and give the new K with D = 0", str(r.path))
        if abs(K[0, 1]) > 1e-9:
            raise InputError(f"{where}pinhole K has a skew term; not supported", str(r.path))
        out = {"model": "pinhole", **out}
    else:
        raise InputError(f"{where}unknown model {model!r} (expected 'fisheye' or 'pinhole')", str(r.path))
    if size is not None:
        out["image_size"] = [int(size[0]), int(size[1])]
    return out


def _size(r: _Reader, parent=None, fallback=None):
    w, h = r.scalar("image_width", parent), r.scalar("image_height", parent)
    if w is None or h is None:
        return fallback
    if not (w > 0 and h > 0 and w == int(w) and h == int(h)):
        raise InputError(f"image_width/image_height must be positive integers, got {w:g} x {h:g}", str(r.path))
    return int(w), int(h)


def _rotation(r: _Reader, name: str, parent, where: str) -> np.ndarray | None:
    m = r.matrix(name, parent, shapes=((3, 3), (3,)), where=where)
    if m is None:
        return None
    rot = rotation_from_vector(m) if m.shape == (3,) else m
    err = float(np.abs(rot.T @ rot - np.eye(3)).max())
    if err > 1e-3 or np.linalg.det(rot) <= 0:
        raise InputError(f"{where}{name} is not a rotation (|R^T R - I| = {err:.3g})", str(r.path))
    u, _, vt = np.linalg.svd(rot)
    return u @ vt


def rig_from_opencv_yaml(path: str | Path, units_to_m: float = 1.0, fov_deg: float | None = None,
                         names: tuple[str, str] = ("cam0", "cam1"), images: dict[str, str] | None = None) -> dict:
    """A rig JSON object from an OpenCV calibration file (layouts in the module docstring).

    ``units_to_m`` converts the file's translations to metres; ``fov_deg`` sets the FoV of fisheye cameras
    that do not give one; ``names`` names the two cameras of a stereo file; ``images`` maps camera names to
    image paths (relative to where the rig file will be written).
    """
    r = _Reader(Path(path))
    if not units_to_m > 0:
        raise InputError(f"units_to_m must be positive, got {units_to_m:g}", str(r.path))
    top_model, top_size = r.string("model"), _size(r)
    top_fov = r.scalar("fov_deg") if r.scalar("fov_deg") is not None else fov_deg
    cameras = []
    if r.node("K1") is not None:
        for key in ("K1", "K2", "R", "T"):
            if r.node(key) is None:
                raise InputError(f"a stereo calibration needs K1, D1, K2, D2, R, T; {key} is missing", str(r.path))
        rot = _rotation(r, "R", None, "")
        t = r.matrix("T", shapes=((3,),)) * units_to_m
        poses = [(np.eye(3), np.zeros(3)), (rot.T, -rot.T @ t)]
        for i, (name, (rcr, pos)) in enumerate(zip(names, poses), 1):
            K = r.matrix(f"K{i}")
            intr = _intrinsics(r, K, r.matrix(f"D{i}", shapes=((4,), (5,), (8,), (12,), (14,), (1,))),
                               top_model, top_size, top_fov, f"K{i}/D{i}: ")
            cameras.append({"name": name, **intr, "position": pos.tolist(), "rotation": rcr.tolist()})
    else:
        for key in r.keys():
            node = r.fs.getNode(key)
            if not node.isMap() or r.node("K", node) is None:
                continue
            where = f"{key}: "
            K = r.matrix("K", node, where=where)
            D = r.matrix("D", node, shapes=((4,), (5,), (8,), (12,), (14,), (1,)), where=where)
            rot = _rotation(r, "R", node, where)
            t = r.matrix("T", node, shapes=((3,),), where=where)
            if (rot is None) != (t is None):
                raise InputError(f"{where}give both R and T, or neither (the rig origin)", str(r.path))
            rot = np.eye(3) if rot is None else rot
            t = np.zeros(3) if t is None else t * units_to_m
            fov = r.scalar("fov_deg", node)
            intr = _intrinsics(r, K, D, r.string("model", node) or top_model, _size(r, node, top_size),
                               fov if fov is not None else top_fov, where)
            cameras.append({"name": key, **intr, "position": (-rot.T @ t).tolist(), "rotation": rot.T.tolist()})
        if len(cameras) < 2:
            raise InputError(f"found {len(cameras)} camera(s): expected K1/K2/R/T (stereo) or maps with K, D, R, T "
                             "per camera", str(r.path))
    for c in cameras:
        if images and c["name"] in images:
            c["image"] = images[c["name"]]
    return {"reference": cameras[0]["name"], "cameras": cameras}
