"""Pictures for people: colorized depth, disparity, confidence and error maps, and the demo summary figure.

Color maps come from matplotlib (Agg canvas, no pyplot state). Unknown pixels (0 or non-finite) are
black in every map. All colorizers take numpy ``(H, W)`` arrays and return ``(H, W, 3)`` uint8 RGB.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib import colormaps

from .io.atomic import atomic_path

__all__ = ["colorize", "colorize_depth", "colorize_disparity", "colorize_confidence", "colorize_error",
           "render_points", "summary_figure"]


def colorize(values: np.ndarray, vmin: float, vmax: float, cmap: str = "turbo",
             valid: np.ndarray | None = None) -> np.ndarray:
    """Map ``values`` linearly from [vmin, vmax] through ``cmap``; pixels not ``valid`` (or non-finite) are black."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v) if valid is None else (np.asarray(valid, bool) & np.isfinite(v))
    span = vmax - vmin if vmax > vmin else 1.0
    t = np.clip((np.where(ok, v, vmin) - vmin) / span, 0.0, 1.0)
    rgb = (colormaps[cmap](t)[..., :3] * 255.0 + 0.5).astype(np.uint8)
    rgb[~ok] = 0
    return rgb


def _robust_max(values: np.ndarray, valid: np.ndarray, q: float = 99.0, fallback: float = 1.0) -> float:
    sel = values[valid]
    return float(np.percentile(sel, q)) if sel.size else fallback


def colorize_depth(depth: np.ndarray, max_depth: float | None = None, min_depth: float | None = None) -> np.ndarray:
    """Range map (m, 0 = unknown) in inverse depth (near = warm), so near and far structure both show.

    The color scale spans ``[min_depth, max_depth]`` (default: the 1st and 99th percentiles).
    """
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    far = max_depth if max_depth is not None else _robust_max(d, ok, 99.0)
    near = min_depth if min_depth is not None else (float(np.percentile(d[ok], 1.0)) if ok.any() else far / 10)
    near = min(near, far * 0.5) if near >= far else near  # a flat scene still gets a color ramp
    inv = np.where(ok, 1.0 / np.where(ok, d, 1.0), 0.0)
    return colorize(inv, 1.0 / far, 1.0 / near, "turbo", ok)


