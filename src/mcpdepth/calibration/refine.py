"""Self-calibration: refine each camera's rotation and baseline direction from the rig's own images.

In a pair rectified on a cylinder around its baseline, a correct calibration puts every scene point on the
same row (angle ``theta`` about the baseline) in both images, whatever its depth: the two rays and the
baseline are coplanar. So each feature match between two cameras gives one residual, the signed angle about
the baseline between the planes (baseline, left ray) and (baseline, right ray); in pixels of an
``H``-row pair it is that angle times ``H / 2π``, the match's row difference.

:func:`refine_rig` detects SIFT features in every pair rectified with the given rig, matches them (ratio
test, within a row window), turns the matches into rays in each camera's own frame, and minimizes the
residuals (Gauss-Newton with Tukey weights, cut at ``huber_px`` at most) over, for every camera but the
reference:

- a rotation ``R' = exp([w]x) R`` (3 parameters);
- a move of its centre ``p' = p + d`` (3 parameters) under a Gaussian prior of ``position_prior_m`` (the
  few millimetres a measured rig is off): this turns the baseline directions. The rig's size is not
  observable from images (the scene could be any size): the prior holds the lengths at the given ones
  where the images do not pull (they only can through the rig's shape), so the scale of every range
  stays the rig file's.

Far points fix the rotations (their rays do not depend on where the cameras are); near points also fix the
baseline directions. A camera seen in fewer than ``min_matches`` matches keeps its calibration; a parameter
whose standard error (from the Gauss-Newton normal matrix and the residuals' spread) exceeds its bound
(``max_rotation_std_deg``, ``max_position_std_m``) is not fixed by the images and is dropped (the camera's
baseline direction first, then the camera); the refinement is applied only if the images reject "no
correction" (a chi-square test, ``min_evidence_z`` and ``evidence_factor``) and it lowers the robust cost.
Nothing is invented where the images say nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry.rotation import rotation_angle_deg
from ..pairs import pair_projection, rectification_map, rectify_pair
from ..rig import Camera, Rig

__all__ = ["PairMatches", "Refinement", "pair_feature_matches", "refine_rig", "row_residuals", "rotation_angle_deg"]


@dataclass(frozen=True)
class PairMatches:
    """Feature matches of one pair as unit rays ``(N, 3)`` in each camera's own frame, and their pixels."""

    pair: str
    left: str
    right: str
    rays_left: np.ndarray
    rays_right: np.ndarray
    pixels_left: np.ndarray   # (N, 2) (column, row) in the rectified left image
    pixels_right: np.ndarray
    pair_height: int


@dataclass
class Refinement:
    """The result of :func:`refine_rig`.

    ``rig`` is the refined rig (the given one where nothing was applied); per camera, ``rotation_deg`` and
    ``position_mm`` are the corrections applied (0 where kept) and ``rotation_std_deg`` their standard error;
    ``row_error_px`` maps pair names to (median, 90th percentile) of |row difference| before and after,
    in pixels of ``pair_height``-row pairs; ``notes`` say what was kept and why.
    """

    rig: Rig
    applied: bool
    rotation_deg: dict[str, float] = field(default_factory=dict)
    position_mm: dict[str, float] = field(default_factory=dict)
    rotation_std_deg: dict[str, float] = field(default_factory=dict)
    row_error_px: dict[str, tuple[tuple[float, float], tuple[float, float]]] = field(default_factory=dict)
    matches: dict[str, int] = field(default_factory=dict)
    pair_height: int = 512
    notes: list[str] = field(default_factory=list)
    evidence: float = 0.0

    def summary(self) -> str:
        """One line: the correction per camera in degrees (and mm), or why none was applied."""
        if not self.applied:
            return "self-calibration: kept the given calibration (" + "; ".join(self.notes or ["no change"]) + ")"
        parts = [f"{name} {self.rotation_deg[name]:.3f}° ±{self.rotation_std_deg.get(name, 0.0):.3f}"
                 + (f", {self.position_mm[name]:.1f} mm" if self.position_mm.get(name) else "")
                 for name in self.rotation_deg]
        extra = f" ({'; '.join(self.notes)})" if self.notes else ""
        return "self-calibration: " + ", ".join(parts) + extra


#: SIFT's contrast threshold (OpenCV's default 0.04): low-contrast keypoints are most of the matches on
#: weakly textured walls and ceilings, whose rows fix the rotation about the rig's normal best; the
#: chi-square gate still leaves exact rigs untouched (measured in docs/results.md section h)
SIFT_CONTRAST = 0.005


