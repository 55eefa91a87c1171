"""Where a rig's calibration is off: the row error of feature matches by angle from each camera's optical axis.

A rotation error moves every match's row alike; a lens model that is wrong toward the rim of a fisheye
(OCamCalib and Kannala-Brandt fits rarely see checkerboards beyond ~80-90° off axis) moves only the matches
seen there. So the row error, grouped by how far off axis the camera saw each match, tells the two apart:
flat is a pose error (which self-calibration fixes), growing toward the rim is the lens model (which it
does not: recalibrate the intrinsics with targets near the rim).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .refine import PairMatches

__all__ = ["AngleBand", "OFF_AXIS_EDGES_DEG", "RIM_DEG", "row_error_by_off_axis_angle"]

#: where a fisheye's rim begins (degrees off axis): beyond, its lens model is usually extrapolated
RIM_DEG = 85.0
#: band edges (degrees from the optical axis): the middle of a fisheye, its usual calibrated zone, the rim
OFF_AXIS_EDGES_DEG = (0.0, 60.0, RIM_DEG, 95.0, 180.0)


@dataclass(frozen=True)
class AngleBand:
    """Matches one camera saw between ``low_deg`` and ``high_deg`` off its axis, and their |row error| (px)."""

    low_deg: float
    high_deg: float
    count: int
    median_px: float
    within_1px: float


def row_error_by_off_axis_angle(matches: list[PairMatches], edges_deg=OFF_AXIS_EDGES_DEG
                                ) -> dict[str, list[AngleBand]]:
    """Per camera, the |row difference| of its pairs' matches (pixels of their ``pair_height``-row pairs),
    grouped by the angle between the camera's optical axis (+z) and its own ray to the match.

    A row difference belongs to the pair, not to one camera: each match counts once, for the camera that saw
    it farther off its axis (the one nearer its rim, where a lens model is least sure). So a camera's inner
    bands hold matches both cameras saw near their centres.

    Args:
        matches: :func:`~mcpdepth.calibration.refine.pair_feature_matches` output (rays in camera frames).
        edges_deg: increasing band edges in degrees, from 0 to 180.

    Returns:
        ``{camera: [AngleBand, ...]}`` for the bands with at least one match, in increasing angle.
    """
    edges = np.asarray(edges_deg, np.float64)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0) or edges[0] < 0 or edges[-1] > 180:
        raise ValueError(f"edges_deg must increase within [0, 180], got {tuple(edges_deg)}")
    angles: dict[str, list[np.ndarray]] = {}
    errors: dict[str, list[np.ndarray]] = {}
    for m in matches:
        dy = np.abs(m.pixels_left[:, 1] - m.pixels_right[:, 1])
        off = [np.degrees(np.arccos(np.clip(r[:, 2] / np.maximum(np.linalg.norm(r, axis=1), 1e-12), -1.0, 1.0)))
               for r in (m.rays_left, m.rays_right)]
        left_farther = off[0] >= off[1]
        for name, own, mine in ((m.left, off[0], left_farther), (m.right, off[1], ~left_farther)):
            angles.setdefault(name, []).append(own[mine])
            errors.setdefault(name, []).append(dy[mine])
    out: dict[str, list[AngleBand]] = {}
    for name in angles:
        a, e = np.concatenate(angles[name]), np.concatenate(errors[name])
        bands = []
        for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
            inside = (a >= lo) & ((a < hi) if k < edges.size - 2 else (a <= hi))
            if inside.any():
                bands.append(AngleBand(float(lo), float(hi), int(inside.sum()), float(np.median(e[inside])),
                                       float(np.mean(e[inside] < 1.0))))
        out[name] = bands
    return out
