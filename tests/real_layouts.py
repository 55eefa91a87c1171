"""Tiny Deep360 and 3D60 trees written as the datasets ship, by code written here (not the project's writers).

The layouts and values follow what the datasets' documentation and the reference code (MODE, MCPDepth) show,
summarized in ``shared/spec/datasets.md``; every formula below is typed from those conventions:

Deep360 (``ROOT/README.txt``, ``ROOT/ep<k>_500frames/{training,validation,testing}/{rgb,rgb_soiled,disp,depth}/``):
six-digit frame ids numbered across the whole dataset (``002505_12_rgb1.png``), so that sorted order puts
``<f>_<pair>_rgb1`` / ``_rgb2`` at 2i / 2i+1 and pair 34's two images at 12f+10 / 12f+11;
``np.savez_compressed`` disparity (positional, so key ``arr_0``) and depth ``arr_0`` float32 with sky = 1000 m.
Disparity from range in MODE's Cassini pair frame (the right camera at ``-x B``):

    phi_l = pi/2 - (j + 0.5) pi / W
    phi_r = arcsin((r sin(phi_l) + B) / sqrt(r^2 + B^2 + 2 r B sin(phi_l)))
    d     = (phi_r - phi_l) W / pi

(MCPDepth's ``disp2depth`` inverts it: ``r = B sin(pi/2 - phi_r) / sin(phi_r - phi_l)``, d = 0 -> 1000 m.)

3D60: one volume per view, ``ROOT/{Center_Left_Down,Right,Up}/{Matterport3D,Stanford2D3D/area1,SunCG}/``,
names ``<id>_{color,depth,normal}_0_{Left_Down,Right,Up}_0.0.{png,exr}`` with ids ``<k>_<hash>`` (Matterport3D),
``<k>_area_<n>`` (Stanford2D3D) and ``<hash>`` (SunCG), as MCPDepth's ``list_3D60_disparity`` splits them.
Depth is a one-channel half-float EXR, PIZ- or ZIP-compressed, inf where invalid; normals are RGB EXR.
Split files list 9 paths per line in the reference's column order: color of center, right, up; depth of
center, right, up; normal of center, right, up (``name[0..5]`` in MCPDepth's loader), written VCL3D's way
(``.\\Matterport3D\\...``) or MODE's (``./Matterport3D/...``).

The 3D60 ranges are chosen so that the reference's formulas give them without knowing the row (theta)
convention: the center view's range is ``3 + x`` (x the ray's component toward the right camera, so in the lr
pair it depends on phi alone), with an invalid cap ``x > 0.9`` (inf, NaN, 0 and 25 m by quadrant); the up
view's is constant, the right view's ``2 + 0.5 x``.
"""

from __future__ import annotations

import math
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

# ---------------------------------------------------------------- Deep360

D_H, D_W = 64, 32  # Cassini: rows = 360° around the baseline
DEEP360_PAIR_CODES = ("12", "13", "14", "23", "24", "34")
DEEP360_B = {"12": 1.0, "13": 1.0, "14": math.sqrt(2), "23": math.sqrt(2), "24": 1.0, "34": 1.0}
SKY = 1000.0
#: (episode, split) -> first frame id and number of frames
DEEP360_FRAMES = {("ep1_500frames", "training"): (0, 2), ("ep1_500frames", "validation"): (350, 1),
                  ("ep1_500frames", "testing"): (400, 1), ("ep2_500frames", "training"): (500, 1),
                  ("ep2_500frames", "validation"): (850, 1), ("ep2_500frames", "testing"): (900, 1)}
#: pixels (row, col) holding the special values in every disparity file
DISP_NAN, DISP_INF, DISP_ZERO = (20, 10), (30, 12), (40, 14)
SKY_ROWS = range(0, 3)  # rows whose range is the sky (1000 m) in every pair and in the depth map


def mode_phi_l(width: int) -> np.ndarray:
    return math.pi / 2 - (np.arange(width) + 0.5) * math.pi / width


