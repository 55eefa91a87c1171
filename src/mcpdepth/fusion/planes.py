"""Segment planes: one robust plane per colour segment of the reference image, from its measured pixels.

A plain wall is one colour segment (its shading varies slowly), and it is a plane. Where the matcher
measured only its rim (corners, the ceiling line), :func:`~mcpdepth.fusion.completion.complete_range`'s
local fits reach the interior from one side and tilt; one plane fitted to the whole segment's rim is
what the wall is. A plane ``n . X = d`` seen along the unit ray ``r`` has inverse range ``a . r`` with
``a = n / d`` (linear in the ray), so each segment's plane is a RANSAC fit of ``a`` to its measured
pixels' inverse ranges, accepted only when most of them agree with it (curved objects, segments that
straddle two surfaces, and segments with a few biased matches are left to the local fits). A plain
segment's rim pixels carry the range of its edge (a window matcher matches the edge's contrast), so the
refit places them on the nearest edge pixel's ray (docs/results.md section w). A plain segment measured on
one side only (a ceiling lit from one wall) gets its plane from its own data and its neighbours' planes
along their shared edges (:func:`neighbour_planes`, section x). A segment whose data several different planes
fit about as well gets none: the winner would be RANSAC's luck (section z). A plain segment still without a
plane may get a level or vertical one (:mod:`~mcpdepth.fusion.upright`, section aa).

Segments are Felzenszwalb and Huttenlocher's graph segmentation (opencv-contrib's ``ximgproc``). The ERP
seam cuts a wall into two segments, each fitted alone.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from ..geometry.erp import ERP

__all__ = ["segment_image", "segment_interior", "plain_segments", "nearest_edge_pixel", "segment_planes",
           "segment_edges", "neighbour_planes", "occluded_rims"]


def segment_image(image: np.ndarray, sigma: float = 0.8, k: float = 300.0, min_size: int = 200) -> np.ndarray:
    """``(H, W)`` int32 segment labels ``0..n-1`` of an RGB uint8 image ``(H, W, 3)``.

    ``sigma`` is the pre-smoothing (px; it absorbs sensor noise and JPEG), ``k`` the merge threshold
    (larger: larger segments), ``min_size`` the smallest segment (px) at 512 rows, scaled with the area.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"segment_image needs an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    size = max(1, int(round(min_size * (image.shape[0] / 512.0) ** 2)))
    seg = cv2.ximgproc.segmentation.createGraphSegmentation(float(sigma), float(k), size)
    return seg.processImage(np.ascontiguousarray(image[..., ::-1])).astype(np.int32)


def segment_interior(labels: np.ndarray, margin: int) -> np.ndarray:
    """Pixels at least ``margin`` px from another segment (columns wrap): a rim pixel's range may be its neighbour's."""
    edge = np.zeros(labels.shape, bool)
    dx = labels != np.roll(labels, 1, axis=1)
    edge |= dx | np.roll(dx, -1, axis=1)
    dy = labels[1:] != labels[:-1]
    edge[1:] |= dy
    edge[:-1] |= dy
    if margin > 1:
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((2 * margin - 1,) * 2, np.uint8)).astype(bool)
    return ~edge


def plain_segments(image: np.ndarray, labels: np.ndarray, max_gradient: float = 0.6, margin: int = 4,
                   blur: float = 1.0) -> np.ndarray:
    """``(H, W)`` bool: the pixels of segments whose interior is plain in the RGB uint8 ``image`` ``(H, W, 3)``.

    A segment is plain when the median gradient magnitude (gray levels per px, after a ``blur`` px Gaussian
    that damps sensor noise and JPEG) over its pixels ``margin`` px or more inside it is at most
    ``max_gradient``; a segment with no such pixels is not plain. Painted walls sit at the blurred noise's
    floor, below the default; textured surfaces well above it (docs/results.md section w).
    """
    image = np.asarray(image)
    labels = np.asarray(labels)
    if image.shape[:2] != labels.shape:
        raise ValueError(f"image {image.shape} and labels {labels.shape} must have the same size")
    gray = cv2.GaussianBlur(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32),
                            (0, 0), blur)
    magnitude = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)) / 8
    inner = segment_interior(labels, margin).ravel()
    plain = np.zeros(int(labels.max()) + 1, bool)
    for s, idx in enumerate(_segment_pixels(labels)):
        inside = idx[inner[idx]]
        plain[s] = len(inside) > 0 and float(np.median(magnitude.ravel()[inside])) <= max_gradient
    return plain[labels]