def colorize_disparity(disparity: np.ndarray, max_disparity: float | None = None) -> np.ndarray:
    """Disparity map (px, 0 = unknown), linear from 0 to ``max_disparity`` (default: 99th percentile)."""
    d = np.asarray(disparity, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    top = max_disparity if max_disparity is not None else _robust_max(d, ok, 99.0)
    return colorize(d, 0.0, top, "turbo", ok)


def colorize_confidence(confidence: np.ndarray) -> np.ndarray:
    """Confidence in [0, 1] on a gray-to-white scale (black = 0 = no estimate)."""
    c = np.asarray(confidence, dtype=np.float64)
    return colorize(c, 0.0, 1.0, "gray", np.isfinite(c))


def render_points(points: np.ndarray, colors: np.ndarray, eye, target, up=(0.0, -1.0, 0.0), size: tuple[int, int] = (480, 640),
                  fov_deg: float = 70.0, radius: int = 1) -> np.ndarray:
    """A pinhole view ``(H, W, 3)`` uint8 of a coloured point cloud, nearest point per pixel (black background).

    ``points`` ``(N, 3)`` and ``eye``/``target``/``up`` are in one frame (m; the default ``up`` is -y, the
    camera frame's up); ``colors`` ``(N, 3)`` uint8. Each point covers ``(2 radius + 1)^2`` pixels so that
    a sparse cloud still reads as surfaces. For looking at a prediction from outside its own viewpoint.
    """
    pts = np.asarray(points, np.float64)
    cols = np.asarray(colors, np.uint8)
    if pts.ndim != 2 or pts.shape[1] != 3 or cols.shape != pts.shape:
        raise ValueError(f"points and colors must both be (N, 3), got {pts.shape} and {cols.shape}")
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("up must not be parallel to the viewing direction")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    cam = (pts - eye) @ np.stack([right, down, forward], axis=1)  # x right, y down, z forward
    h, w = size
    f = 0.5 * w / np.tan(np.radians(fov_deg) / 2)
    front = cam[:, 2] > 1e-3
    cam, cols = cam[front], cols[front]
    u = np.rint(f * cam[:, 0] / cam[:, 2] + (w - 1) / 2).astype(np.int64)
    v = np.rint(f * cam[:, 1] / cam[:, 2] + (h - 1) / 2).astype(np.int64)
    offsets = [(du, dv) for du in range(-radius, radius + 1) for dv in range(-radius, radius + 1)]
    uu = np.concatenate([u + du for du, _ in offsets])
    vv = np.concatenate([v + dv for _, dv in offsets])
    z = np.tile(cam[:, 2], len(offsets))
    c = np.tile(cols, (len(offsets), 1))
    ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
    lin, z, c = (vv * w + uu)[ok], z[ok], c[ok]
    order = np.argsort(z, kind="stable")
    first = np.unique(lin[order], return_index=True)[1]  # the nearest point of every covered pixel
    image = np.zeros((h * w, 3), np.uint8)
    image[lin[order][first]] = c[order][first]
    return image.reshape(h, w, 3)


def colorize_error(error: np.ndarray, vmax: float, valid: np.ndarray | None = None) -> np.ndarray:
    """Absolute or relative error map, 0 (dark) to ``vmax`` (bright); invalid pixels black."""
    return colorize(np.abs(np.asarray(error, dtype=np.float64)), 0.0, vmax, "inferno", valid)


def summary_figure(path: str | Path, inputs: Sequence[tuple[str, np.ndarray]],
                   pairs: Sequence[tuple[str, np.ndarray, np.ndarray]], depth: np.ndarray,
                   gt: np.ndarray | None = None, title: str = "", max_depth: float | None = None,
                   error_vmax: float = 0.1) -> Path:
    """Write the demo's one-page summary PNG (atomically).

    Rows: the input panoramas ``(name, rgb)``; per pair ``(name, disparity, confidence)`` its cylindrical
    disparity and confidence (turned 90° so the ring runs horizontally, the right camera's side up); the fused range, the ground truth and the AbsRel error map (``gt`` given,
    clipped at ``error_vmax``).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    if gt is not None:
        g = np.asarray(gt, dtype=np.float64)
        ok_g = np.isfinite(g) & (g > 0)
        top = max_depth or _robust_max(g, ok_g, 99.0)
        near = float(np.percentile(g[ok_g], 1.0)) if ok_g.any() else None
    else:
        top = max_depth or _robust_max(d, ok, 99.0)
        near = None
    ncol = max(len(inputs), 4)  # each pair takes two panels (disparity, confidence)
    ncol += ncol % 2
    n_pair_rows = -(-2 * len(pairs) // ncol) if pairs else 0
    rows = 1 + n_pair_rows + 1
    fig = Figure(figsize=(3.2 * ncol, 2.0 * rows + 0.6), dpi=100)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(rows, ncol, hspace=0.35, wspace=0.08)

    def show(r, c, img, label):
        ax = fig.add_subplot(grid[r, c])
        ax.imshow(img, interpolation="nearest", aspect="auto")
        ax.set_title(label, fontsize=8)
        ax.set_axis_off()

    for i, (name, rgb) in enumerate(inputs[:ncol]):
        show(0, i, rgb, f"input {name}")
    for k, (name, disp, conf) in enumerate(pairs):
        r, c = 1 + (2 * k) // ncol, (2 * k) % ncol
        # pair maps are (ring, columns): turned a quarter so the 360° ring runs across like the inputs
        show(r, c, np.rot90(colorize_disparity(disp)), f"pair {name}: disparity")
        show(r, c + 1, np.rot90(colorize_confidence(conf)), f"pair {name}: confidence")
    last = rows - 1
    show(last, 0, colorize_depth(d, top, near), f"fused range ({ok.mean():.1%} of all pixels, the sky counted)")
    if gt is not None:
        show(last, 1, colorize_depth(g, top, near), "ground truth range")
        both = ok & ok_g
        rel = np.where(both, np.abs(d - g) / np.where(ok_g, g, 1.0), 0.0)
        show(last, 2, colorize_error(rel, error_vmax, both), f"|pred - gt| / gt (0..{error_vmax:g})")
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