def _gray(image: np.ndarray) -> np.ndarray:
    image = np.ascontiguousarray(image)
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def _brightness_matched(gl: np.ndarray, gr: np.ndarray, pl: np.ndarray, pr: np.ndarray) -> np.ndarray:
    """``gr`` with the gain and offset that map it onto ``gl`` at the matched points (5x5 means, least
    squares): two cameras' exposure differences would otherwise bias Lucas-Kanade, which assumes the same
    brightness in both images. Fitted on the matches, not on the whole images, whose contents differ."""
    if len(pl) < 20:
        return gr
    ml, mr = (cv2.blur(g.astype(np.float32), (5, 5)) for g in (gl, gr))
    il, ir = np.rint(pl).astype(int), np.rint(pr).astype(int)
    a = mr[np.clip(ir[:, 1], 0, gr.shape[0] - 1), np.clip(ir[:, 0], 0, gr.shape[1] - 1)]
    b = ml[np.clip(il[:, 1], 0, gl.shape[0] - 1), np.clip(il[:, 0], 0, gl.shape[1] - 1)]
    if float(a.std()) < 1.0:
        return gr
    gain, offset = np.polyfit(a, b, 1)
    if not 0.5 < gain < 2.0:
        return gr
    return np.clip(gain * gr.astype(np.float32) + offset, 0, 255).astype(np.uint8)