def mode_disparity(rng: np.ndarray, baseline: float) -> np.ndarray:
    """MODE's Cassini disparity of a left-view range map (formula in the module notes)."""
    w = rng.shape[-1]
    phi_l = mode_phi_l(w)[None, :]
    s = rng * np.sin(phi_l) + baseline
    phi_r = np.arcsin(s / np.sqrt(rng * rng + baseline * baseline + 2 * rng * baseline * np.sin(phi_l)))
    return (phi_r - phi_l) * w / math.pi


def mode_depth(disp: np.ndarray, baseline: float) -> np.ndarray:
    """MCPDepth's ``disp2depth``: range of the left view, 1000 where d = 0, clipped to [0, 1000]."""
    w = disp.shape[-1]
    phi_l = mode_phi_l(w)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        phi_r = disp * math.pi / w + phi_l
        r = baseline * np.sin(math.pi / 2 - phi_r) / np.sin(phi_r - phi_l)
    r = np.where(disp == 0, SKY, r)
    return np.clip(r, 0, SKY)


def deep360_range(frame_id: int, code: str) -> np.ndarray:
    """The left camera's range (m) in pair ``code``'s Cassini image of frame ``frame_id``; sky rows = 1000."""
    i, j = np.meshgrid(np.arange(D_H), np.arange(D_W), indexing="ij")
    r = 4.0 + 0.01 * frame_id + 0.3 * DEEP360_PAIR_CODES.index(code) + np.sin(2 * np.pi * i / D_H) \
        + 0.5 * np.cos(np.pi * j / D_W)
    r[list(SKY_ROWS), :] = SKY
    return r


def deep360_image(frame_id: int, code: str, side: int, soiled: bool = False) -> np.ndarray:
    """A distinct texture per (frame, pair, side); the soiled copy is a darker one with a mud blot."""
    g = np.random.default_rng(zlib.crc32(f"{frame_id} {code} {side}".encode()))
    img = (g.random((D_H, D_W, 3)) * 200 + 30).astype(np.uint8)
    if soiled:
        img = img // 3
        img[10:20, 5:15] = (60, 40, 20)
    return img


