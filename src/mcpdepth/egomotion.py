"""Ego-motion of a moving rig from its own range maps, and range maps carried into another frame's view.

A recording's rig file has no per-frame poses, so the motion comes from the data: two consecutive fused range
maps of the reference camera (ERP ``(H, W)`` float32 range in m, 0 = unknown, with their confidence in
[0, 1]). :func:`estimate_motion` finds the rigid motion ``(R, t)`` of the reference camera from frame ``k-1``
to frame ``k`` with point-to-plane ICP: a static point seen at ``X_prev`` (m, the reference camera's frame in
frame ``k-1``; x right, y down, z forward, ``shared/spec/conventions.md``) is at ``X_cur = R @ X_prev + t`` in
frame ``k``'s. :func:`warp_range` forward-splats a range map through such a motion into the current ERP grid
(nearest pixel, z-buffer).

The ICP (:func:`estimate_motion`):

- points: every known pixel's ``range * ray`` (ERP pixel centres); normals from the ERP grid neighbours
  ``step`` pixels away in row and column (the column wraps), kept where the four neighbours are known,
  within ``max_jump`` of the centre's range (no depth edge) and not grazing;
- correspondences: projective, each source point (frame ``k-1``, subsampled on a grid) moved by the current
  estimate and looked up at its nearest pixel of frame ``k``; kept where both normals agree (within
  ``NORMAL_AGREEMENT``) and the point-to-plane residual relative to the range is within a gate that shrinks to
  3 robust standard deviations (MAD) of the inliers' residuals;
- each step solves the linearised point-to-plane least squares (residual / range, weighted by both
  confidences) for a small rotation and translation, from ``init`` (the previous motion; identity by default).

It reports failure instead of a motion (:attr:`MotionEstimate.ok` False, with the reason) when too few points
or inliers remain, when the 6 x 6 normal matrix is degenerate (e.g. one plane, a corridor: a direction the
surfaces do not constrain), or when it has not converged in ``max_iterations``.

It assumes a rigid rig, a scene that is mostly static (moving objects are a minority the gate leaves out),
and a motion between frames small enough for projective ICP to lock on from ``init`` (a few centimetres and
degrees between frames when ``init`` is the previous frame's motion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry.base import cached_rays
from .geometry.erp import ERP
from .geometry.rotation import rotation_angle_deg, rotation_from_vector

__all__ = ["MotionEstimate", "Cloud", "prepare_cloud", "estimate_motion", "warp_range", "compose",
           "rotation_angle_deg"]

#: source and target normals must agree within this cosine to pair up (about 37 deg)
NORMAL_AGREEMENT = 0.8
#: ICP has settled when its last CYCLE_WINDOW iterates lie within CYCLE_RADIUS x tolerance of their mean
CYCLE_WINDOW = 8
CYCLE_RADIUS = 50.0


@dataclass(frozen=True)
class MotionEstimate:
    """A rigid motion ``X_cur = rotation @ X_prev + translation`` (m) or a failure to estimate one.

    ``ok`` False: ``reason`` says why and ``rotation``/``translation`` are the last iterate (not to be used).
    ``inliers``: correspondences in the last step; ``iterations``: steps taken; ``rmse``: RMS point-to-plane
    residual of the inliers (m); ``conditioning``: smallest / largest eigenvalue of the scaled 6 x 6 normal
    matrix (near 0: degenerate).
    """

    rotation: np.ndarray
    translation: np.ndarray
    ok: bool
    reason: str = ""
    inliers: int = 0
    iterations: int = 0
    rmse: float = float("nan")
    conditioning: float = float("nan")

    def to_json(self) -> dict:
        return {"ok": self.ok, "reason": self.reason, "rotation": np.round(self.rotation, 9).tolist(),
                "translation": np.round(self.translation, 9).tolist(), "inliers": self.inliers,
                "iterations": self.iterations, "rmse_m": None if math.isnan(self.rmse) else round(self.rmse, 6),
                "conditioning": None if math.isnan(self.conditioning) else float(f"{self.conditioning:.4g}")}


IDENTITY = (np.eye(3), np.zeros(3))


@dataclass(frozen=True, eq=False)
class Cloud:
    """One range map ready for ICP and splatting: ``depth``/``confidence`` ``(H, W)`` float32 as given,
    ``points`` ``(H, W, 3)`` float64 (m, camera frame; 0 where unknown), ``known`` ``(H, W)`` bool,
    ``normals`` ``(H, W, 3)`` unit, facing the camera, and ``has_normal`` ``(H, W)`` where they are reliable."""

    depth: np.ndarray
    confidence: np.ndarray
    points: np.ndarray
    known: np.ndarray
    normals: np.ndarray
    has_normal: np.ndarray


def _rays(height: int, width: int) -> np.ndarray:
    """ERP pixel-centre rays ``(H, W, 3)`` (read-only, built once per size)."""
    return cached_rays(ERP(height, width))[0]


def _check_maps(depth: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    depth = np.asarray(depth, np.float32)
    confidence = np.asarray(confidence, np.float32)
    if depth.ndim != 2 or depth.shape[1] != 2 * depth.shape[0] or confidence.shape != depth.shape:
        raise ValueError(f"an ERP range map (H, 2H) and a confidence of its size, got {depth.shape} and "
                         f"{confidence.shape}")
    return depth, confidence


def prepare_cloud(depth: np.ndarray, confidence: np.ndarray, step: int | None = None, max_jump: float = 0.05,
                  max_range: float = 100.0) -> Cloud:
    """The :class:`Cloud` of an ERP range map (``(H, 2H)`` m, 0 or non-finite = unknown) and its confidence.

    Normals are ``cross(row tangent, column tangent)`` from the neighbours ``step`` pixels away (default
    ``max(1, H // 128)``), kept where all four are known, within ``max_jump`` (relative) of the pixel's range,
    at most ``max_range`` m away, and not grazing (|n . ray| >= 0.1)."""
    depth, confidence = _check_maps(depth, confidence)
    h, w = depth.shape
    s = max(1, h // 128) if step is None else int(step)
    known = np.isfinite(depth) & (depth > 0)
    r = np.where(known, depth, 0.0).astype(np.float64)
    rays = _rays(h, w)
    pts = rays * r[..., None]
    left, right = np.roll(pts, s, axis=1), np.roll(pts, -s, axis=1)
    up, down = np.roll(pts, s, axis=0), np.roll(pts, -s, axis=0)
    n = np.cross(down - up, right - left)
    norm = np.linalg.norm(n, axis=-1)
    ok = known & (r <= max_range) & (norm > 0)
    for shift, axis in ((s, 1), (-s, 1), (s, 0), (-s, 0)):
        nb = np.roll(r, shift, axis=axis)
        ok &= (nb > 0) & (np.abs(nb - r) <= max_jump * np.maximum(r, 1e-9))
    ok[:s] = False  # rows do not wrap
    ok[h - s:] = False
    n = n / np.maximum(norm, 1e-300)[..., None]
    facing = np.einsum("hwi,hwi->hw", n, rays)
    n = np.where((facing > 0)[..., None], -n, n)  # towards the camera
    ok &= np.abs(facing) >= 0.1
    return Cloud(depth, confidence, pts, known, np.where(ok[..., None], n, 0.0), ok)


def compose(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``a`` after ``b``: ``X -> R_a (R_b X + t_b) + t_a``, each ``(R (3, 3), t (3,))``."""
    return a[0] @ b[0], a[0] @ b[1] + a[1]


def _project(points: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest ERP pixel ``(v, u)`` (int arrays) of points ``(N, 3)`` in the camera frame."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    lon = np.arctan2(x, z)
    lat = np.arctan2(-y, np.hypot(x, z))
    u = np.floor((lon + math.pi) * (width / (2 * math.pi))).astype(np.int64) % width
    v = np.clip(np.floor((math.pi / 2 - lat) * (height / math.pi)).astype(np.int64), 0, height - 1)
    return v, u


def _source(prev: Cloud, samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points, normals and confidence of about ``samples`` grid-subsampled pixels of ``prev`` with a normal,
    away from the poles (|lat| <= 75 deg, where a column's neighbours are far from parallel)."""
    h, w = prev.depth.shape
    lat = math.pi / 2 - (np.arange(h) + 0.5) * (math.pi / h)
    usable = prev.has_normal & (np.abs(lat) <= math.radians(75))[:, None]
    stride = max(1, int(math.sqrt(max(1, int(usable.sum())) / max(1, samples))))
    sel = np.zeros_like(usable)
    sel[stride // 2::stride, stride // 2::stride] = True
    sel &= usable
    return prev.points[sel], prev.normals[sel], prev.confidence[sel].astype(np.float64)


def _settled(iterates: list[tuple[np.ndarray, np.ndarray]], radius: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The mean pose of ``iterates`` (rotations averaged by SVD) if every one is within ``radius`` (rad, m) of
    it, else None."""
    mean_r = np.sum([r for r, _ in iterates], axis=0)
    u_, _, vt_ = np.linalg.svd(mean_r)
    mean_r = u_ @ vt_
    if np.linalg.det(mean_r) < 0:
        return None
    mean_t = np.mean([t for _, t in iterates], axis=0)
    for r, t in iterates:
        if math.radians(rotation_angle_deg(r @ mean_r.T)) > radius or np.linalg.norm(t - mean_t) > radius:
            return None
    return mean_r, mean_t


def estimate_motion(prev: Cloud, cur: Cloud, init: tuple[np.ndarray, np.ndarray] | None = None, *,
                    samples: int = 20000, max_iterations: int = 40, gate: float = 0.1, min_gate: float = 0.002,
                    min_points: int = 300, min_inlier_fraction: float = 0.25, min_conditioning: float = 1e-3,
                    tolerance: float = 2e-5) -> MotionEstimate:
    """The reference camera's motion from ``prev`` (frame ``k-1``) to ``cur`` (frame ``k``), by robust
    point-to-plane ICP (see the module): ``X_cur = R @ X_prev + t``.

    Args:
        prev, cur: :func:`prepare_cloud` of the two range maps (one ERP size).
        init: the starting motion (e.g. the previous frame's); identity by default.
        samples: about this many source points (a grid subsample of ``prev``'s pixels with a normal).
        max_iterations: steps before giving up (not converged).
        gate: the first steps' gate on |point-to-plane residual| / range; it then shrinks to 3 robust sigmas,
            not below ``min_gate``.
        min_points: fewer source points or inliers than this is a failure.
        min_inlier_fraction: fewer inliers than this fraction of the source points is a failure.
        min_conditioning: a smaller eigenvalue ratio of the scaled normal matrix is degenerate, a failure.
        tolerance: converged when a step moves less than this (rad and m), or when the last
            :data:`CYCLE_WINDOW` iterates stay within :data:`CYCLE_RADIUS` times it of their mean (the
            nearest-pixel association cycling between a few sets; the answer is then that mean).

    Returns a :class:`MotionEstimate`; ``ok`` False says why, nothing is invented.
    """
    if prev.depth.shape != cur.depth.shape:
        raise ValueError(f"range maps of different sizes: {prev.depth.shape} and {cur.depth.shape}")
    h, w = cur.depth.shape
    rot, t = (np.array(init[0], np.float64), np.array(init[1], np.float64)) if init is not None else (np.eye(3), np.zeros(3))
    src, src_n, src_c = _source(prev, samples)
    if len(src) < min_points:
        return MotionEstimate(rot, t, False, f"too few points with a normal ({len(src)} < {min_points})")
    tau = float(gate)
    inl, rmse, cond = 0, float("nan"), float("nan")
    iterates: list[tuple[np.ndarray, np.ndarray]] = []
    for it in range(1, max_iterations + 1):
        p = src @ rot.T + t
        v, u = _project(p, h, w)
        q, n = cur.points[v, u], cur.normals[v, u]
        ok = cur.has_normal[v, u] & (np.einsum("ij,ij->i", src_n @ rot.T, n) >= NORMAL_AGREEMENT)
        rng = np.linalg.norm(q, axis=1)
        res = np.einsum("ij,ij->i", p - q, n)
        rel = np.where(ok, np.abs(res) / np.maximum(rng, 1e-9), np.inf)
        cand = rel <= tau
        if cand.sum() >= min_points:  # the gate follows the inliers' spread, never widens
            sigma = 1.4826 * float(np.median(rel[cand]))
            tau = min(tau, max(3.0 * sigma, min_gate))
        inlier = rel <= tau
        inl = int(inlier.sum())
        if inl < min_points or inl < min_inlier_fraction * len(src):
            return MotionEstimate(rot, t, False, f"too few inliers ({inl} of {len(src)} points)", inl, it)
        pi, ni, ri = p[inlier], n[inlier], rng[inlier]
        wgt = src_c[inlier] * cur.confidence[v[inlier], u[inlier]] + 1e-6
        wgt = wgt / ri ** 2  # residual relative to the range: far points are noisier
        scale = float(np.median(ri))  # rotation columns in metres at the typical range: comparable eigenvalues
        jac = np.concatenate([np.cross(pi, ni) / scale, ni], axis=1)
        hess = jac.T @ (jac * wgt[:, None])
        grad = -jac.T @ (wgt * res[inlier])
        eig = np.linalg.eigvalsh(hess)
        cond = float(eig[0] / max(eig[-1], 1e-300))
        rmse = float(np.sqrt(np.mean(res[inlier] ** 2)))
        if cond < min_conditioning:
            return MotionEstimate(rot, t, False, f"degenerate geometry (conditioning {cond:.1e})", inl, it, rmse, cond)
        step = np.linalg.solve(hess, grad)
        dw, dt = step[:3] / scale, step[3:]
        dr = rotation_from_vector(dw)
        rot, t = dr @ rot, dr @ t + dt
        u_, s_, vt_ = np.linalg.svd(rot)  # stay a rotation
        rot = u_ @ vt_
        if np.linalg.norm(dw) < tolerance and np.linalg.norm(dt) < tolerance:
            return MotionEstimate(rot, t, True, "", inl, it, rmse, cond)
        iterates.append((rot, t))
        settled = _settled(iterates[-CYCLE_WINDOW:], CYCLE_RADIUS * tolerance)
        if len(iterates) >= CYCLE_WINDOW and settled is not None:
            return MotionEstimate(settled[0], settled[1], True, "", inl, it, rmse, cond)
    return MotionEstimate(rot, t, False, f"not converged in {max_iterations} iterations", inl, max_iterations, rmse, cond)


def _splat_ranges(x: np.ndarray, normals: np.ndarray, has_normal: np.ndarray, v: np.ndarray, u: np.ndarray,
                  height: int, width: int) -> np.ndarray:
    """The range of points ``x`` (N, 3) seen from pixel ``(v, u)``'s centre: where a point has a normal that is
    not grazing there, the range of its tangent plane along the centre's ray, if within 5 % of its own range;
    otherwise its own range."""
    r = np.linalg.norm(x, axis=1)
    ray = _rays(height, width)[v, u]
    denom = np.einsum("ij,ij->i", normals, ray)
    plane = np.einsum("ij,ij->i", normals, x) / np.where(np.abs(denom) > 1e-9, denom, 1.0)
    use = has_normal & (np.abs(denom) >= 0.3) & (np.abs(plane - r) <= 0.05 * r)
    return np.where(use, plane, r)


def _zbuffer(lin: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Indices into ``lin``/``r`` of the nearest (smallest ``r``) entry of each distinct pixel ``lin``."""
    order = np.lexsort((r, lin))
    return order[np.unique(lin[order], return_index=True)[1]]


def warp_range(cloud: Cloud, motion: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``cloud``'s range map as seen after ``motion`` (``X_new = R @ X + t``), in the same ERP grid.

    Each known pixel's point is moved and splatted to its nearest pixel; where several land on one pixel the
    nearest wins (z-buffer). Pixels that none landed on and that lie in the 2 x 2 pixels around a point's
    position take the nearest of those points (the holes rounding and a slight magnification leave). A point's
    range at a pixel is that of its tangent plane along the pixel centre's ray where it has a normal that is not
    grazing (it does not sit on the centre), if within 5 % of its own. Returns ``(depth, confidence)``
    ``(H, W)`` float32, 0 where nothing landed."""
    h, w = cloud.depth.shape
    rot, t = np.asarray(motion[0], np.float64), np.asarray(motion[1], np.float64)
    sel = cloud.known
    x = cloud.points[sel] @ rot.T + t
    conf = cloud.confidence[sel]
    n = cloud.normals[sel] @ rot.T
    has_n = cloud.has_normal[sel]
    depth = np.zeros(h * w, np.float32)
    out_conf = np.zeros(h * w, np.float32)
    if not len(x):
        return depth.reshape(h, w), out_conf.reshape(h, w)
    lon = np.arctan2(x[:, 0], x[:, 2])
    lat = np.arctan2(-x[:, 1], np.hypot(x[:, 0], x[:, 2]))
    uf = (lon + math.pi) * (w / (2 * math.pi)) - 0.5  # index coordinates (pixel centres at integers)
    vf = (math.pi / 2 - lat) * (h / math.pi) - 0.5
    # pass 1: the nearest pixel
    u = np.floor(uf + 0.5).astype(np.int64) % w
    v = np.clip(np.floor(vf + 0.5).astype(np.int64), 0, h - 1)
    r = _splat_ranges(x, n, has_n, v, u, h, w)
    lin = v * w + u
    first = _zbuffer(lin, r)
    depth[lin[first]] = r[first]
    out_conf[lin[first]] = conf[first]
    # pass 2: the holes among the 2 x 2 pixels around each point
    u0, v0 = np.floor(uf).astype(np.int64), np.floor(vf).astype(np.int64)
    cand_v, cand_u, cand_i = [], [], []
    for dv in (0, 1):
        for du in (0, 1):
            vv, uu = v0 + dv, (u0 + du) % w
            ok = (vv >= 0) & (vv < h)
            hole = np.zeros(len(x), bool)
            hole[ok] = depth[vv[ok] * w + uu[ok]] == 0
            idx = np.flatnonzero(hole)
            cand_v.append(vv[idx]), cand_u.append(uu[idx]), cand_i.append(idx)
    cv, cu, ci = np.concatenate(cand_v), np.concatenate(cand_u), np.concatenate(cand_i)
    if len(ci):
        rr = _splat_ranges(x[ci], n[ci], has_n[ci], cv, cu, h, w)
        ll = cv * w + cu
        best = _zbuffer(ll, rr)
        depth[ll[best]] = rr[best]
        out_conf[ll[best]] = conf[ci[best]]
    return depth.reshape(h, w), out_conf.reshape(h, w)