def nearest_edge_pixel(labels: np.ndarray, reach: int) -> np.ndarray:
    """``(H * W,)`` flat index of each pixel's nearest segment-edge pixel (a pixel with a 4-neighbour of another
    segment; Euclidean distance, columns wrap), exact for pixels within ``reach`` px of an edge."""
    h, w = labels.shape
    pad = min(int(reach) + 1, w)
    edge = ~segment_interior(labels, 1)
    wide = np.concatenate([edge[:, w - pad:], edge, edge[:, :pad]], axis=1)
    if not wide.any():
        return np.arange(h * w)
    _, nearest = cv2.distanceTransformWithLabels((~wide).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(wide)  # DIST_LABEL_PIXEL numbers the zero pixels 1.. in raster order
    nearest = nearest[:, pad:pad + w] - 1
    return (ys[nearest] * w + np.mod(xs[nearest] - pad, w)).ravel()


@functools.lru_cache(maxsize=2)
def _flat_rays(grid: ERP) -> np.ndarray:
    """``(H * W, 3)`` float64 unit rays of ``grid``'s pixels (from float32, as the planes were fitted), built once
    per grid for every plane pass and read-only."""
    rays = grid.rays(np.float32)[0].reshape(-1, 3).astype(np.float64)
    rays.setflags(write=False)
    return rays


def _perpendicular_basis(direction: np.ndarray) -> np.ndarray:
    """``(3, 2)``: two orthonormal vectors perpendicular to the unit ``direction`` ``(3,)`` (and to each other)."""
    e1 = np.cross(direction, [1.0, 0.0, 0.0] if abs(direction[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(direction, e1)], axis=1)


def _check_shapes(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP) -> None:
    if not (depth.shape == measured.shape == labels.shape == grid.shape):
        raise ValueError(f"depth {depth.shape}, measured {measured.shape} and labels {labels.shape} must all be "
                         f"the grid's {grid.shape}")


def _segment_pixels(labels: np.ndarray):
    """Each segment's flat pixel indices, segment by segment in label order (labels ``0..n-1``)."""
    flat = labels.ravel()
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(int(flat.max()) + 2))
    for s in range(int(flat.max()) + 1):
        yield order[starts[s]:starts[s + 1]]


def _segment_share(labels: np.ndarray, mask: np.ndarray, n: int | None = None) -> np.ndarray:
    """``(n,)`` float: each segment's share of its pixels in ``mask`` (``labels`` and ``mask`` of one shape, any;
    ``n`` segments, default ``labels.max() + 1``; 0 for a segment without pixels)."""
    flat = np.asarray(labels).ravel()
    n = int(flat.max()) + 1 if n is None else n
    return np.bincount(flat, np.asarray(mask, bool).ravel(), n) / np.maximum(np.bincount(flat, None, n), 1)


def _segment_rng(seed: int, labels: np.ndarray, idx: np.ndarray) -> np.random.Generator:
    """RANSAC's generator for the segment whose flat pixel indices are ``idx``: seeded by the pass's ``seed`` and the
    segment's label, so that a segment's planes do not depend on which other segments a pass saw before it."""
    return np.random.default_rng((int(seed), int(np.asarray(labels).ravel()[idx[0]])))


def _open_plain_segments(labels: np.ndarray, accepted: np.ndarray, plain: np.ndarray, data: np.ndarray,
                         min_data: int):
    """For the later plane passes: each plain segment (``plain``, flat bool) not yet ``accepted`` (flat bool,
    read as the pass goes on) with at least ``min_data`` pixels of ``data`` (flat bool): ``(its pixels, its data
    pixels)``, flat indices."""
    for idx in _segment_pixels(labels):
        if len(idx) == 0 or accepted[idx[0]] or not plain[idx[0]]:
            continue
        di = idx[data[idx]]
        if len(di) >= min_data:
            yield idx, di


def _plane_data(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, margin: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """The planes' data, flat: the measured pixels ``margin`` px or more inside their segment (bool) and their
    inverse ranges (0 elsewhere)."""
    data = (measured & (depth > 0) & np.isfinite(depth) & segment_interior(labels, margin)).ravel()
    return data, np.where(data, 1.0 / np.where(data, depth.ravel(), 1.0), 0.0)


def _edge_rays(labels: np.ndarray, rays: np.ndarray, edge_rim: int) -> np.ndarray:
    """``(H * W, 3)``: each pixel's ray for a plain segment's refit, its nearest edge pixel's within ``edge_rim``
    px of its segment's edge (the window matcher took the edge's disparity there), its own elsewhere."""
    on_rim = (~segment_interior(labels, edge_rim)).ravel()
    return np.where(on_rim[:, None], rays[nearest_edge_pixel(labels, edge_rim)], rays)


def _probe_rays(rays: np.ndarray, idx: np.ndarray, probes: int) -> np.ndarray:
    """About ``probes`` of a segment's rays (every k-th of its pixels ``idx``), on which rival planes are
    compared."""
    return rays[idx[:: max(1, len(idx) // probes)]]


def _log_ratio(plane_inv: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """``log(measured range / plane range)`` from inverse ranges (> 0: the measurement lies behind the plane)."""
    return np.log(np.maximum(plane_inv, 1e-12)) - np.log(inv)


def _ransac_plane(x: np.ndarray, y: np.ndarray, rng: np.random.Generator, hypotheses: int, max_samples: int,
                  tolerance: float, behind_weight: float = 0.0, weights: np.ndarray | None = None,
                  probe: np.ndarray | None = None, max_rival: float = 0.0, distinct: float = 0.1
                  ) -> np.ndarray | None:
    """The plane ``a`` (inverse range ``a . ray``) of 3-pixel samples that scores best on rays ``x`` ``(n, 3)``
    with inverse ranges ``y`` ``(n,)`` (:func:`_best_plane`; None also when no sample's rays fix a plane). With
    ``weights`` ``(n,)``, samples are drawn and inliers counted in proportion to them."""
    score = _scoring_pixels(len(x), max_samples, rng)
    if weights is None:
        pick = rng.integers(0, len(x), (hypotheses, 3))
    else:
        pick = rng.choice(len(x), (hypotheses, 3), p=weights / weights.sum())
    r, b = x[pick], y[pick]  # (k, 3, 3) rays and (k, 3) inverse ranges
    # Cramer's rule for a . r_i = b_i: a = sum_i b_i (r_j x r_k) / det, a few vector products for all samples
    c = np.stack([np.cross(r[:, 1], r[:, 2]), np.cross(r[:, 2], r[:, 0]), np.cross(r[:, 0], r[:, 1])], axis=1)
    det = np.einsum("ki,ki->k", r[:, 0], c[:, 0])
    ok = np.abs(det) > 1e-6  # three rays far enough apart to fix a plane
    if not ok.any():
        return None
    a = np.einsum("kj,kji->ki", b[ok], c[ok]) / det[ok, None]  # (n, 3)
    return _best_plane(x, y, a, score, tolerance, behind_weight, weights, probe, max_rival, distinct)


def _segment_ransac(x: np.ndarray, y: np.ndarray, rng: np.random.Generator, rays: np.ndarray, idx: np.ndarray,
                    hypotheses: int, max_samples: int, tolerance: float, probes: int, max_rival: float
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """One segment's RANSAC plane from its data (rays ``x`` ``(n, 3)``, inverse ranges ``y``), with the rival
    test over about ``probes`` of its pixels ``idx`` (flat indices into ``rays``), and its inliers ``(n,)`` bool
    (log range within ``tolerance``); None when the data pick no plane."""
    best = _ransac_plane(x, y, rng, hypotheses, max_samples, tolerance, probe=_probe_rays(rays, idx, probes),
                         max_rival=max_rival)
    if best is None:
        return None
    pred = x @ best
    return best, (pred > 0) & (np.abs(_log_ratio(pred, y)) < tolerance)


def _scoring_pixels(n: int, max_samples: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``max_samples`` of ``n`` data pixels, drawn with ``rng``, on which candidate planes are scored."""
    return rng.choice(n, max_samples, replace=False) if n > max_samples else np.arange(n)


def _best_plane(x: np.ndarray, y: np.ndarray, a: np.ndarray, score: np.ndarray, tolerance: float,
                behind_weight: float = 0.0, weights: np.ndarray | None = None, probe: np.ndarray | None = None,
                max_rival: float = 0.0, distinct: float = 0.1, rivals: bool = False):
    """Of the candidate planes ``a`` ``(k, 3)``, the one that scores best on the data pixels ``score`` (indices)
    of rays ``x`` ``(n, 3)`` with inverse ranges ``y`` ``(n,)``: its inliers (log range within ``tolerance``),
    less ``behind_weight`` times the data it puts farther than the plane; inliers count by ``weights`` ``(n,)``
    when given.

    With ``probe`` rays ``(m, 3)`` (the segment's pixels) and ``max_rival`` > 0, None when the data do not pick
    one plane: a candidate that differs from the best one over ``probe`` (median log range more than
    ``distinct`` apart) scores at least ``max_rival`` times as well (data along one line fit every plane through
    it, and which of them wins is the draw's luck).

    ``rivals``: return ``(plane, rivals)`` instead: ``(best, None)`` when the data pick it, ``(None, r)`` when they
    do not, ``r`` ``(k, 3)`` the candidates scoring at least ``max_rival`` times as well as the best (itself
    included)."""
    pred = x[score] @ a.T
    # |log(y / pred)| < tolerance as bounds on pred: no logarithm of the (samples, candidates) matrix
    ys = y[score][:, None]
    low, high = ys * np.exp(-tolerance), ys * np.exp(tolerance)
    inliers = (pred > low) & (pred < high)
    votes = (inliers.sum(0) if weights is None else weights[score] @ inliers).astype(np.float64)
    if behind_weight:  # the measurement lies more than the tolerance behind the plane
        votes -= behind_weight * (pred > high).sum(0)
    best = int(votes.argmax())
    if probe is not None and max_rival > 0 and votes[best] > 0:
        on = np.maximum(probe @ a.T, 1e-12)  # (m, k) each candidate's inverse range over the segment
        apart = np.median(np.abs(np.log(on) - np.log(on[:, best:best + 1])), axis=0) > distinct
        if apart.any() and votes[apart].max() >= max_rival * votes[best]:
            return (None, a[votes >= max_rival * votes[best]]) if rivals else None
    return (a[best], None) if rivals else a[best]


def segment_planes(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, tolerance: float = 0.05,
                   min_inliers: int = 200, min_inlier_fraction: float = 0.6, min_data_fraction: float = 0.02,
                   margin: int = 3, hypotheses: int = 200,
                   max_samples: int = 4000, seed: int = 0, extent: float = 0.0, edge_rim: int = 0,
                   plain: np.ndarray | None = None, max_rival: float = 0.9, probes: int = 256,
                   hull_margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Each segment's plane range at its pixels, where the segment's measured pixels fit one plane.

    Args:
        depth: ``(H, W)`` range (m, 0 = unknown) in ``grid``.
        measured: ``(H, W)`` bool, the pixels whose range is a measurement (the data).
        labels: ``(H, W)`` int segment labels (:func:`segment_image`).
        grid: the ERP grid of all three (its rays define the plane model).
        tolerance: a measured pixel is an inlier when its log range is within this of the plane's.
        min_inliers, min_inlier_fraction: a plane is accepted with at least this many inliers and this
            fraction of the segment's data (its measured pixels ``margin`` px or more inside it).
        min_data_fraction: a segment whose data cover less of it than this is left alone: its plane would
            be extrapolated from a corner (a segment that merged several surfaces, measured on one).
        margin: data pixels keep this distance (px) from other segments.
        hypotheses: RANSAC samples of 3 pixels per segment (seeded: the result is deterministic).
        max_samples: at most this many data pixels score the hypotheses (the inliers' refit uses all).
        extent: a plane fills only pixels whose plane range lies within this factor of its inliers' ranges
            (0 = anywhere).
        edge_rim: on a plain segment (``plain``, ``(H, W)`` bool, e.g. :func:`plain_segments`; every segment
            when None), the refit puts each inlier within this many px of the segment's edge on the ray of
            its nearest edge pixel: the window matcher gave it the edge's disparity, and at a wall's corners
            the edge is farther than the pixel, so on the pixel's own ray the plane comes out behind the wall
            (0 = off). RANSAC's choice of inliers is made on the pixels' own rays either way; a textured
            segment's matches are its own and keep their rays.
        max_rival, probes: a segment is left alone when a RANSAC sample whose plane differs from the best one
            (median log range over ``probes`` of its pixels more than 0.1 apart) scores at least ``max_rival``
            times as well: its data do not pick a plane (data along one line fit every plane turned about
            it), and which one won would be the draw's luck (0 = off; docs/results.md section z).
        hull_margin: a plain segment's plane (``plain``; every segment's when None) fills only its pixels within
            its inliers' convex hull on the sphere, grown by this share of its size, or nearer than all its inliers
            (:func:`_plane_fill`; None: the whole segment). A plain segment that joins two faces of a building,
            or two buildings, measured on one, keeps the other for the local fits; a textured segment's matches
            mostly cover it (docs/results.md section af).

    Returns:
        ``(plane_range, accepted)``: ``(H, W)`` float32 range of the accepted planes (0 elsewhere, and where
        a plane is behind the camera), ``(H, W)`` bool the pixels of accepted segments.
    """
    depth = np.asarray(depth, np.float32)
    measured = np.asarray(measured, bool)
    labels = np.asarray(labels)
    _check_shapes(depth, measured, labels, grid)
    rays = _flat_rays(grid)
    data, inv = _plane_data(depth, measured, labels, margin)
    plain = np.ones(labels.size, bool) if plain is None else np.asarray(plain, bool).ravel()
    if edge_rim > 0:
        edge_rays = _edge_rays(labels, rays, edge_rim)
    out = np.zeros(labels.size, np.float32)
    accepted = np.zeros(labels.size, bool)
    for idx in _segment_pixels(labels):
        di = idx[data[idx]]
        if len(di) < max(min_inliers, min_data_fraction * len(idx)):
            continue
        rng = _segment_rng(seed, labels, idx)
        x, y = rays[di], inv[di]
        fit = _segment_ransac(x, y, rng, rays, idx, hypotheses, max_samples, tolerance, probes, max_rival)
        if fit is None:
            continue
        best, inliers = fit
        if inliers.sum() < min_inliers or inliers.mean() < min_inlier_fraction:
            continue
        if edge_rim > 0 and plain[idx[0]]:  # a plain segment's rim was matched where its edge is
            x = edge_rays[di]
        best, *_ = np.linalg.lstsq(x[inliers], y[inliers], rcond=None)  # refit on all the inliers
        p = rays[idx] @ best
        front = _plane_fill(p, y[inliers], x[inliers], rays[idx], extent, hull_margin if plain[idx[0]] else None)
        out[idx[front]] = 1.0 / p[front]
        accepted[idx] = True
    return out.reshape(grid.shape), accepted.reshape(grid.shape)


def _within_extent(plane_inv: np.ndarray, inlier_inv: np.ndarray, extent: float) -> np.ndarray:
    """Where a plane (inverse ranges ``plane_inv``) is in front of the camera and, with ``extent`` > 0, within
    that factor of its inliers' ranges: past them it may be another surface."""
    front = plane_inv > 0
    if extent > 0:
        r_in = 1.0 / inlier_inv
        front &= (plane_inv * r_in.max() * extent > 1.0) & (plane_inv * r_in.min() / extent < 1.0)
    return front


def _plane_fill(plane_inv: np.ndarray, inlier_inv: np.ndarray, inlier_rays: np.ndarray, rays: np.ndarray,
                extent: float, hull_margin: float | None) -> np.ndarray:
    """``(m,)`` bool: where a segment's plane fills its pixels (``rays`` ``(m, 3)``, the plane's inverse ranges
    ``plane_inv`` there): in front of the camera and within ``extent`` of its inliers (inverse ranges
    ``inlier_inv``, rays ``inlier_rays`` ``(n, 3)``; :func:`_within_extent`), and with ``hull_margin`` also inside
    their convex hull grown by that share (:func:`_within_hull`), or nearer than all of them: pixels toward the
    foot of the camera's perpendicular on the plane, where data along a surface's far edges leave its middle
    open (docs/results.md section af)."""
    fill = _within_extent(plane_inv, inlier_inv, extent)
    if hull_margin is not None:
        support = inlier_rays / np.linalg.norm(inlier_rays, axis=1, keepdims=True)
        fill &= _within_hull(support, rays, hull_margin) | (plane_inv >= inlier_inv.max())
    return fill


def segment_edges(labels: np.ndarray) -> np.ndarray:
    """``(n, 2)`` flat pixel indices ``(p, q)`` of 4-neighbours in different segments, each pair in both orders
    (columns wrap: the ERP seam is no edge of the scene)."""
    h, w = labels.shape
    idx = np.arange(h * w).reshape(h, w)
    flat = labels.ravel()
    pairs = []
    for a, b in ((idx, np.roll(idx, -1, axis=1)), (idx[:-1], idx[1:])):
        a, b = a.ravel(), b.ravel()
        cut = flat[a] != flat[b]
        pairs.append(np.stack([a[cut], b[cut]], axis=1))
    one_way = np.concatenate(pairs)
    return np.concatenate([one_way, one_way[:, ::-1]])


def _plane_coefficients(plane: np.ndarray, accepted: np.ndarray, labels: np.ndarray, rays: np.ndarray,
                        samples: int = 64) -> dict[int, np.ndarray]:
    """Each accepted segment's plane ``a`` back from its range map (exact: at most ``samples`` pixels each)."""
    pr, acc = plane.ravel(), accepted.ravel()
    out = {}
    for s, idx in enumerate(_segment_pixels(labels)):
        if len(idx) == 0 or not acc[idx[0]]:
            continue
        idx = idx[pr[idx] > 0]
        if len(idx) >= 3:
            idx = idx[:: max(1, len(idx) // samples)]
            out[s] = np.linalg.lstsq(rays[idx], 1.0 / pr[idx], rcond=None)[0]
    return out


def _rim_matches(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, rim: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat ``(on the rim, farther inside, inverse range)``: a segment's measured pixels (finite, > 0) within
    ``rim`` px of its edge, those farther inside, and every measured pixel's inverse range (0 elsewhere)."""
    flat_depth = np.asarray(depth, np.float32).ravel()
    known = np.asarray(measured, bool).ravel() & (flat_depth > 0) & np.isfinite(flat_depth)
    on_rim = (~segment_interior(labels, rim)).ravel()
    inv = np.where(known, 1.0 / np.where(known, flat_depth, 1.0), 0.0)
    return known & on_rim, known & ~on_rim, inv


def _crease_data(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, rays: np.ndarray, rim: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The crease check's flat inputs: ``(measured pixels within rim px of their segment's edge, every measured
    pixel's inverse range, each pixel's nearest edge ray)`` (:func:`_crease_contradicts`)."""
    on_rim, _, inv = _rim_matches(depth, measured, labels, rim)
    return on_rim, inv, _edge_rays(labels, rays, rim)


def _crease_contradicts(plane: np.ndarray, idx: np.ndarray, creases: tuple[np.ndarray, np.ndarray, np.ndarray],
                        min_data: int, tolerance: float, min_fit: float) -> bool:
    """Whether fewer than ``min_fit`` of the segment's (flat pixels ``idx``) crease matches (``creases`` from
    :func:`_crease_data`, at least ``min_data`` of them, else False) lie within ``tolerance`` (log range) of
    ``plane`` ``(3,)``: at its creases a plain segment's matches lie on its own plane."""
    on_rim, inv, edge_rays = creases
    ri = idx[on_rim[idx]]
    if len(ri) < min_data:
        return False
    q = edge_rays[ri] @ plane
    return bool(((q > 0) & (np.abs(_log_ratio(q, inv[ri])) < tolerance)).mean() < min_fit)


def _edge_share(labels: np.ndarray, mask: np.ndarray, name: str = "mask") -> np.ndarray:
    """``(n,)`` float: each segment's share of its edge (4-neighbour pairs across it, :func:`segment_edges`) whose
    other side lies in ``mask`` ``(H, W)`` bool (0 for a segment without edges); a ValueError naming ``name``
    if the shapes differ."""
    mask = np.asarray(mask, bool)
    if mask.shape != labels.shape:
        raise ValueError(f"{name} must be {labels.shape} like labels, got {mask.shape}")
    p, q = segment_edges(labels).T
    flat = labels.ravel()
    n = int(flat.max()) + 1
    count = np.bincount(flat[p], minlength=n)
    return np.bincount(flat[p], weights=mask.ravel()[q], minlength=n) / np.maximum(count, 1)


def _hull_share(support: np.ndarray, rays: np.ndarray, margin: float = 0.1, size: int = 512) -> float:
    """The share of unit ``rays`` ``(m, 3)`` inside the convex hull of the unit ``support`` rays ``(n, 3)``
    (:func:`_within_hull`): a plane through support on one side of a segment is extrapolated."""
    return float(_within_hull(support, rays, margin, size).mean()) if len(rays) else 0.0


def _within_hull(support: np.ndarray, rays: np.ndarray, margin: float = 0.1, size: int = 512) -> np.ndarray:
    """``(m,)`` bool: which unit ``rays`` ``(m, 3)`` lie inside the convex hull of the unit ``support`` rays
    ``(n, 3)``, grown by ``margin`` of its size, in the gnomonic view centred on the rays' mean, or on the
    support's where the rays surround the sphere (their mean shorter than 0.2): rays more than about 78 degrees
    from the centre count as outside; all are outside with fewer than 3 support rays in view."""
    inside = np.zeros(len(rays), bool)
    centre = rays.mean(0)
    if np.linalg.norm(centre) < 0.2 and len(support):  # rays all around the sphere: no view holds them, the
        centre = support.mean(0)  # support's does what it can
    centre /= max(float(np.linalg.norm(centre)), 1e-12)
    e1, e2 = _perpendicular_basis(centre).T

    def view(r):
        return np.stack([r @ e1, r @ e2], axis=1) / (r @ centre)[:, None]

    seen = rays @ centre > 0.2
    s2, p2 = view(support[support @ centre > 0.2]), view(rays[seen])
    if len(s2) < 3 or len(p2) == 0:
        return inside
    lo = np.minimum(s2.min(0), p2.min(0))
    scale = (size - 1) / max(float((np.maximum(s2.max(0), p2.max(0)) - lo).max()), 1e-12)
    hull = cv2.convexHull(np.round((s2 - lo) * scale).astype(np.int32).reshape(-1, 1, 2))
    raster = np.zeros((size, size), np.uint8)
    cv2.fillConvexPoly(raster, hull, 1)
    grow = max(1, int(round(margin * np.sqrt(max(cv2.contourArea(hull), 1.0)))))
    # grown by a disc: the exact distance to the hull costs the same for any growth, a dilation grows with it
    near = cv2.distanceTransform(1 - raster, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= grow
    q = np.clip(np.round((p2 - lo) * scale).astype(np.int64), 0, size - 1)
    inside[seen] = near[q[:, 1], q[:, 0]]
    return inside


def neighbour_planes(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP, plane: np.ndarray,
                     accepted: np.ndarray, plain: np.ndarray, tolerance: float = 0.05, min_data: int = 50,
                     min_inliers: int = 200, min_inlier_fraction: float = 0.6, own_weight: float = 2.0,
                     min_edge: int = 5, min_hull_share: float = 0.8, margin: int = 3, hypotheses: int = 2000,
                     max_samples: int = 6000, seed: int = 1, extent: float = 0.0, edge_rim: int = 0,
                     own_tolerance: float = 0.1, max_rival: float = 0.9, probes: int = 256,
                     min_rim_fit: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A second plane pass over the plain segments :func:`segment_planes` left without one: their own data
    plus, along each edge they share with a segment that has a plane, that plane's range on the ray between
    each pair of edge pixels (where the edge is).

    A plane through a ceiling measured on one side only tilts; but the ceiling meets its walls along lines
    that lie on the walls' planes as well as on its own (docs/results.md section x).

    Args:
        depth, measured, labels, grid, margin, extent, edge_rim: as for :func:`segment_planes` (the data are
            the measured pixels ``margin`` px inside their segment; rim data are placed on their edge's ray).
        plane, accepted: :func:`segment_planes`' output (the neighbours' planes; returned with the new ones).
        plain: ``(H, W)`` bool, the segments this pass may give a plane (:func:`plain_segments`).
        min_data: a segment needs this many data pixels of its own.
        own_weight, min_edge: RANSAC draws and counts each neighbour's edge (of at least ``min_edge`` px) as one
            unit and the segment's own data as ``own_weight`` units, whatever their pixel counts: a long edge
            with one wall does not outvote three short ones, and a neighbour cannot outvote the data.
        min_inliers, min_inlier_fraction, own_tolerance: the plane needs this many inliers in all (within
            ``tolerance``), and this share of the segment's own data within ``own_tolerance`` of it in log
            range (a plane its own measurements do not support is a neighbour's, e.g. an occluder's; a plain
            surface's matches scatter more widely than ``tolerance``).
        min_hull_share: at least this share of the segment's pixels must lie within its inliers' convex hull
            on the sphere (grown by a tenth): support along one edge leaves the plane free to turn about it.
        hypotheses, max_samples, seed: RANSAC samples, scoring pixels and seed (deterministic).
        max_rival, probes: as for :func:`segment_planes` (a rival plane scoring this well: no plane).
        min_rim_fit: where the segment has at least ``min_data`` measured pixels within ``margin`` px of its edge
            (on their edge's rays), this share of them must lie within ``own_tolerance`` of the plane: at the
            segment's creases its matches lie on its plane, and a plane they contradict is a neighbour's
            extrapolated (docs/results.md section ap). 0 = no check.

    Returns:
        ``(plane_range, accepted)`` as :func:`segment_planes`, with the new planes added.
    """
    depth = np.asarray(depth, np.float32)
    measured = np.asarray(measured, bool)
    labels = np.asarray(labels)
    _check_shapes(depth, measured, labels, grid)
    plain = np.asarray(plain, bool).ravel()
    rays = _flat_rays(grid)
    out, acc = np.asarray(plane, np.float32).ravel().copy(), np.asarray(accepted, bool).ravel().copy()
    coefficients = _plane_coefficients(out.reshape(labels.shape), acc.reshape(labels.shape), labels, rays)
    flat = labels.ravel()
    n_segments = int(flat.max()) + 1
    has_plane = np.zeros(n_segments, bool)
    has_plane[list(coefficients)] = True
    edges = segment_edges(labels)
    edges = edges[has_plane[flat[edges[:, 1]]] & ~has_plane[flat[edges[:, 0]]]]
    edges = edges[np.argsort(flat[edges[:, 0]], kind="stable")]
    starts = np.searchsorted(flat[edges[:, 0]], np.arange(n_segments + 1))
    data, inv = _plane_data(depth, measured, labels, margin)
    own_rays = _edge_rays(labels, rays, edge_rim) if edge_rim > 0 else rays  # as in segment_planes
    creases = _crease_data(depth, measured, labels, rays, margin) if min_rim_fit > 0 and margin >= 1 else None
    for s, idx in enumerate(_segment_pixels(labels)):
        if has_plane[s] or not plain[idx[0]] or starts[s + 1] == starts[s]:
            continue
        rng = _segment_rng(seed, labels, idx)
        di = idx[data[idx]]
        if len(di) < min_data:
            continue
        x, y = own_rays[di], inv[di]
        mine, across = edges[starts[s]:starts[s + 1]].T
        theirs = flat[across]
        a = np.stack([coefficients[t] for t in theirs])
        bx = rays[mine] + rays[across]  # the edge lies between the two pixels: both planes meet there
        bx /= np.linalg.norm(bx, axis=1, keepdims=True)
        by = np.einsum("ij,ij->i", bx, a)
        source = np.concatenate([np.full(len(y), -1), theirs])  # -1: the segment's own data
        xs, ys = np.concatenate([x, bx]), np.concatenate([y, by])
        keys, which, counts = np.unique(source, return_inverse=True, return_counts=True)
        units = np.where(keys < 0, own_weight, np.where(counts >= min_edge, 1.0, 0.0))
        weights = (units / counts)[which]
        usable = (ys > 0) & (weights > 0)
        xs, ys, weights, source = xs[usable], ys[usable], weights[usable], source[usable]
        best = _ransac_plane(xs, ys, rng, hypotheses, max_samples, tolerance, weights=weights,
                             probe=_probe_rays(rays, idx, probes), max_rival=max_rival)
        if best is None:
            continue
        p = xs @ best
        inliers = (p > 0) & (np.abs(_log_ratio(p, ys)) < tolerance)
        own = source < 0
        fits_own = (p[own] > 0) & (np.abs(_log_ratio(p[own], ys[own])) < own_tolerance)
        if inliers.sum() < min_inliers or fits_own.mean() < min_inlier_fraction or not inliers[~own].any():
            continue
        w = np.sqrt(weights[inliers])
        best, *_ = np.linalg.lstsq(xs[inliers] * w[:, None], ys[inliers] * w, rcond=None)  # weighted refit
        if _hull_share(xs[inliers] / np.linalg.norm(xs[inliers], axis=1, keepdims=True), rays[idx]) < min_hull_share:
            continue
        if creases is not None and _crease_contradicts(best, idx, creases, min_data, own_tolerance, min_rim_fit):
            continue
        p = rays[idx] @ best
        front = _within_extent(p, ys[inliers], extent)
        out[idx[front]] = 1.0 / p[front]
        acc[idx] = True
    return out.reshape(grid.shape), acc.reshape(grid.shape)


def occluded_rims(depth: np.ndarray, measured: np.ndarray, labels: np.ndarray, grid: ERP,
                  far_segment: np.ndarray | None = None, front: float = 0.3, rim: int = 10, owner_radius: int = 12,
                  owner_margin: int = 4, max_measured_share: float = 0.5, tolerance: float = 0.05,
                  behind_weight: float = 2.0, max_behind: float = 0.1, min_inliers: int = 100,
                  owner_tolerance: float = 0.05, hypotheses: int = 300, max_samples: int = 4000,
                  seed: int = 0) -> np.ndarray:
    """``(H, W)`` bool: measured pixels on a plain segment's rim that carry the range of the surface in front of it.

    A window matcher gives a plain surface's pixels beside an occluding edge the edge's disparity, that of
    the near side; every pair does, so they agree, and the completion spreads that range over the plain
    surface behind. Such a pixel is told by three things (docs/results.md section v):

    - its segment is plain: the matcher measured at most ``max_measured_share`` of it;
    - it lies within ``rim`` px of the segment's edge and more than ``front`` (relative) nearer than the
      segment's far plane: a RANSAC plane of the segment's measured pixels that counts the data behind it
      ``behind_weight`` times against it (a surface's own measurements cannot lie behind it; an occluder's
      lie in front), accepted with ``min_inliers`` and at most ``max_behind`` of the data behind it;
    - within ``owner_radius`` px another segment, not one that sees far (``far_segment`` > 0, a sky: the
      skyline's matches along its rim are not its own), has measured pixels ``owner_margin`` px or more
      inside it at its range (within ``owner_tolerance`` in log range): the occluder it took its range from.

    Pixel sizes are in the output grid, for pairs twice its height (the default); columns wrap.
    """
    depth = np.asarray(depth, np.float32)
    measured = np.asarray(measured, bool) & (depth > 0)
    labels = np.asarray(labels)
    _check_shapes(depth, measured, labels, grid)
    rays = _flat_rays(grid)
    data = measured.ravel()
    on_rim = (~segment_interior(labels, rim)).ravel()
    inv = np.where(data, 1.0 / np.where(data, depth.ravel(), 1.0), 0.0)
    flagged = np.zeros(labels.size, bool)
    for idx in _segment_pixels(labels):
        di = idx[data[idx]]
        if len(di) < min_inliers or len(di) > max_measured_share * len(idx):
            continue
        rng = _segment_rng(seed, labels, idx)
        x, y = rays[di], inv[di]
        best = _ransac_plane(x, y, rng, hypotheses, max_samples, tolerance, behind_weight)
        if best is None:
            continue
        p = x @ best
        off = _log_ratio(p, y)
        inliers = (p > 0) & (np.abs(off) < tolerance)
        if inliers.sum() < min_inliers or ((p > 0) & (off > tolerance)).mean() > max_behind:
            continue
        best, *_ = np.linalg.lstsq(x[inliers], y[inliers], rcond=None)
        p = x @ best
        off = _log_ratio(p, y)
        flagged[di[(p > 0) & (off < -np.log1p(front)) & on_rim[di]]] = True
    flagged = flagged.reshape(grid.shape)
    owners = segment_interior(labels, owner_margin) & measured
    if far_segment is not None:
        owners &= ~(np.asarray(far_segment) > 0)
    return flagged & _owner_nearby(flagged, depth, labels, owners, owner_radius, owner_tolerance)


def _owner_nearby(query: np.ndarray, depth: np.ndarray, labels: np.ndarray, owners: np.ndarray, radius: int,
                  tolerance: float, chunk: int = 4096) -> np.ndarray:
    """``query`` pixels with an ``owners`` pixel of another segment within ``radius`` px (a square; rows
    clamp, columns wrap) whose log range is within ``tolerance`` of theirs."""
    h, w = depth.shape
    ys, xs = np.nonzero(query)
    out = np.zeros(query.shape, bool)
    off = np.arange(-radius, radius + 1)
    dy, dx = (o.ravel() for o in np.meshgrid(off, off, indexing="ij"))
    log_d = np.log(np.maximum(depth, 1e-6))
    for s in range(0, len(ys), chunk):
        y, x = ys[s:s + chunk, None], xs[s:s + chunk, None]
        yy, xx = np.clip(y + dy, 0, h - 1), np.mod(x + dx, w)
        near = owners[yy, xx] & (labels[yy, xx] != labels[y, x]) & (np.abs(log_d[yy, xx] - log_d[y, x]) < tolerance)
        hit = near.any(1)
        out[ys[s:s + chunk][hit], xs[s:s + chunk][hit]] = True
    return out