def write_deep360_as_shipped(root: Path) -> Path:
    """The Deep360 tree described in the module notes; returns ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "README.txt").write_text("Deep360 (tiny test copy)\n")
    for (ep, split), (first, n) in DEEP360_FRAMES.items():
        base = root / ep / split
        for sub in ("rgb", "rgb_soiled", "disp", "depth"):
            (base / sub).mkdir(parents=True, exist_ok=True)
        for f in range(first, first + n):
            for code in DEEP360_PAIR_CODES:
                for side in (1, 2):
                    Image.fromarray(deep360_image(f, code, side)).save(base / "rgb" / f"{f:06d}_{code}_rgb{side}.png")
                    Image.fromarray(deep360_image(f, code, side, soiled=True)).save(
                        base / "rgb_soiled" / f"{f:06d}_{code}_rgb{side}.png")
                d = mode_disparity(deep360_range(f, code), DEEP360_B[code]).astype(np.float32)
                d[DISP_NAN], d[DISP_INF], d[DISP_ZERO] = np.nan, np.inf, 0.0
                np.savez_compressed(base / "disp" / f"{f:06d}_{code}_disp.npz", d)
            depth = deep360_range(f, "12").astype(np.float32)
            depth[DISP_NAN], depth[DISP_INF], depth[DISP_ZERO] = np.nan, np.inf, 0.0
            np.savez_compressed(base / "depth" / f"{f:06d}_depth.npz", depth)
    return root


# ---------------------------------------------------------------- 3D60

T_H, T_W = 32, 64  # ERP (3D60 ships 256 x 512)
VOLUME = {"center": "Center_Left_Down", "right": "Right", "up": "Up"}
TAG = {"center": "Left_Down", "right": "Right", "up": "Up"}
#: (subset folder, frame id)
FRAMES_3D60 = {"train": [("Matterport3D", "3_ed1e790a785e4b74b895e41682b2ae881"),
                         ("SunCG", "00a2a04afad84b16ac330f9ed9fe4c5f")],
               "test": [("Stanford2D3D/area1", "0_area_11")]}
R_UP, R_RIGHT = 2.5, 2.0
INVALID_CAP = 0.9  # center view: x > 0.9 is invalid


def erp_rays(h: int = T_H, w: int = T_W) -> np.ndarray:
    """Unit rays of ERP pixel centres, ``conventions.md``: x right, y down, z forward."""
    lon = (np.arange(w) + 0.5) / w * 2 * math.pi - math.pi
    lat = math.pi / 2 - (np.arange(h) + 0.5) / h * math.pi
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    return np.stack([np.cos(la) * np.sin(lo), -np.sin(la), np.cos(la) * np.cos(lo)], -1)


def center_range() -> np.ndarray:
    rays = erp_rays()
    r = 3.0 + rays[..., 0]
    cap = rays[..., 0] > INVALID_CAP
    up, front = rays[..., 1] < 0, rays[..., 2] > 0
    r[cap & up & front] = np.inf
    r[cap & up & ~front] = np.nan
    r[cap & ~up & front] = 0.0
    r[cap & ~up & ~front] = 25.0  # beyond 3D60's 20 m
    return r


def view_range(view: str) -> np.ndarray:
    """Center: :func:`center_range`; up: constant ``R_UP``; right: ``R_RIGHT + 0.5 x`` (x toward the right camera,
    so in lr's mirrored item, whose left view is the right camera's, it is ``R_RIGHT + 0.5 sin(phi_M)``)."""
    if view == "center":
        return center_range()
    if view == "up":
        return np.full((T_H, T_W), R_UP)
    return R_RIGHT + 0.5 * erp_rays()[..., 0]


def _write_exr(path: Path, channels: dict[str, np.ndarray], compression: str) -> None:
    import OpenEXR

    kind = {"piz": OpenEXR.PIZ_COMPRESSION, "zip": OpenEXR.ZIP_COMPRESSION}[compression]
    header = {"compression": kind, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {k: np.ascontiguousarray(v.astype(np.float16)) for k, v in channels.items()}) as f:
        f.write(str(path))


def threed60_image(frame: str, view: str) -> np.ndarray:
    g = np.random.default_rng(zlib.crc32(f"{frame} {view}".encode()))
    img = (g.random((T_H, T_W, 3)) * 200 + 30).astype(np.uint8)
    if view == "center":
        img[erp_rays()[..., 0] > INVALID_CAP] = (64, 64, 64)  # 3D60's invalid colour
    return img


def split_tokens(subset: str, frame: str) -> list[str]:
    """The 9 paths of one split line, in the reference's column order (POSIX form, no ``./``)."""
    return [f"{subset}/{frame}_{kind}_0_{TAG[v]}_0.0.{ext}"
            for kind, ext in (("color", "png"), ("depth", "exr"), ("normal", "exr")) for v in ("center", "right", "up")]


def write_3d60_as_shipped(root: Path) -> Path:
    """The 3D60 tree of the module notes, with ``splits/train.txt`` (VCL3D's ``.\\`` form) and
    ``splits/test.txt`` (MODE's ``./`` form); returns ``root``."""
    for split, frames in FRAMES_3D60.items():
        lines = []
        for n, (subset, frame) in enumerate(frames):
            for view in VOLUME:
                folder = root / VOLUME[view] / subset
                folder.mkdir(parents=True, exist_ok=True)
                Image.fromarray(threed60_image(frame, view)).save(folder / f"{frame}_color_0_{TAG[view]}_0.0.png")
                _write_exr(folder / f"{frame}_depth_0_{TAG[view]}_0.0.exr", {"Y": view_range(view)},
                           "piz" if n % 2 == 0 else "zip")
                normal = -erp_rays()
                _write_exr(folder / f"{frame}_normal_0_{TAG[view]}_0.0.exr",
                           {c: normal[..., k] for k, c in enumerate("RGB")}, "zip")
            toks = split_tokens(subset, frame)
            lines.append(" ".join(".\\" + t.replace("/", "\\") for t in toks) if split == "train"
                         else " ".join("./" + t for t in toks))
        (root / "splits").mkdir(parents=True, exist_ok=True)
        (root / "splits" / f"{split}.txt").write_text("\n".join(lines) + "\n")
    return root