def _subpixel(gl: np.ndarray, gr: np.ndarray, pl: np.ndarray, pr: np.ndarray, max_error: float = 0.5
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refine the right points of matches by pyramidal Lucas-Kanade from the left ones (started at the SIFT
    match), and keep those whose backward track returns within ``max_error`` px: ~0.1 px instead of SIFT's
    independently detected ~0.5 px."""
    if len(pl) == 0:
        return pl, pr, np.zeros(0, bool)
    lk = dict(winSize=(15, 15), maxLevel=1, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    p0 = pl.astype(np.float32).reshape(-1, 1, 2)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(gl, gr, p0, pr.astype(np.float32).reshape(-1, 1, 2).copy(),
                                         flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(gr, gl, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm((back - p0)[:, 0], axis=1) < max_error)
    ok &= np.linalg.norm((p1[:, 0] - pr), axis=1) < 2.0  # LK stayed at the SIFT match
    return pl, p1[:, 0].astype(np.float64), ok


def _match_in_bands(pts_l: np.ndarray, desc_l: np.ndarray, pts_r: np.ndarray, desc_r: np.ndarray, window: float,
                    ratio: float, band: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-descriptor matches whose rows differ by less than ``window`` px, with Lowe's ratio test among
    those candidates (the rows of a rectified pair are its epipolar lines): a left keypoint is compared only
    with the right keypoints of its band of rows, not with the whole image."""
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    out_l, out_r = [], []
    rows_l, rows_r = pts_l[:, 1], pts_r[:, 1]
    for start in np.arange(np.floor(rows_l.min()), rows_l.max() + 1, band):
        il = np.flatnonzero((rows_l >= start) & (rows_l < start + band))
        ir = np.flatnonzero((rows_r >= start - window) & (rows_r < start + band + window))
        if len(il) == 0 or len(ir) < 2:
            continue
        for m in matcher.knnMatch(desc_l[il], desc_r[ir], k=2):
            if len(m) == 2 and m[0].distance < ratio * m[1].distance:
                a, b = il[m[0].queryIdx], ir[m[0].trainIdx]
                if abs(rows_l[a] - rows_r[b]) < window:
                    out_l.append(pts_l[a])
                    out_r.append(pts_r[b])
    return np.array(out_l, np.float64).reshape(-1, 2), np.array(out_r, np.float64).reshape(-1, 2)


def _polish(left: np.ndarray, right: np.ndarray, pair, fine, scale: float, pl: np.ndarray, pr: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lucas-Kanade once more on the pair rectified at ``fine`` (``scale`` times the rows the matches were found
    at), started at the matches: their points in ``fine``'s pixels, and which ones held."""
    lw, rw = rectify_pair(left, right, pair, fine)
    gl, gr = _gray(lw), _gray(rw)
    fl, fr = (pl + 0.5) * scale - 0.5, (pr + 0.5) * scale - 0.5  # pixel centres at integers on both grids
    fl, fr, ok = _subpixel(gl, _brightness_matched(gl, gr, fl, fr), fl, fr)
    return fl, fr, ok, gr.shape


def pair_feature_matches(rig: Rig, images: dict[str, np.ndarray], pair_height: int = 512, max_features: int = 0,
                         row_window_deg: float = 1.5, ratio: float = 0.8,
                         subpixel_height: int | None = None) -> list[PairMatches]:
    """SIFT matches of every pair, rectified on ``pair_height``-row cylinders with ``rig`` as given.

    A match is kept when it passes Lowe's ratio test, its rows differ by less than ``row_window_deg`` (the
    calibration errors this is for are a fraction of a degree), its disparity is not negative, and its
    Lucas-Kanade refinement (:func:`_subpixel`) is consistent forward and backward.
    ``max_features`` caps SIFT's keypoints per image (0 = all).

    ``subpixel_height`` (> ``pair_height``, e.g. the images' own resolution): the matches found at
    ``pair_height`` are tracked by Lucas-Kanade once more on pairs rectified at that height, and their rays
    come from there. SIFT's detection is the cost and stays at ``pair_height``; resampling the images at half
    their resolution is what biased the rows by a few hundredths of a degree (``benchmarks/refine.py``).
    The pixels stay in ``pair_height``-row units.
    """
    dst = pair_projection(pair_height)
    fine = None
    if subpixel_height is not None and int(subpixel_height) > pair_height:
        fine = pair_projection(int(subpixel_height))
        scale = int(subpixel_height) / pair_height
    sift = cv2.SIFT_create(max_features, contrastThreshold=SIFT_CONTRAST)
    window = math.radians(row_window_deg) * pair_height / (2 * math.pi)
    out = []
    for pair in rig.pairs():
        left, right = images[pair.left.name], images[pair.right.name]
        lw, rw = rectify_pair(left, right, pair, dst)
        masks = []
        for cam, img in ((pair.left, left), (pair.right, right)):
            valid = rectification_map(cam, img.shape[:2], pair, dst).valid
            masks.append(cv2.erode(valid.astype(np.uint8) * 255, np.ones((9, 9), np.uint8)))
        gl, gr = _gray(lw), _gray(rw)
        (kl, dl), (kr, dr) = (sift.detectAndCompute(g, m) for g, m in zip((gl, gr), masks))
        pl = pr = np.zeros((0, 2))
        if dl is not None and dr is not None and len(kl) >= 2 and len(kr) >= 2:
            pl, pr = _match_in_bands(np.array([k.pt for k in kl]), dl, np.array([k.pt for k in kr]), dr, window,
                                     ratio)
            pl, pr, ok = _subpixel(gl, _brightness_matched(gl, gr, pl, pr), pl, pr)
            dy = pl[:, 1] - pr[:, 1]
            keep = ok & (np.abs(dy) < window) & (pl[:, 0] - pr[:, 0] > -1.0)
            keep &= (masks[1][np.clip(np.rint(pr[:, 1]).astype(int), 0, gr.shape[0] - 1),
                              np.clip(np.rint(pr[:, 0]).astype(int), 0, gr.shape[1] - 1)] > 0)
            pl, pr = pl[keep], pr[keep]
        at, ray_pixels = dst, (pl, pr)
        if fine is not None and len(pl):
            fl, fr, ok, shape = _polish(left, right, pair, fine, scale, pl, pr)
            ok &= np.abs((fl[:, 1] - fr[:, 1]) / scale) < window
            inside = (fr[:, 0] >= 0) & (fr[:, 0] <= shape[1] - 1) & (fr[:, 1] >= 0) & (fr[:, 1] <= shape[0] - 1)
            ok &= inside
            fl, fr = fl[ok], fr[ok]
            at, ray_pixels = fine, (fl, fr)
            pl, pr = (fl + 0.5) / scale - 0.5, (fr + 0.5) / scale - 0.5
        rays = []
        for cam, px in zip((pair.left, pair.right), ray_pixels):
            r, _ = at.pixel_to_ray(px[:, 0], px[:, 1])
            rays.append(np.asarray(r, np.float64) @ pair.camera_to_pair(cam))  # pair frame -> camera frame
        out.append(PairMatches(pair.name, pair.left.name, pair.right.name, rays[0], rays[1], pl, pr, pair_height))
    return out


def _rodrigues(w: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(w, np.float64).reshape(3, 1))[0]


def row_residuals(rotations: dict[str, np.ndarray], positions: dict[str, np.ndarray],
                  matches: list[PairMatches]) -> np.ndarray:
    """Signed angle (radians) about each pair's baseline between its two rays' epipolar planes, all matches."""
    out = []
    for m in matches:
        b = positions[m.right] - positions[m.left]
        b = b / np.linalg.norm(b)
        u = m.rays_left @ rotations[m.left].T
        v = m.rays_right @ rotations[m.right].T
        a = u - (u @ b)[:, None] * b
        c = v - (v @ b)[:, None] * b
        out.append(np.arctan2(np.cross(a, c) @ b, np.einsum("ij,ij->i", a, c)))
    return np.concatenate(out) if out else np.zeros(0)


def chi2_quantile(k: int, z: float) -> float:
    """The chi-square quantile of ``k`` degrees of freedom at the normal quantile ``z`` (Wilson–Hilferty)."""
    a = 2.0 / (9.0 * k)
    return k * (1.0 - a + z * math.sqrt(a)) ** 3


def refine_rig(rig: Rig, images: dict[str, np.ndarray], pair_height: int = 512, min_matches: int = 40,
               huber_px: float = 1.0, max_rotation_std_deg: float = 0.05, max_position_std_m: float = 0.004,
               position_prior_m: float = 0.005, iterations: int = 12, min_evidence_z: float = 3.09,
               evidence_factor: float = 6.0, matches: list[PairMatches] | None = None,
               subpixel_height: int | None = None) -> Refinement:
    """Refine ``rig`` from ``images`` (see the module docstring); the reference camera stays as given.

    Args:
        rig: the rig as calibrated.
        images: ``{camera name: (H, W, 3) uint8 RGB}`` as for :func:`mcpdepth.pipeline.predict`.
        pair_height: rows of the cylinders the features are matched on (512: ~0.1 px keypoints are 0.07°).
        min_matches: a camera in fewer matches keeps its calibration.
        huber_px: the largest cut of the Tukey weights and the threshold of the Huber cost that must drop
            for a correction to be applied (pixels of ``pair_height``-row pairs).
        max_rotation_std_deg, max_position_std_m: parameters less well fixed by the images are not refined.
        position_prior_m: standard deviation of the prior on each camera's position correction.
        min_evidence_z, evidence_factor: the correction is applied only when the images reject "no
            correction": its chi-square (the cost it removes, in units of the residuals' variance) exceeds
            ``evidence_factor`` times the chi-square quantile of the parameter count at ``min_evidence_z``
            (3.09: 99.9 %). An exact rig then stays exact instead of taking up the matches' noise: on the
            clean benchmark's exact rigs the evidence was 24-127 (1-3x the quantile: the matches' errors are
            not independent), with the capture mode's calibration error 1500-12700; 6x keeps the first and
            corrects the second (errors below ~0.04° are left as they are).
        iterations: Gauss-Newton steps.
        matches: precomputed :func:`pair_feature_matches` (default: computed here).
        subpixel_height: the matches' final Lucas-Kanade at this many rows (see :func:`pair_feature_matches`;
            the pipeline passes its own pair height, the images' resolution).
    """
    if matches is None:
        matches = pair_feature_matches(rig, images, pair_height, subpixel_height=subpixel_height)
    ref = rig.reference
    names = [c.name for c in rig.cameras]
    counts = {n: sum(len(m.rays_left) for m in matches if n in (m.left, m.right)) for n in names}
    scale = pair_height / (2 * math.pi)  # pixels per radian of row
    rot0 = {c.name: np.asarray(c.rotation, np.float64) for c in rig.cameras}
    pos0 = {c.name: np.asarray(c.position, np.float64) for c in rig.cameras}
    result = Refinement(rig=rig, applied=False, pair_height=pair_height, matches={m.pair: len(m.rays_left)
                                                                                   for m in matches})
    before = np.abs(row_residuals(rot0, pos0, matches)) * scale  # for the report
    free = [n for n in names if n != ref and counts[n] >= min_matches]
    for n in names:
        if n != ref and counts[n] < min_matches:
            result.notes.append(f"{n}: {counts[n]} matches (< {min_matches}), kept")
    move = {n: True for n in free}
    prior = huber_px / 3 / position_prior_m  # a prior residual in the data's units: 1/3 Huber px per sigma

    def slots():
        """``(camera, start)`` of each free camera's parameters: 3 of rotation, then 3 of centre if it moves."""
        out, k = [], 0
        for n in free:
            out.append((n, k))
            k += 6 if move[n] else 3
        return out, k

    def unpack(x):
        rots, poss = dict(rot0), dict(pos0)
        for n, k in slots()[0]:
            rots[n] = _rodrigues(x[k:k + 3]) @ rot0[n]
            if move[n]:
                poss[n] = pos0[n] + x[k + 3:k + 6]
        return rots, poss

    def residuals(x):
        data = row_residuals(*unpack(x), matches) * scale
        moves = [x[k + 3:k + 6] * prior for n, k in slots()[0] if move[n]]
        return data, (np.concatenate(moves) if moves else np.zeros(0))

    x = np.zeros(0)
    for _ in range(2 * len(free) + 1):  # drop unfixed parameters one at a time, then solve again
        if not free:
            break
        x = np.zeros(slots()[1])
        weights = None
        for _ in range(iterations):
            r, rp = residuals(x)
            a = np.abs(r)
            # Tukey's biweight at 4.685 robust sigmas (MAD), capped at huber_px: a few gross row errors at
            # the cylinder's edges otherwise tilt the weakly seen rotation about the rig's normal
            c = min(huber_px, 4.685 * 1.4826 * float(np.median(a)) + 1e-6)
            tukey = np.where(a < c, (1 - (a / c) ** 2) ** 2, 0.0)
            weights = np.concatenate([tukey, np.ones(rp.size)])
            r = np.concatenate([r, rp])
            jac = np.empty((r.size, x.size))
            for j in range(x.size):  # forward differences: a few dozen parameters, vectorized residuals
                step = np.zeros_like(x)
                step[j] = 1e-7
                jac[:, j] = (np.concatenate(residuals(x + step)) - r) / 1e-7
            jw = jac * weights[:, None]
            dx = np.linalg.solve(jw.T @ jac + 1e-9 * np.eye(x.size), -(jw.T @ r))
            x = x + dx
            if np.abs(dx).max() < 1e-6:  # 6e-5 degrees, 1 micrometre
                break
        r, _ = residuals(x)
        inliers = weights[:r.size] > 0
        sigma2 = float(np.sum((weights[:r.size] * r * r)[inliers]) / max(1, inliers.sum() - x.size))
        cov = sigma2 * np.linalg.inv(jw.T @ jac + 1e-12 * np.eye(x.size))
        evidence = float(x @ (jw.T @ jac) @ x / max(sigma2, 1e-30))  # chi-square of "no correction"
        std = np.sqrt(np.clip(np.diag(cov), 0, None))
        worst = None
        for n, k in slots()[0]:
            rot_std = math.degrees(float(np.linalg.norm(std[k:k + 3])))
            pos_std = float(np.linalg.norm(std[k + 3:k + 6])) if move[n] else 0.0
            if move[n] and pos_std > max_position_std_m:
                worst = worst or (n, "position", pos_std)
            elif rot_std > max_rotation_std_deg:
                worst = worst or (n, "rotation", rot_std)
            result.rotation_std_deg[n] = rot_std
        if worst is None:
            break
        n, what, s = worst
        if what == "position":
            move[n] = False
            result.notes.append(f"{n}: baseline direction not fixed by the images (±{s * 1e3:.1f} mm), kept")
        else:
            free.remove(n)
            result.rotation_std_deg.pop(n, None)
            result.notes.append(f"{n}: rotation not fixed by the images (±{s:.3f}°), kept")
    if not free:
        return result
    result.evidence = evidence
    needed = chi2_quantile(x.size, min_evidence_z) * evidence_factor
    if evidence < needed:
        result.notes.append(f"no significant correction (evidence {evidence:.0f} < {needed:.0f} for "
                            f"{x.size} parameters)")
        return result
    rots, poss = unpack(x)
    after = np.abs(row_residuals(rots, poss, matches)) * scale

    def cost(params):  # the Huber cost of the row residuals, without the prior
        a = np.abs(residuals(params)[0])
        return float(np.sum(np.where(a <= huber_px, 0.5 * a * a, huber_px * (a - 0.5 * huber_px))))

    if not cost(x) < cost(np.zeros_like(x)):
        result.notes.append("the refinement did not lower the matches' error")
        return result
    cameras = []
    for c in rig.cameras:
        if c.name in free:
            cameras.append(Camera(c.name, c.model, poss[c.name].copy(), rots[c.name].copy(), c.image, dict(c.params)))
            result.rotation_deg[c.name] = rotation_angle_deg(rots[c.name] @ rot0[c.name].T)
            result.position_mm[c.name] = 1e3 * float(np.linalg.norm(poss[c.name] - pos0[c.name]))
        else:
            cameras.append(c)
    result.rig = Rig(cameras=tuple(cameras), reference=rig.reference, path=rig.path)
    result.applied = True
    offset = 0
    for m in matches:
        n = len(m.rays_left)
        b, a = before[offset:offset + n], after[offset:offset + n]
        if n:
            result.row_error_px[m.pair] = ((float(np.median(b)), float(np.percentile(b, 90))),
                                           (float(np.median(a)), float(np.percentile(a, 90))))
        offset += n
    return result
