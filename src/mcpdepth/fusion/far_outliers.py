"""Unconfirmed matches far behind every measurement around them in their own segment.

On a repeated texture (a tiled box face) one pair can lock onto the wrong period over much of the face,
left-right consistent and confident; where a face is hidden from one camera, that pair matches the wall behind
it. No second pair confirms those matches, while the pixels among them that two pairs agree on lie on the face.
A match far behind every such measurement nearby, in its own colour segment, is left out of the data the
completion fills from (docs/results.md section aq). Only farther ones: a nearer match is the face's own edge or
an occluder, which the visibility rules judge.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["far_outliers"]


def far_outliers(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, where: np.ndarray, radius: int,
                 ratio: float = 1.5, min_count: int = 20) -> np.ndarray:
    """``(H, W)`` bool: the ``where`` pixels more than ``ratio`` times farther than every measured pixel of their
    segment in their window.

    Args:
        depth: ``(H, W)`` range (m, 0 = none).
        measured: ``(H, W)`` bool, the cross-checked pixels of ``depth``.
        labels: ``(H, W)`` int colour segments (:func:`~mcpdepth.fusion.planes.segment_image`).
        where: ``(H, W)`` bool, the pixels to judge (unconfirmed matches of textured segments).
        radius: half the side of the square window (px); its columns wrap around the 360° seam (ERP), its rows
            end at the poles.
        ratio: how much farther (> 1) than the farthest measurement nearby a judged match must lie.
        min_count: the segment's measured pixels the window must hold (fewer say nothing).
    """
    depth = np.asarray(depth, np.float32)
    measured, where, labels = np.asarray(measured, bool), np.asarray(where, bool), np.asarray(labels)
    if not (depth.shape == measured.shape == where.shape == labels.shape and depth.ndim == 2):
        raise ValueError(f"depth, measured, labels and where must be one (H, W) shape, got {depth.shape}, "
                         f"{measured.shape}, {labels.shape} and {where.shape}")
    if radius < 1 or ratio <= 1 or min_count < 1:
        raise ValueError(f"need radius >= 1, ratio > 1 and min_count >= 1, got {radius}, {ratio}, {min_count}")
    out = np.zeros(depth.shape, bool)
    judged = where & (depth > 0)
    anchors = measured & (depth > 0)
    if not judged.any() or not anchors.any():
        return out
    h, w = depth.shape
    r = min(radius, w)
    wrap = lambda x: np.concatenate([x[:, -r:], x, x[:, :r]], axis=1)  # noqa: E731  (the seam)
    lab, dep, anc, jud = wrap(labels), wrap(depth), wrap(anchors), wrap(judged)
    kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    counted = np.bincount(labels[anchors].ravel(), minlength=int(labels.max()) + 1) >= min_count
    jy, jx = np.nonzero(jud)
    jl = lab[jy, jx]
    order = np.argsort(jl, kind="stable")
    jy, jx, jl = jy[order], jx[order], jl[order]
    segments, starts = np.unique(jl, return_index=True)
    for s, a0, a1 in zip(segments, starts, np.append(starts[1:], len(jl))):
        if not counted[s]:
            continue
        ys, xs = jy[a0:a1], jx[a0:a1]
        # the judged pixels' box grown by the window: every anchor that can reach them
        y0, y1 = max(0, ys.min() - r), min(h, ys.max() + r + 1)
        x0, x1 = max(0, xs.min() - r), min(w + 2 * r, xs.max() + r + 1)
        mine = lab[y0:y1, x0:x1] == s
        a = anc[y0:y1, x0:x1] & mine
        farthest = cv2.dilate(np.where(a, dep[y0:y1, x0:x1], 0.0).astype(np.float32), kernel,
                              borderType=cv2.BORDER_CONSTANT, borderValue=0)
        count = cv2.boxFilter(a.astype(np.float32), -1, (2 * r + 1, 2 * r + 1), normalize=False,
                              borderType=cv2.BORDER_CONSTANT)
        far = jud[y0:y1, x0:x1] & mine & (count >= min_count) & (dep[y0:y1, x0:x1] > ratio * farthest)
        yy, xx = np.nonzero(far)
        out[yy + y0, (xx + x0 - r) % w] = True
    return out
