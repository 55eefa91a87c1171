"""Rig + images -> metric range in the reference camera's ERP grid (the method end to end).

For every pair of the rig (:meth:`~mcpdepth.rig.Rig.pairs`): rectify both images into cylindrical
panoramas around the baseline (:mod:`mcpdepth.pairs`), match them (stage 1, any
:class:`~mcpdepth.matching.base.Matcher`), turn disparity into range and splat it into the reference
camera's ERP grid (:func:`mcpdepth.fusion.splat.splat_pair`), then fuse the per-pair maps (stage 2).

Matching margin. A left pixel near the cylinder's left edge is seen by R further left, off R's image,
and a matcher cannot match it. The pair is therefore matched on a wider cylinder (same radius, ``margin``
extra columns on each side, ``margin`` = the disparity search range, capped) and the disparity cropped
back to the pair image, whose every column then has its match inside the wide right image.

Search range. Every pair searches down to ``min_depth`` from its baseline (capped at ``max_disparity``
of the pair height); the SGBM matcher keeps that affordable by searching far disparities at half
resolution (:mod:`mcpdepth.matching.sgbm`). Each pair thus covers what it can, and drops what it cannot.

Plausibility. A pair without the reference camera sees the scene from elsewhere, e.g. the wall behind an
object near the reference; splatted, that wall lands where the reference sees the object. Each such
candidate is checked against the images (:mod:`mcpdepth.matching.consistency`): down-weighted by its
colour residual, dropped beyond ``photo_max``. The fused map's pinholes are then filled from their
neighbours (:func:`fill_small_holes`).

Images are numpy ``(H, W, 3)`` uint8 RGB as read by :func:`mcpdepth.io.images.read_image`; the
:class:`Prediction` holds numpy arrays (float32 range in meters, 0 = unknown; confidence in [0, 1]).
"""

from __future__ import annotations

import functools
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Mapping, Sequence

import cv2
import numpy as np
import torch
from tqdm import tqdm

from .cameras import MODELS, ImageSizes, camera_projection
from .errors import InputError
from .fusion.classical import fuse_classical
from .fusion.completion import (_points, complete_range, complete_within_segments, cross_checked, pairs_covering,
                                seen_by_another_camera)
from .fusion.planes import (_segment_share, neighbour_planes, occluded_rims, plain_segments, segment_image,
                            segment_planes)
from .fusion.extrusion import vertical_extrusions
from .fusion.rim_planes import level_rim_planes, rim_planes, vertical_rim_planes
from .fusion.upright import (level_plane_reach, plane_band, scene_up, unmeasured_upright_planes, upright_planes,
                             vertical_plane_reach)
from .fusion.far import far_segments, splat_directions
from .fusion.skyline import skyline_extrusions
from .fusion.footing import footing_bounds
from .fusion.contradicted import contradicted_plane_fills
from .fusion.far_outliers import far_outliers
from .fusion.visibility import PairView
from .fusion.precision import relative_precision
from .fusion.splat import panoramas_in_grid, splat_pair
from .geometry.base import cached_rays
from .geometry.cylindrical import Cylindrical
from .geometry.erp import ERP, erp_angular_distance
from .io.images import read_image
from .matching.base import Matcher, disparity_search_range, min_resolvable_disparity
from .matching.consistency import correlation_term, reprojection_residual
from .matching.photometric import match_histograms
from .pairs import pair_projection, rectification_map, rectify_pair
from .rig import Camera, Rig, StereoPair

__all__ = ["PipelineConfig", "PairResult", "Prediction", "RigGeometry", "load_rig_images", "predict", "match_pair",
           "complete_prediction", "sees_in_grid", "colours_behind",
           "range_to_points", "output_size", "write_outputs", "depth_to_png", "fill_small_holes"]


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :func:`predict`.

    height: output ERP rows (width 2x); default the reference camera's ERP height, else ``pair_height / 2``.
    pair_height: rows of every pair panorama (360°); default twice the output height (the cameras' ERP width).
    min_depth: nearest distance from a baseline (m) the disparity search must reach.
    max_disparity: cap on the disparity search, as a fraction of the pair height (0.75: 768 px for 1024-row
        pairs, ``min_depth`` 0.3 m for baselines up to 1.41 m, the 1 m square's diagonal); a longer baseline
        reaches down to ``R B / cap`` from its line. The matcher bounds its own cost (SGBM searches far
        disparities at half resolution; a network has its fixed range).
    max_margin: cap on the matching margin (columns on each side), as a fraction of the pair width. A near
        object seen obliquely has its match far outside the 115° pair image: with 1.0 (the pair widened to
        3x) the 1 m rotated square of ``benchmarks/pipeline.py`` went from AbsRel 0.135 to 0.098 (0.5: ~1.5x
        less matching time).
    fusion: ``"classical"`` (confidence-weighted, no weights) or ``"net"`` (needs a fusion model).
    max_footprint: splat footprint cap (grid pixels), see :mod:`mcpdepth.fusion.splat`.
    min_confidence: matches below this confidence are dropped before splatting; the z-buffer keeps the
        nearest surface, so an unreliable near match would otherwise hide a reliable far one.
    photo_scale, photo_max: plausibility of a splatted candidate of a pair without the reference camera
        (:mod:`mcpdepth.matching.consistency`): its confidence is scaled by ``exp(-(e / photo_scale)^2)``,
        ``e`` the reference-vs-pair-camera gray residual at its 3D point, and it is dropped beyond
        ``photo_max`` gray levels (such a pair sees the background behind the reference's near objects).
        ``photo_max = 0`` turns the check off. 12 was chosen on the synthetic scenes of ``benchmarks/pipeline.py``
        (20 -> 12: the 1 m rotated square's AbsRel 0.098 -> 0.084, its coverage 96.2 -> 95.7 %); noisy real
        cameras may need more (``predict --photo-max``). Exposure differences are compensated.
    fill_holes: an unknown output pixel with at least this many known neighbours (of 8) takes their median
        range (the splat's and the fusion's pinholes); 0 = off. Nothing else is filled.
    fusion_tolerance: relative range difference within which two pairs' candidates agree in the classical
        fusion (:func:`~mcpdepth.fusion.classical.fuse_classical`'s ``rel_tolerance``); None: the matcher's
        default (:data:`FUSION_DEFAULTS`).
    fusion_precision: weights of the fused median: ``"baseline"`` (B^2 per pair) or ``"disparity"`` (per
        candidate, :func:`~mcpdepth.fusion.precision.range_precision`: the relative range error is the
        relative disparity error); None: the matcher's default.
    max_range_error: a pair's disparity below ``precision / max_range_error`` (its matcher's sub-pixel
        precision, :func:`~mcpdepth.matching.base.min_resolvable_disparity`) is left unknown: its range would
        be off by more than this fraction of itself per precision step (a near-zero disparity is kilometres
        away). The farthest range a pair keeps is ``R B max_range_error / precision`` from its baseline line;
        other pairs may still resolve the pixel. 0 = off.
    match_tones: map each pair's right image onto the left's tones before matching
        (:mod:`mcpdepth.matching.photometric`); see docs/results.md section j for what it changes.
    complete: fill the pixels no measurement covers (:func:`~mcpdepth.fusion.completion.complete_range`:
        edge-aware local plane fits guided by the reference image); :attr:`Prediction.measured` and
        ``measured.png`` tell measured pixels from inferred ones.
    measured_agreement: a fused pixel is *measured* when at least this many pairs agree with it (within
        10 %, :func:`~mcpdepth.fusion.completion.cross_checked`). The other pixels take the completion's
        value (on plain surfaces one pair's lone match is often wrong). In a rig of one pair all its matches
        are measured (see ``single_pair_gap_deg``).
    measured_confidence: only pair candidates at least this confident count toward that agreement. On plain
        slanted walls two pairs' weak SGBM matches can agree with each other and both be 10-30 % too far
        (the disparity of the wall's rim, spread by the smoothness penalty): docs/results.md section l.
    segment_planes: fill each colour segment of the reference image whose measured pixels fit one plane
        with that plane (:mod:`~mcpdepth.fusion.planes`), before the local fits; a wall measured only along
        its rim is then the plane of its rim, not a fit that tilts from one side.
    plane_extent: a segment's plane fills only pixels whose plane range lies within this factor of the
        ranges its inliers span (0 = anywhere): a segment that runs on past its measured surface (the floor
        and the foot of an object in one colour) is not given the floor's plane out to the horizon.
    plane_inlier_fraction: the share of a segment's data that must fit its plane (:func:`segment_planes`).
    plane_hull_margin: a plain segment's plane fills only the pixels within its inliers' convex hull on the
        sphere, grown by this share of its size, or nearer than all its inliers (``segment_planes``'
        ``hull_margin``; None: the whole segment): a plain segment that joins two faces of a building, or two
        buildings, measured on one, keeps the other for the local fits (docs/results.md section af).
    plane_edge_rim, plane_plain_gradient: a plain segment's plane (median gradient at most
        ``plane_plain_gradient`` gray levels per px, :func:`~mcpdepth.fusion.planes.plain_segments`) is refit
        with its measured pixels within ``plane_edge_rim`` px of its edge placed on the edge's ray, where a
        window matcher took their range from (``segment_planes``' ``edge_rim``; 0 = off): a wall measured
        along its corners otherwise comes out behind itself.
    plane_neighbours: a plain segment left without a plane gets one from its own data and the planes of its
        neighbours along their shared edges (:func:`~mcpdepth.fusion.planes.neighbour_planes`): a ceiling
        measured on one side meets its walls on lines of their planes.
    plane_upright: a plain segment still without a plane gets a level or vertical one from its own data, about
        the up direction of the planes already found (:mod:`~mcpdepth.fusion.upright`; none when they share
        none): among planes with one or two degrees of freedom, few scattered matches pick one.
    plane_unmeasured, plane_unmeasured_extruded: a plain segment still without a plane, on a rig of two pairs or
        more, gets a level or vertical one from all its matches, measured or not, where ``plane_unmeasured`` of
        them lie within 10 % of it (:func:`~mcpdepth.fusion.upright.unmeasured_upright_planes`; 0 = off), unless
        the vertical extrusion of its measured matches fills more than ``plane_unmeasured_extruded`` of it (a
        segment of two faces): on a plain wall the pairs seldom agree, yet the bulk of their matches lies on it
        (docs/results.md section aj).
    plane_split_share: where the matches such an unmeasured plane leaves hold a plane of the other kind (level for
        a vertical one, vertical for a level one) with this share as many within 10 %, the segment is two
        surfaces its colour merged (a plain table top before a plain wall of the same grey), and each pixel takes
        the plane of the nearer of the two planes' matches (``upright_planes``' ``split_share``; docs/results.md
        section as; 0 = off).
    plane_band_fit: a plain segment whose data fit several upright planes about as well (the rival test gives it
        none), one of them this share of its data within 10 %, keeps its local fit inside their envelope: the
        fit, extrapolated inward from the matches on its rim, otherwise drifts off every plane they allow
        (docs/results.md section ad; 0 = off).
    upright_prior_deg: the scene's up is taken within this of the reference camera's image up (its -y axis) where
        the planes found allow it (:func:`~mcpdepth.fusion.upright.scene_up`'s prior: 0.4 of the best direction's
        level solid angle), else from the planes alone (0 = always): 360° cameras are mostly held upright, and a
        room with a plain ceiling may have more level area about its longer walls' axis than about its floor's.
    plain_own_fit: a plain segment's local fit is the farther of the image-guided one and one from the segment's
        own matches alone (:func:`~mcpdepth.fusion.completion.complete_within_segments`, at half size): across a
        weak colour edge the image-guided fit takes in the range of a nearer object, and local fits on plain
        segments are mostly too near (docs/results.md sections ad and ae).
    plain_extrusion, extrusion_near, extrusion_side_deg: a plain segment's pixels that no plane took, in a
        segment that reaches above and below the horizon about the scene's up, take the vertical extrusion of its
        matches (:func:`~mcpdepth.fusion.extrusion.vertical_extrusions`: one horizontal distance per azimuth,
        carried down the column; matches within ``extrusion_side_deg`` of a side edge are not used), held
        between their local fit over ``extrusion_near`` and times ``plain_extrusion`` (0 = off): a facade or a
        wall with two faces fits no one plane, and its matches along the roof line still fix every column they
        reach, while the local fits run too near; a segment that holds two surfaces in one column (a near
        building below a far one's roof line) is where the extrusion fails, and the bounds keep that small
        (docs/results.md section ag).
    plane_rims: a plain segment still without a plane gets the plane of the matches along its edges, where
        they surround it (:mod:`~mcpdepth.fusion.rim_planes`): at its creases with other surfaces a window
        matcher has texture, in its interior one pair's matches are noise. With two or more pairs a plane that
        would hide more of the segment's cross-checked measurements than ``max_behind`` allows is refused.
    plane_level_rims: a plain segment still without a plane gets the level plane above the camera (about the
        image's up) that its rim's matches pick (:func:`~mcpdepth.fusion.rim_planes.level_rim_planes`): a
        ceiling whose creases run along one side only, as a fisheye's field of view cuts it, fixes no other plane.
    plane_vertical_rims: a plain segment still without a plane gets the vertical plane that its rim's matches
        pick (:func:`~mcpdepth.fusion.rim_planes.vertical_rim_planes`): a wall whose creases a tilted camera sees
        along two sides, its interior's matches scattered (docs/results.md section as).
    plane_level_reach: a plain segment's level plane above the camera (about the image's up) that it holds
        around the plane's foot (a ceiling's zenith) fills all of the segment out to its farthest fill, not only
        its inliers' hull (:func:`~mcpdepth.fusion.upright.level_plane_reach`); not against the sky, not with one
        pair (whose ceiling lies along its baseline, where it measures nothing).
    plane_vertical_reach: a plain segment's vertical plane from measured data (not from all its matches) fills all of
        the segment out to its farthest fill, not only its inliers' hull, but where the measured pixels near a pixel
        mostly lie off it (:func:`~mcpdepth.fusion.upright.vertical_plane_reach`); not against the sky, not with
        one pair: a plain wall measured on part of it otherwise leaves the rest to the local fits and its wrong
        matches (docs/results.md section as).
    edge_band, edge_ratio: measured pixels within ``edge_band`` px of a range jump (the largest and smallest
        range of their window differ by more than ``edge_ratio``) count as weak, not measured: SGBM's windows
        straddle the jump and put the near range on the far side (pairs with similar baselines agree on it).
        The completion fills them; where it finds nothing they keep their match, as inferred. 0 = off.
        Only on outputs of at least ``edge_min_height`` rows: on coarser grids 2 px span degrees, and a floor
        seen at a grazing angle changes its range by 15 % there (chosen at 512 rows, docs/results.md section p).
    single_cover_confidence: where only one pair could see a point (a fisheye rig's pairs overlap little;
        near another pair's baseline), its match is measured when at least this confident.
    single_pair_weight: weight (times their confidence) of the pixels one pair alone saw in the completion.
    inferred_confidence: cap on the confidence of inferred pixels (their completion support, in [0, 1]).
    completion_smoothness: the completion's smoother lambda (how far a fill reaches).
    max_auto_height: when neither ``height`` nor ``pair_height`` is given, the output is at most this many
        rows (0 = the images' size): a 2880x5760 top-bottom pair at full size took 7.3 GB and 64 s, at 1024
        rows 1.9 GB and 18 s (docs/results.md section j).
    max_gap_deg: inferred pixels farther than this from every measured pixel stay unknown (the angle on the
        sphere, :func:`~mcpdepth.geometry.erp.erp_angular_distance`): beyond it a fill is an extrapolation (on
        the synthetic capture scenes inferred pixels 20-45° away were still mostly right, AbsRel 0.02-0.07,
        except on one rig).
    far_evidence, far_confidence, far_min_angle_deg: pixels where two pairs whose baselines are at least
        ``far_min_angle_deg`` apart matched beyond their resolvable range with at least ``far_confidence``,
        and no pair confidently measured a surface, see nothing near (two parallel pairs of a square agreed
        on zero disparity on a checkered floor, docs/results.md section r);
        their points lie beyond that pair's reach (``R B / d_min``), and the completion keeps no fill there,
        nor over the colour segments such pixels dominate (:mod:`~mcpdepth.fusion.far`): otherwise a sky is
        filled at the skyline's range. A fill beyond the reach is no better: the rig cannot resolve a surface
        there, and on a short-baseline rig (a fisheye ring, 0.28 m) its sky was filled at the reach's 50-65 m
        (docs/results.md section al).
    outlier_ratio, outlier_confidence: a fused pixel whose range is more than ``outlier_ratio`` times (or
        less than ``1 / outlier_ratio`` of) the median of its 5x5 neighbourhood, with a fused confidence
        below ``outlier_confidence``, is dropped (:func:`drop_isolated_outliers`): a lone wrong match, e.g.
        a near-zero disparity on a weakly textured wall, is otherwise tens of meters off. 0 = off.
    pair_threads: pairs matched at once (:func:`pair_threads`; 0 = chosen from the matcher and the cores).
        The outputs do not depend on it.
    single_pair_ncc_floor, single_pair_gap_deg: a rig of one pair (a top-bottom pair) has no second pair to
        cross-check its matches, so each match's confidence is also multiplied by the correlation of its
        windows (:func:`~mcpdepth.matching.consistency.correlation_term` above this floor; 0 = off), and its
        holes are completed by the local fits only within ``single_pair_gap_deg`` of a match (0 = not
        completed; docs/results.md section u). Segment planes fill only plain segments there, as far as
        ``max_gap_deg``: one pair's wrong plane is contradicted by nothing, but on a painted wall its matches
        are no better (sections w and ab).
    plane_snap: a measured pixel within this of its segment's plane (``|log|`` of their range ratio) takes the
        plane's range: the plane is fitted through the segment's many matches, and on a capture one window match
        is noisier than that fit (docs/results.md section ah). Pixels farther off keep their own range (something
        in front, or a curved surface). On a plain segment (:func:`~mcpdepth.fusion.planes.plain_segments`) the
        tolerance is ``plane_snap_plain``: its matches are guesses as often as not, and of those 0.1-0.35 off its
        plane, the plane was the nearer to the truth for about 80 %. 0 = off. Only on grids of at least
        ``plane_snap_min_height`` rows: on coarser ones a segment's plane is fitted through few pixels, and its
        error, which changes with each frame's segmentation, moved the ego-motion of a 128-row sequence 2-5x.
    skyline_extrusion, skyline_stop, skyline_baselines: where a plain segment's roof line lies against the sky,
        its pixels whose fill is more than ``skyline_extrusion`` (``|log|`` of the range ratio) off the vertical
        extrusion of that roof line take the extrusion (:func:`~mcpdepth.fusion.skyline.skyline_extrusions`; a
        measured pixel more than ``skyline_stop`` times nearer ends it in its column; a segment whose roof pixels
        lie farther than ``skyline_baselines`` times the rig's longest baseline, in the median, is not extruded).
        Against the sky a facade is the nearer surface and the roof line's matches are its own, while inside it
        the matcher carries in the ranges of the nearer buildings beside it. 0 = off. Within the tolerance the
        fill stays: a nearer building of the same colour below a far one's roof line is where the extrusion is
        wrong (docs/results.md section ai).
    fill_extent: an inferred pixel farther than this times the farthest measured range (or far evidence) is left
        unknown (0 = off): nothing the rig measured lies that far, and a plane already keeps within
        ``plane_extent`` of its inliers; such fills are a local fit's echo of a stray match (docs/results.md
        section aj).
    footing_bound, footing_violation: an inferred pixel of a plain segment farther than ``footing_bound`` times the
        farthest an upright surface standing on the floor along the segment's foot (or hanging from the ceiling
        along its top) could be takes that bound (:func:`~mcpdepth.fusion.footing.footing_bounds`; 0 = off). The
        floor is textured and measured where a plain wall is not, and the ray past a surface's lower edge meets
        the floor behind it or at its foot; up each column from the foot, a measured pixel more than
        ``footing_violation`` times beyond the bound ends it (a taller building behind a low one in one
        segment; docs/results.md section ak).
    plane_local_deg, plane_local_tolerance: with two or more pairs, an inferred pixel of a textured segment does not
        take its segment's plane where, within ``plane_local_deg`` (a square window), more of the measured pixels
        lie more than ``plane_local_tolerance`` (``|log|`` of the range ratio) off their planes than on them (at
        least 5; :func:`~mcpdepth.fusion.contradicted.contradicted_plane_fills`): they are another surface the
        segmentation merged with the plane's, and the local fit from them fills it (docs/results.md section am).
        0 = off.
    far_outlier_ratio, far_outlier_deg, far_outlier_count: with two or more pairs, an unconfirmed match of a
        textured segment more than ``far_outlier_ratio`` times farther than every measured pixel of its segment
        within ``far_outlier_deg`` (a square window that holds at least ``far_outlier_count`` of them) is no data
        for the completion (:func:`~mcpdepth.fusion.far_outliers.far_outliers`): one pair locked onto a repeated
        texture's wrong period, or matched the wall behind a face it does not see (docs/results.md section aq).
        0 = off.
    fill_blind_surround: with a fisheye reference, whether the completion may fill the directions its own image
        does not see (its blank surround, :meth:`RigGeometry.reference_sees`). Off by default: there the colour
        segments and the edge-aware fit have no image to follow, and the pairs' matches are the only evidence
        (docs/results.md section al). Measured pixels there are kept either way. ``blind_rim_deg`` widens it
        inward: along the image's edge the reference's pixels blend into the blank, and fills there were off by
        up to 14x on the synthetic fisheye ring (``benchmarks/fisheye_ring.py``).
    rim_front: with two or more pairs, measured pixels on the rim of a plain colour segment that lie more
        than this (relative) in front of the segment's far plane, at the range of another segment's pixels
        beside them, are not measurements (:func:`~mcpdepth.fusion.planes.occluded_rims`): every pair gave
        them the occluding edge's disparity, and the completion spread it over the surface behind. 0 = off.
    """

    height: int | None = None
    pair_height: int | None = None
    min_depth: float = 0.3
    max_disparity: float = 0.75
    max_margin: float = 1.0
    fusion: Literal["classical", "net"] = "classical"
    max_footprint: int = 8
    min_confidence: float = 0.01
    photo_scale: float = 15.0
    photo_max: float = 12.0
    fill_holes: int = 5
    fusion_tolerance: float | None = None
    fusion_precision: Literal["baseline", "disparity"] | None = None
    outlier_ratio: float = 2.0
    outlier_confidence: float = 0.5
    max_range_error: float = 0.25
    match_tones: bool = True
    complete: bool = True
    measured_agreement: int = 2
    measured_confidence: float = 0.15
    segment_planes: bool = True
    single_pair_weight: float = 0.1
    single_cover_confidence: float = 0.5
    inferred_confidence: float = 0.25
    completion_smoothness: float = 1000.0
    max_gap_deg: float = 45.0
    max_auto_height: int = 1024
    edge_band: int = 2
    edge_ratio: float = 1.15
    plane_extent: float = 1.25
    edge_min_height: int = 256
    plane_inlier_fraction: float = 0.6
    plane_hull_margin: float | None = 0.3
    far_evidence: bool = True
    far_confidence: float = 0.3
    far_min_angle_deg: float = 30.0
    pair_threads: int = 0
    single_pair_gap_deg: float = 3.0
    single_pair_ncc_floor: float = 0.2
    rim_front: float = 0.3
    plane_edge_rim: int = 12
    plane_plain_gradient: float = 0.6
    plane_neighbours: bool = True
    plane_upright: bool = True
    plane_band_fit: float = 0.8
    plane_unmeasured: float = 0.4
    plane_unmeasured_extruded: float = 0.5
    plane_split_share: float = 0.5
    upright_prior_deg: float = 10.0
    plain_own_fit: bool = True
    plane_rims: bool = True
    plane_level_rims: bool = True
    plane_vertical_rims: bool = True
    plane_level_reach: bool = True
    plane_vertical_reach: bool = True
    plain_extrusion: float = 1.3
    extrusion_side_deg: float = 8.4
    extrusion_near: float = 1.1
    plane_snap: float = 0.1
    plane_snap_plain: float = 0.35
    plane_snap_min_height: int = 256
    skyline_extrusion: float = 0.35
    skyline_stop: float = 1.15
    skyline_baselines: float = 80.0
    fill_extent: float = 1.5
    footing_bound: float = 1.0
    footing_violation: float = 1.25
    plane_local_deg: float = 5.0
    plane_local_tolerance: float = 0.1
    far_outlier_ratio: float = 1.5
    far_outlier_deg: float = 11.25
    far_outlier_count: int = 20
    fill_blind_surround: bool = False
    blind_rim_deg: float = 1.5

    def __post_init__(self):
        # the completion's factors and shares, checked here so that a bad `predict --set` fails before matching
        if self.plain_extrusion > 0 and (self.plain_extrusion < 1 or self.extrusion_near < 1):
            raise ValueError(f"plain_extrusion ({self.plain_extrusion}) and extrusion_near ({self.extrusion_near}) "
                             f"are factors: 1 or more (plain_extrusion 0: off)")
        if not 0 <= self.plane_unmeasured_extruded <= 1:
            raise ValueError(f"plane_unmeasured_extruded is a share in [0, 1], got {self.plane_unmeasured_extruded}")
        if self.plane_split_share < 0:
            raise ValueError(f"plane_split_share is a share: 0 or more (0: off), got {self.plane_split_share}")
        if self.fill_extent != 0 and self.fill_extent < 1:
            raise ValueError(f"fill_extent is a factor: 1 or more (0: off), got {self.fill_extent}")
        if self.plane_local_deg < 0 or self.plane_local_tolerance <= 0:
            raise ValueError(f"plane_local_deg (0: off) must be >= 0 and plane_local_tolerance > 0, got "
                             f"{self.plane_local_deg} and {self.plane_local_tolerance}")
        if self.far_outlier_ratio != 0 and (self.far_outlier_ratio <= 1 or self.far_outlier_deg <= 0
                                             or self.far_outlier_count < 1):
            raise ValueError(f"far_outlier_ratio (0: off) must be > 1, far_outlier_deg > 0 and far_outlier_count >= 1, "
                             f"got {self.far_outlier_ratio}, {self.far_outlier_deg} and {self.far_outlier_count}")
        if self.blind_rim_deg < 0:
            raise ValueError(f"blind_rim_deg is an angle: 0 or more, got {self.blind_rim_deg}")
        if self.footing_bound != 0 and self.footing_bound < 1 or self.footing_violation < 1:
            raise ValueError(f"footing_bound (0: off) and footing_violation are factors: 1 or more, got "
                             f"{self.footing_bound} and {self.footing_violation}")


#: classical-fusion settings per kind of matcher, ``(fusion_tolerance, fusion_precision)``, chosen on validation
#: frames (not the test sets). Sparse (SGBM, whose left-right check leaves holes): tolerance 1.0 instead of 0.1
#: lowered the 64x128 square-rig validation AbsRel 0.115 -> 0.107 and was neutral at 512x1024
#: (``benchmarks/pipeline.py --seed 95000``); per-candidate precision raised it (0.106 -> 0.115). Dense (a network
#: gives every pixel of every pair): candidates of all pairs pool into one median weighted by each candidate's
#: precision (0.149 -> 0.108): the nearest-supported-candidate rule then picks among noisy far candidates less
#: well than their precisions do, and near candidates (large disparities) outweigh far ones anyway.
FUSION_DEFAULTS = {"sparse": (1.0, "baseline"), "dense": (5.0, "disparity")}


def pair_threads(config: PipelineConfig, matcher, n_pairs: int) -> int:
    """How many pairs :func:`predict` matches at once: ``config.pair_threads``, or (0) two where the matcher
    says it may run concurrently (``matcher.concurrent``, e.g. SGBM) and this process may use two threads
    (``torch.get_num_threads()``: ``predict --frames --workers N`` shares the cores among its workers); else one.

    SGBM leaves most of a pair's own work (rectification, the left-right check, splatting) on one thread, so
    a second pair in flight keeps the other core busy; a network matcher already uses every core.
    """
    if config.pair_threads > 0:
        return min(config.pair_threads, max(n_pairs, 1))
    if not getattr(matcher, "concurrent", False) or torch.get_num_threads() < 2:
        return 1
    return min(2, max(n_pairs, 1))


def fusion_settings(config: PipelineConfig, matcher) -> tuple[float, str]:
    """``(tolerance, precision)`` of the classical fusion: ``config``'s, else the matcher kind's default."""
    tolerance, precision = FUSION_DEFAULTS["dense" if getattr(matcher, "dense", False) else "sparse"]
    tolerance = tolerance if config.fusion_tolerance is None else config.fusion_tolerance
    precision = precision if config.fusion_precision is None else config.fusion_precision
    if not tolerance > 0 or precision not in ("baseline", "disparity"):
        raise ValueError(f"fusion_tolerance must be > 0 and fusion_precision 'baseline' or 'disparity', "
                         f"got {tolerance!r}, {precision!r}")
    return tolerance, precision


@dataclass
class PairResult:
    """Stage 1 and alignment of one pair: pair images, cylindrical disparity/confidence, splatted range."""

    pair: StereoPair
    projection: Cylindrical
    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    confidence: np.ndarray
    range: np.ndarray
    range_confidence: np.ndarray


@dataclass
class Prediction:
    """The fused result in the reference camera's ERP ``grid`` (``(H, W)`` float32 maps, ``image`` RGB).

    ``measured`` ``(H, W)`` bool: pixels whose range pairs measured (see :class:`PipelineConfig`); the other
    known pixels were inferred by the completion. None when the prediction was not completed.
    """

    depth: np.ndarray
    confidence: np.ndarray
    grid: ERP
    reference: Camera
    image: np.ndarray
    pairs: list[PairResult] = field(default_factory=list)
    measured: np.ndarray | None = None
    #: seconds per stage: ``pairs`` (rectification, matching, alignment), ``fusion``, ``completion``
    timings: dict[str, float] = field(default_factory=dict)


def load_rig_images(rig: Rig, paths: Sequence[str | Path] | None = None) -> dict[str, np.ndarray]:
    """Read one image per camera (``paths`` in rig camera order, else the rig's ``image`` fields).

    Checks the count, readability, and that each image fits its camera model (ERP images 2:1 and all
    ERP images of one size). Raises :class:`InputError` naming the file or the rig.
    """
    where = str(rig.path) if rig.path else None
    if paths:
        if len(paths) != len(rig.cameras):
            raise InputError(f"expected {len(rig.cameras)} images (one per camera, in rig order: "
                             f"{', '.join(rig.names)}), got {len(paths)}", where)
        files = [Path(p) for p in paths]
    else:
        files = []
        for cam in rig.cameras:
            p = rig.image_path(cam)
            if p is None:
                raise InputError(f"camera {cam.name!r} has no image: pass the images on the command line "
                                 "or set 'image' in the rig file", where)
            files.append(p)
    images = {}
    sizes = ImageSizes("image")
    for cam, f in zip(rig.cameras, files):
        img = read_image(f)
        if img.dtype != np.uint8:
            img = (img >> 8).astype(np.uint8) if img.dtype == np.uint16 else np.clip(img, 0, 255).astype(np.uint8)
        sizes.check(cam, *img.shape[:2], f)
        images[cam.name] = img
    return images


def output_size(rig: Rig, images: Mapping[str, np.ndarray], config: PipelineConfig) -> tuple[int, int]:
    """``(output ERP height, pair height)`` from the config, the reference camera, or the images."""
    ref = rig.reference_camera
    height, pair_h = config.height, config.pair_height
    if height is None and pair_h is None:
        if MODELS[ref.model].panoramic:
            height = images[ref.name].shape[0]
        else:
            erp = [images[c.name].shape[0] for c in rig.cameras if MODELS[c.model].panoramic]
            # no ERP to copy: one pair row per source pixel along the longer image side
            height = erp[0] if erp else max(max(images[c.name].shape[:2]) for c in rig.cameras) // 2
        if config.max_auto_height and height > config.max_auto_height:
            height = int(config.max_auto_height)  # the automatic working size: say so (cli.predict does)
    if height is None:
        height = pair_h // 2
    if pair_h is None:
        pair_h = 2 * height
    if height < 8 or pair_h < 16:
        raise InputError(f"output height {height} / pair height {pair_h} too small (>= 8 / 16)")
    return int(height), int(pair_h)


def _to_tensor(image: np.ndarray, device) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image)).to(device).permute(2, 0, 1)[None].float() / 255.0


def match_pair(matcher: Matcher, left: np.ndarray, right: np.ndarray, pair: StereoPair, pair_height: int,
               min_depth: float = 0.3, max_margin: float = 1.0, device: str | torch.device = "cpu",
               max_disparity: float = 0.75, match_tones: bool = True, ncc_floor: float = 0.0
               ) -> tuple[Cylindrical, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rectify one pair (on a cylinder widened by the matching margin), match, crop back.

    ``match_tones`` maps the right pair image's tones onto the left's before matching
    (:func:`~mcpdepth.matching.photometric.match_histograms`, over the pixels each camera sees): real cameras
    differ in exposure and tone curve. The returned right image is the matched one.

    Returns the pair projection (``pair_height`` x ``pair_height / 2``), the rectified left and right
    images on it (uint8 RGB) and the disparity (px) and confidence maps ``(H, W)`` float32.
    The search reaches ``min_depth`` from the baseline, at most ``max_disparity * pair_height`` pixels.
    """
    proj = pair_projection(pair_height)
    cap = max(16, int(round(max_disparity * pair_height / 16)) * 16)
    search = min(disparity_search_range(pair.baseline, proj.radius, min_depth), cap)
    fixed = getattr(matcher, "input_size", None)  # e.g. an ONNX graph: its width sets the margin
    if fixed is not None:
        margin = max(0, (int(fixed[1]) - proj.width) // 2)
    else:
        margin = min(search, int(math.ceil(max_margin * proj.width / 16)) * 16)
    wide = Cylindrical(height=proj.height, width=proj.width + 2 * margin, radius=proj.radius)
    lw, rw = rectify_pair(left, right, pair, wide)
    # cameras that do not see all around (fisheyes) leave pair pixels without content: no match may start
    # or end there, nor within a few pixels of it (the matcher's window would straddle the edge)
    seen_l = _seen(rectification_map(pair.left, left.shape[:2], pair, wide).valid)
    seen_r = _seen(rectification_map(pair.right, right.shape[:2], pair, wide).valid)
    if match_tones:  # over what both see: each fisheye also sees parts of the room the other does not
        both = seen_l & seen_r
        rw = match_histograms(rw, lw, both, both)
    extra = {"columns": (margin, margin + proj.width)} if getattr(matcher, "takes_columns", False) else {}
    disp, conf = matcher.match(_to_tensor(lw, device), _to_tensor(rw, device), float(search), **extra)
    disp = disp[0].float().cpu().numpy()
    conf = conf[0].float().cpu().numpy()
    if ncc_floor > 0:  # the matched windows must share signal: independent noise on a plain wall does not
        conf = conf * correlation_term(lw, rw, disp, ncc_floor)
    if not (seen_l.all() and seen_r.all()):
        cols = np.rint(np.arange(wide.width)[None, :] - disp).astype(np.int64)
        hit = seen_r[np.arange(wide.height)[:, None], np.clip(cols, 0, wide.width - 1)] & (cols >= 0)
        keep = seen_l & hit
        disp, conf = np.where(keep, disp, 0.0), np.where(keep, conf, 0.0)
    crop = slice(margin, margin + proj.width)
    return (proj, np.ascontiguousarray(lw[:, crop]), np.ascontiguousarray(rw[:, crop]),
            np.ascontiguousarray(disp[:, crop], dtype=np.float32), np.ascontiguousarray(conf[:, crop], dtype=np.float32))


def _seen(valid: np.ndarray, border: int = 3) -> np.ndarray:
    """Pair pixels with image content, ``border`` pixels away from the edge of the camera's field of view."""
    if valid.all():
        return valid
    kernel = np.ones((2 * border + 1, 2 * border + 1), np.uint8)
    return cv2.erode(valid.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE).astype(bool)


def colours_behind(image: np.ndarray, depth: np.ndarray, grid: ERP, rig: Rig,
                   images: Mapping[str, np.ndarray], sees: np.ndarray) -> np.ndarray:
    """``image`` ``(H, W, 3)`` (the reference's colours in ``grid``) with its blank pixels (``~sees``) that have a
    range in ``depth`` ``(H, W)`` (m) given the colour of their point in another camera: the one whose view of the
    point is closest to the reference's own ray (the least parallax, so the fewest occlusion mistakes).

    For the point cloud and the pictures only; the completion keeps the blank (it is no image of the scene).
    """
    out = np.array(image, copy=True)
    todo = ~np.asarray(sees, bool) & (np.asarray(depth) > 0)
    if not todo.any():
        return out
    ref = rig.reference_camera
    ref_rot, ref_pos = np.asarray(ref.rotation, np.float64), np.asarray(ref.position, np.float64)
    rays = cached_rays(grid)[0][todo] @ ref_rot.T  # rig frame
    points = ref_pos + rays * np.asarray(depth, np.float64)[todo][:, None]
    best = np.full(len(points), np.inf)
    colour = out[todo]
    for cam in rig.cameras:
        if cam.name == ref.name:
            continue
        view = points - np.asarray(cam.position, np.float64)
        view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
        angle = np.arccos(np.clip((view * rays).sum(1), -1.0, 1.0))
        img = images[cam.name]
        u, v, ok = camera_projection(cam, img.shape[0], img.shape[1]).ray_to_pixel(view @ np.asarray(cam.rotation))
        take = np.asarray(ok, bool) & (angle < best)
        if take.any():
            ui = np.clip(np.rint(u[take]).astype(int), 0, img.shape[1] - 1)
            vi = np.clip(np.rint(v[take]).astype(int), 0, img.shape[0] - 1)
            colour[take] = img[vi, ui]
            best[take] = angle[take]
    out[todo] = colour
    return out


def _reference_image(images: Mapping[str, np.ndarray], rig: Rig, grid: ERP) -> np.ndarray:
    ref = rig.reference_camera
    img = images[ref.name]
    if MODELS[ref.model].panoramic and img.shape[:2] == grid.shape:
        return img
    t = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float()
    out = panoramas_in_grid(t, ref, ref, grid)
    return out.permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()


def predict(rig: Rig, images: Mapping[str, np.ndarray], matcher: Matcher, config: PipelineConfig | None = None,
            device: str | torch.device = "cpu", fusion_model: torch.nn.Module | None = None,
            progress: bool = False) -> Prediction:
    """Fused range and confidence in the reference camera's ERP grid, from ``images[camera name]``.

    ``fusion_model`` is used when ``config.fusion == "net"`` (a :class:`mcpdepth.fusion.FusionNet`, or a
    :class:`~mcpdepth.fusion.mode.ModeFusionNet`, fastest as :func:`~mcpdepth.fusion.mode.for_inference` gives it).
    ``progress`` shows a tqdm bar over the pairs (on stderr).
    """
    config = config or PipelineConfig()
    missing = [c.name for c in rig.cameras if c.name not in images]
    if missing:
        raise InputError(f"no image for camera(s) {', '.join(missing)}", str(rig.path) if rig.path else None)
    height, pair_h = output_size(rig, images, config)
    grid = ERP(height, 2 * height)
    ref = rig.reference_camera
    ref_img = _reference_image(images, rig, grid)
    # gray images for the photometric check of the pairs without the reference camera (3+ cameras), once each
    checked = config.photo_max > 0 and len(rig.cameras) > 2
    grays = {c.name: _gray(ref_img if c.name == ref.name else images[c.name]) for c in rig.cameras} if checked else {}
    ref_sees = sees_in_grid(ref, images[ref.name].shape[:2], grid)  # all of it for an ERP reference
    d_min = min_resolvable_disparity(matcher, pair_h, config.max_range_error)
    pairs = rig.pairs()

    def one_pair(pair: StereoPair) -> tuple[PairResult, np.ndarray | None]:
        proj, lp, rp, disp, conf = match_pair(matcher, images[pair.left.name], images[pair.right.name], pair,
                                              pair_h, config.min_depth, config.max_margin, device,
                                              config.max_disparity, config.match_tones,
                                              config.single_pair_ncc_floor if len(pairs) == 1 else 0.0)
        resolvable = disp >= d_min
        beyond = None
        if config.far_evidence and config.complete:  # matched, but beyond what this pair resolves
            beyond = splat_directions((disp > 0) & ~resolvable & (conf >= config.far_confidence), pair, proj, ref, grid)
        disp = np.where((conf >= config.min_confidence) & resolvable, disp, 0.0).astype(np.float32)
        conf = np.where(disp > 0, conf, 0.0).astype(np.float32)
        d_t = torch.from_numpy(disp).to(device)
        c_t = torch.from_numpy(conf).to(device)
        rng, rc = splat_pair(d_t, c_t, pair, proj, ref, grid, max_footprint=config.max_footprint)
        rng, rc = rng.float().cpu().numpy(), rc.float().cpu().numpy()
        if checked and ref.name not in (pair.left.name, pair.right.name):
            rng, rc = _photo_check(rng, rc, pair, grays, rig, grid, config, ref_sees)
        return PairResult(pair, proj, lp, rp, disp, conf, rng, rc), beyond

    t0 = time.perf_counter()
    threads = pair_threads(config, matcher, len(pairs))
    bar = functools.partial(tqdm, total=len(pairs), desc="pairs", unit="pair", disable=not progress, leave=False)
    if threads > 1:  # each pair is independent: while one pair's SGBM runs, another's numpy work fills the core
        with ThreadPoolExecutor(threads) as pool:
            done = list(bar(pool.map(one_pair, pairs)))
    else:
        done = [one_pair(pair) for pair in bar(pairs)]
    results = [r for r, _ in done]
    far_votes = [b for _, b in done if b is not None]
    far_bound = np.full(grid.shape, np.inf)
    for r, beyond in done:
        if beyond is not None:
            reach = r.projection.radius * r.pair.baseline / max(d_min, 1e-6)
            far_bound = np.where(beyond, np.minimum(far_bound, reach), far_bound)
    t1 = time.perf_counter()
    pair_ranges = np.stack([r.range for r in results])
    pair_confs = np.stack([r.range_confidence for r in results])
    ranges = torch.from_numpy(pair_ranges)[None].to(device)
    confs = torch.from_numpy(pair_confs)[None].to(device)
    tolerance, weighting = fusion_settings(config, matcher)
    relative = None
    # the pairs' relative precision: for the disparity weighting and the select head of a fusion network only
    selects = config.fusion == "net" and getattr(getattr(fusion_model, "config", None), "head", None) == "select"
    if weighting == "disparity" or selects:
        relative = relative_precision(ranges[0], [r.pair for r in results], ref, grid)[None]
    if weighting == "disparity":
        # the median does not care about scale; pixels without a candidate keep weight 1 (above MIN_WEIGHT)
        precision = torch.where(relative > 0, relative, torch.ones_like(relative))
    else:  # a pair's range noise at a given range goes as 1 / baseline: weigh the fused median by B^2
        precision = torch.tensor([r.pair.baseline ** 2 for r in results], dtype=ranges.dtype, device=ranges.device)
    depth, conf = fuse_classical(ranges, confs, rel_tolerance=tolerance, precision=precision)
    if config.fusion == "net":
        if fusion_model is None:
            raise InputError("fusion 'net' needs fusion weights (none given or shipped); use --fusion classical")
        fits = (fusion_model.config.n_pairs, fusion_model.config.n_cameras) == (len(results), len(rig.cameras))
        if not fits:
            raise InputError(f"the fusion network is for rigs of {fusion_model.config.n_cameras} cameras and "
                             f"{fusion_model.config.n_pairs} pairs, this rig has {len(rig.cameras)} and {len(results)}; "
                             "use --fusion classical", str(rig.path) if rig.path else None)
        # the network gives range only; the classical agreement stays the confidence, where any pair saw
        fused = _fuse_net(fusion_model, ranges, confs, relative, depth, conf, images, rig, grid, device, results)
        depth = torch.where(conf > 0, fused, 0.0)
    depth = depth[0].float().cpu().numpy()
    conf = conf[0].float().cpu().numpy()
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
    conf = np.clip(np.where(depth > 0, np.nan_to_num(conf), 0.0), 0, 1).astype(np.float32)
    if config.outlier_ratio > 0:
        depth, conf = drop_isolated_outliers(depth, conf, config.outlier_ratio, config.outlier_confidence)
    if config.fill_holes:
        depth, conf = fill_small_holes(depth, conf, config.fill_holes)
    measured = None
    t2 = time.perf_counter()
    if config.complete:
        geometry = RigGeometry(ref, [r.pair for r in results], {c.name: images[c.name].shape[:2] for c in rig.cameras},
                               pair_h, d_min,
                               [PairView(r.pair, r.projection, r.disparity, r.confidence) for r in results
                                if isinstance(r.projection, Cylindrical)])
        far = None
        if config.far_evidence:  # agreed on, and no pair confidently measured a surface there instead
            seen_far = _crossed_votes(far_votes, [r.pair for r in results], config.far_min_angle_deg)
            seen_far &= ~(pair_confs >= config.far_confidence).any(axis=0)
            far = np.where(seen_far, far_bound, 0.0).astype(np.float32)
        depth, conf, measured = complete_prediction(depth, conf, pair_ranges, ref_img, grid, config, geometry,
                                                    pair_confs, far=far)
    timings = {"pairs": t1 - t0, "fusion": t2 - t1, "completion": time.perf_counter() - t2}
    if not ref_sees.all():  # the point cloud behind a fisheye: the other cameras' colours
        ref_img = colours_behind(ref_img, depth, grid, rig, images, ref_sees)
    return Prediction(depth=depth, confidence=conf, grid=grid, reference=ref, image=ref_img, pairs=results,
                      measured=measured, timings=timings)


@dataclass(frozen=True)
class RigGeometry:
    """What the completion needs to know of the rig: which pairs could measure a point, who sees it."""

    reference: Camera
    pairs: Sequence[StereoPair]
    image_shapes: Mapping[str, tuple[int, int]]
    pair_height: int
    min_disparity: float

    def covering(self, depth: np.ndarray, grid: ERP, query: np.ndarray | None = None) -> np.ndarray:
        return pairs_covering(depth, grid, self.reference, self.pairs, self.image_shapes, self.pair_height,
                              self.min_disparity, query)

    #: each pair's matches (:class:`~mcpdepth.fusion.visibility.PairView`), for occlusion from its own cameras
    views: Sequence[PairView] = ()

    def reference_sees(self, grid: ERP) -> np.ndarray:
        """``(H, W)`` bool: the pixels of ``grid`` (the reference camera's ERP) inside its own image; a fisheye's
        ERP is blank beyond its field of view, where the colour segments are no surfaces."""
        return sees_in_grid(self.reference, self.image_shapes.get(self.reference.name), grid)

    def observers(self) -> list[np.ndarray]:
        return [np.asarray(c.position) for c in self._others()]

    def blockers(self) -> list:
        """Per observer (as :meth:`observers`), a function of world points: True where that camera's own pairs
        see a nearer surface in their direction (None for a camera without pair views)."""
        out = []
        for cam in self._others():
            mine = [v for v in self.views if cam.name in (v.pair.left.name, v.pair.right.name)]
            out.append(functools.partial(_blocked_in_any, mine, cam) if mine else None)
        return out

    def seen_past(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: world points some non-reference camera's pair confidently sees past (free space there)."""
        out = np.zeros(len(points), bool)
        for cam in self._others():
            for view in self.views:
                if cam.name in (view.pair.left.name, view.pair.right.name):
                    out |= view.sees_past(cam, points)
        return out

    def _others(self) -> list[Camera]:
        names = {c.name: c for p in self.pairs for c in (p.left, p.right)}
        return [c for n, c in names.items() if n != self.reference.name]


def _crossed_votes(votes: Sequence[np.ndarray], pairs: Sequence[StereoPair], min_angle_deg: float) -> np.ndarray:
    """``(H, W)`` bool: pixels two of ``votes`` (one mask per pair) mark, from pairs whose baselines are at least
    ``min_angle_deg`` apart (as lines): parallel pairs alias a repeated texture alike."""
    out = np.zeros(votes[0].shape, bool) if votes else np.zeros((0, 0), bool)
    axes = [np.asarray(p.right.position, np.float64) - np.asarray(p.left.position, np.float64) for p in pairs]
    axes = [a / np.linalg.norm(a) for a in axes]
    cos_max = math.cos(math.radians(min_angle_deg))
    for i in range(len(votes)):
        for j in range(i + 1, len(votes)):
            if abs(float(axes[i] @ axes[j])) <= cos_max:
                out |= votes[i] & votes[j]
    return out


def _blocked_in_any(views: Sequence[PairView], camera: Camera, points: np.ndarray) -> np.ndarray:
    blocked = np.zeros(len(points), bool)
    for view in views:
        blocked |= view.blocks(camera, points)
    return blocked


def complete_prediction(depth: np.ndarray, confidence: np.ndarray, pair_ranges: np.ndarray, image: np.ndarray,
                        grid: ERP, config: PipelineConfig, geometry: RigGeometry | None = None,
                        pair_confidences: np.ndarray | None = None, far: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(range, confidence, measured)`` of a fused map completed by :func:`complete_range`.

    - **Measured** pixels: ``config.measured_agreement`` pairs of ``pair_ranges`` ``(N, H, W)`` agree there
      (counting only candidates of ``pair_confidences`` ``(N, H, W)`` at least ``config.measured_confidence``,
      when given), or, with ``geometry``, only one pair could have measured the point (:func:`pairs_covering`)
      and its match has at least ``config.single_cover_confidence``; not, with ``config.rim_front``, on a plain
      segment's rim at the range of the occluder beside it (:func:`~mcpdepth.fusion.planes.occluded_rims`).
      They keep their confidence, and their range unless it lies within ``config.plane_snap`` of their
      segment's plane (``config.plane_snap_plain`` on a plain segment; on grids of at least
      ``config.plane_snap_min_height`` rows), which they then take.
    - **Inferred** pixels take the completion's range, capped in confidence at ``config.inferred_confidence``:
      a segment's plane (``config.segment_planes``; for a plain segment also its neighbours' planes along its
      edges, ``config.plane_neighbours``; a level or vertical plane about the scene's up, ``config.plane_upright``
      and ``config.upright_prior_deg``, from its measured pixels, else from all its matches
      (``config.plane_unmeasured``; two of them, level and vertical, where its matches hold both,
      ``config.plane_split_share``); the plane of its rim's matches, ``config.plane_rims``, or the level one,
      ``config.plane_level_rims``, or the vertical one, ``config.plane_vertical_rims``; a level plane seen around
      its foot over all of the segment out to its farthest fill, ``config.plane_level_reach``, and a vertical one
      from measured data likewise, ``config.plane_vertical_reach``), else the local
      fits: held inside the planes a segment's data allow (``config.plane_band_fit``); on a plain segment the
      farther of it and the fit from the segment's own matches (``config.plain_own_fit``), moved toward the
      vertical extrusion of its matches (``config.plain_extrusion``, ``config.extrusion_near``); under a plain
      segment's roof line against the sky, the roof line's vertical extrusion where the fill lies far off it
      (``config.skyline_extrusion``). On a plain segment no fill lies beyond the floor's distance along its foot
      (``config.footing_bound``; not in a fisheye reference's blank surround, :meth:`RigGeometry.reference_sees`).
    - Unconfirmed matches far behind every measurement of their textured segment around them are no data for
      the inferred pixels (``config.far_outlier_ratio``; one pair's alias of a repeated texture).
    - **Unknown** stay the pixels farther than ``config.max_gap_deg`` from a measured one and, with ``geometry``,
      those no pair could have measured at that range or no other camera sees (:func:`pairs_covering`,
      :func:`seen_by_another_camera`): the rig cannot observe them, and a fill there would be a guess.
      ``far`` ``(H, W)`` float is the range (m) some pairs matched beyond (0 = no evidence); there, and over the
      colour segments such pixels dominate (:func:`~mcpdepth.fusion.far.far_segments`), no fill is kept.
      A fisheye reference's blank surround (:meth:`RigGeometry.reference_sees`) keeps only its measured pixels
      unless ``config.fill_blind_surround``: no image there guides a fill.

    With one pair every match is measured, the local fits reach ``config.single_pair_gap_deg`` and only plain
    segments take planes (see :class:`PipelineConfig`).
    """
    single = len(pair_ranges) < 2  # one pair: nothing to cross-check, its matches are the measurements
    if single and config.single_pair_gap_deg <= 0:
        return depth, confidence, depth > 0
    if single:
        measured = depth > 0
    else:
        agree = cross_checked(pair_ranges, depth)
        confident = pair_ranges
        if pair_confidences is not None:
            confident = np.where(np.asarray(pair_confidences) >= config.measured_confidence, pair_ranges, 0.0)
        measured = (depth > 0) & (cross_checked(confident, depth) >= config.measured_agreement)
        if geometry is not None:  # where one pair alone could see the point, its confident match is the measurement
            candidates = (depth > 0) & ~measured & (agree >= 1) & (confidence >= config.single_cover_confidence)
            measured |= candidates & (geometry.covering(depth, grid, candidates) <= 1)
    weak = np.zeros_like(measured)
    if config.edge_band > 0 and grid.height >= config.edge_min_height:  # SGBM's windows straddle a jump
        weak = measured & near_range_jump(depth, config.edge_band, config.edge_ratio)
        measured &= ~weak
    planes = config.segment_planes
    rims = config.rim_front > 0 and not single
    far_known = far is not None and bool((np.asarray(far) > 0).any())
    outliers = config.far_outlier_ratio > 0 and not single
    labels = segment_image(image) if planes or rims or far_known or outliers else None
    data = depth
    blind = None  # a fisheye reference's blank surround, and a rim inside its edge where the image fades out
    if geometry is not None and not MODELS[geometry.reference.model].panoramic:
        rim = round(config.blind_rim_deg * grid.width / 360.0)
        blind = ~_seen(geometry.reference_sees(grid), rim)
    if rims:  # a plain surface's rim measured at the range of the edge in front of it: not data
        sky = far_segments(far, measured, labels) if far_known else None
        borrowed = occluded_rims(depth, measured, labels, grid, sky, front=config.rim_front)
        measured &= ~borrowed
        data = np.where(borrowed, 0.0, depth).astype(np.float32)
    # the colour segments that see the sky, over the final measured pixels: for the skyline and the far limit
    sky_bound = far_segments(far, measured, labels) if far_known else None
    limit = np.maximum(np.asarray(far, np.float32), sky_bound) if far_known else None  # seen past the reach
    plain = plain_segments(image, labels, config.plane_plain_gradient) if planes or outliers else None
    if outliers:  # one pair's alias of a repeated texture, or the wall behind a face it does not see
        radius = max(1, round(config.far_outlier_deg * grid.width / 360.0))
        behind = far_outliers(data, measured, labels, (data > 0) & ~measured & ~plain, radius,
                              ratio=config.far_outlier_ratio, min_count=config.far_outlier_count)
        data = np.where(behind, 0.0, data).astype(np.float32)
    weight = np.where(measured, confidence, config.single_pair_weight * confidence).astype(np.float32)
    fit, support = complete_range(data, weight, image, grid, smoothness=config.completion_smoothness)
    if planes:
        # the segment rules see none of a fisheye reference's blank surround: its "segment" is no surface
        seg_data, seg_measured = data, measured
        if blind is not None:
            seg_data, seg_measured = np.where(blind, 0.0, data).astype(np.float32), measured & ~blind
        plane, accepted = segment_planes(seg_data, seg_measured, labels, grid, extent=config.plane_extent,
                                         min_inlier_fraction=config.plane_inlier_fraction,
                                         edge_rim=config.plane_edge_rim, plain=plain,
                                         hull_margin=config.plane_hull_margin)
        if config.plane_neighbours:  # a plain segment measured on one side: its edges with planes fix it
            plane, accepted = neighbour_planes(seg_data, seg_measured, labels, grid, plane, accepted, plain,
                                               extent=config.plane_extent, edge_rim=config.plane_edge_rim,
                                               min_inlier_fraction=config.plane_inlier_fraction)
        prior = np.array([0.0, -1.0, 0.0]) if config.upright_prior_deg > 0 else None  # the image's up
        up = scene_up(plane, accepted, labels, grid, prior=prior, prior_deg=config.upright_prior_deg
                      ) if config.plane_upright else None
        band = None
        if up is not None:  # the rest: level or vertical, where their own scattered data pick one
            band = np.zeros((2,) + grid.shape, np.float32) if config.plane_band_fit > 0 else None
            plane, accepted = upright_planes(seg_data, seg_measured, labels, grid, plane, accepted, plain, up,
                                             extent=config.plane_extent, edge_rim=config.plane_edge_rim,
                                             min_inlier_fraction=config.plane_inlier_fraction, band=band,
                                             band_fit=config.plane_band_fit)
        extruded = np.zeros(grid.shape, np.float32)  # walls and facades stand upright: their matches per column
        if config.plain_extrusion > 0 and up is not None and (plain & (plane <= 0)).any():
            extruded = vertical_extrusions(seg_data, seg_measured, labels, grid, plain & (plane <= 0), plain, up,
                                           lateral_rim_deg=config.extrusion_side_deg)
        before_unmeasured = accepted
        if config.plane_unmeasured > 0 and up is not None and not single:  # the rest: from all their matches
            plane, accepted = unmeasured_upright_planes(seg_data, labels, grid, plane, accepted, plain, up,
                                                        covered=extruded > 0,
                                                        max_covered=config.plane_unmeasured_extruded,
                                                        min_inlier_fraction=config.plane_unmeasured,
                                                        split_share=config.plane_split_share,
                                                        extent=config.plane_extent, edge_rim=config.plane_edge_rim)
        from_all_matches = accepted & ~before_unmeasured  # planes through unchecked matches: kept to their hull
        if config.plane_rims:  # the rest: the plane of their creases, where those surround them
            plane, accepted = rim_planes(seg_data, seg_measured, labels, grid, plane, accepted, plain,
                                         check_interior=not single)
        seen_past = limit > 0 if far_known else None  # the sky, which no ceiling meets
        image_up = np.array([0.0, -1.0, 0.0])  # ceilings lie that way: 360° cameras are mostly held upright
        if config.plane_level_rims and up is not None:  # the rest: a level plane through their creases
            plane, accepted = level_rim_planes(seg_data, seg_measured, labels, grid, plane, accepted, plain, up,
                                               check_interior=not single, sky=seen_past, above=image_up)
        if config.plane_vertical_rims and up is not None:  # the rest: a vertical plane through their creases
            plane, accepted = vertical_rim_planes(seg_data, seg_measured, labels, grid, plane, accepted, plain, up,
                                                  extent=config.plane_extent, check_interior=not single,
                                                  sky=seen_past)
        if config.plane_level_reach and up is not None and not single:  # a ceiling's plane out to its creases
            plane = level_plane_reach(plane, accepted, labels, grid, up, plain, sky=seen_past, above=image_up,
                                      data=seg_data)
        if config.plane_vertical_reach and up is not None and not single:  # a wall's plane past its inliers' hull
            plane = vertical_plane_reach(plane, accepted, labels, grid, up, plain & ~from_all_matches, seg_data,
                                         seg_measured, sky=seen_past)
        snapped_to = plane  # a one-pair rig's textured segments: no fill from their plane, but their matches snap
        if single:  # one pair's plane is contradicted by nothing: only where its matches cannot be better
            plane = np.where(plain, plane, 0.0)
        open_plain = plain & (plane <= 0)  # where a plain segment keeps its local fit
        if config.plain_own_fit and grid.height % 2 == 0 and open_plain.any():  # a leak from a nearer object
            own = complete_within_segments(seg_data, weight, labels, grid, smoothness=config.completion_smoothness)
            fit = np.where(open_plain & (own > 0), np.maximum(fit, own), fit)
        if config.plain_extrusion > 0 and up is not None and open_plain.any():
            extruded = np.where(open_plain, extruded, 0.0)  # a segment's extrusion does not depend on where
            # held near the local fit, more room farther (the local fits on plain segments run too near): a column
            # that holds a near building below a far one's roof line carries the far one's distance
            capped = np.where(fit > 0, np.clip(extruded, fit / config.extrusion_near, config.plain_extrusion * fit),
                              extruded)
            fit = np.where(extruded > 0, capped, fit).astype(np.float32)
        if band is not None:  # where the data allow a family of planes, the fit stays in it
            fit = plane_band(fit, band)
        if config.plane_local_deg > 0 and not single:  # a merged surface's measurements say the plane is not there
            radius = max(1, round(config.plane_local_deg * grid.width / 360.0))
            textured = ~plain & (plane > 0)
            off = contradicted_plane_fills(seg_data, seg_measured & ~plain, plane, textured & ~measured, radius,
                                           tolerance=config.plane_local_tolerance)
            plane = np.where(off, 0.0, plane).astype(np.float32)
        fit = np.where(plane > 0, plane, fit)
        if config.skyline_extrusion > 0 and far_known and up is not None:  # a facade's roof line against the sky
            longest = max((p.baseline for p in geometry.pairs), default=0.0) if geometry is not None else 0.0
            seen_depth = depth if blind is None else np.where(blind, 0.0, depth)
            roofed = skyline_extrusions(seen_depth, seg_measured, labels, grid, plain, sky_bound > 0, up,
                                        stop=config.skyline_stop, max_range=config.skyline_baselines * longest)
            off = np.abs(np.log(np.maximum(fit, 1e-9) / np.maximum(roofed, 1e-9))) > config.skyline_extrusion
            fit = np.where(plain & ~measured & (roofed > 0) & (fit > 0) & off, roofed, fit).astype(np.float32)
        if config.footing_bound > 0 and up is not None and not single:  # nothing stands beyond the floor
            bounded = plain & ~measured
            if blind is not None:  # not the segments of a fisheye's blank surround: no surfaces, no feet
                bounded &= ~blind & (_segment_share(labels, blind) <= 0.5)[labels]
            ceiling = footing_bounds(seg_data, seg_measured, snapped_to, accepted, labels, grid, bounded, up,
                                     violation=config.footing_violation, fill=fit)
            over = (ceiling > 0) & (fit > config.footing_bound * ceiling)
            fit = np.where(over, ceiling, fit).astype(np.float32)
        if config.plane_snap > 0 and grid.height >= config.plane_snap_min_height:  # less noisy than any one match
            tolerance = np.where(plain, config.plane_snap_plain, config.plane_snap)  # a plain one's matches: guesses
            near = np.abs(np.log(np.maximum(depth, 1e-9) / np.maximum(snapped_to, 1e-9))) < tolerance
            depth = np.where(measured & (snapped_to > 0) & near, snapped_to, depth).astype(np.float32)
    if blind is not None and not config.fill_blind_surround:  # no image there: nothing to infer from
        fit = np.where(blind, 0.0, fit).astype(np.float32)
    if geometry is not None:
        kept = (fit > 0) & ~measured  # measured pixels keep their own range below
        fit = np.where(kept & (geometry.covering(fit, grid, kept) > 0), fit, 0.0)
    gap = config.single_pair_gap_deg if single else config.max_gap_deg
    distance = erp_angular_distance(measured | weak)
    reach = distance <= gap
    if single and planes:  # a plain segment's plane reaches as far as with more pairs
        reach |= (plane > 0) & (distance <= config.max_gap_deg)
    fit = np.where(reach, fit, 0.0)
    out = np.where(measured, depth, fit).astype(np.float32)
    if geometry is not None:  # a fill no other camera sees is a guess: left unknown
        seen = seen_by_another_camera(out, grid, geometry.reference, geometry.observers(), query=~measured,
                                      blockers=geometry.blockers())
        if geometry.views:  # a fill some camera confidently sees through is not there
            filled = ~measured & seen & (out > 0)
            seen[filled] = ~geometry.seen_past(_points(out, grid, geometry.reference, filled))
        out = np.where(~measured & ~seen, 0.0, out).astype(np.float32)
    if far_known:  # where the pairs saw past their reach no fill is kept: nearer ones are contradicted, farther
        # ones unresolvable
        nothing = ~measured & (limit > 0)
        out = np.where(nothing, 0.0, out).astype(np.float32)
        weak &= ~nothing
    restored = weak & (out <= 0)  # where the completion found nothing better, a weak match stays (as inferred)
    out = np.where(restored, depth, out).astype(np.float32)
    support = np.where(restored, confidence, support)
    if config.fill_extent > 0 and measured.any():  # nothing the rig measured lies that far: a fill there is a guess
        farthest = max(float(depth[measured].max()), float(np.max(far)) if far_known else 0.0)
        out = np.where(~measured & (out > config.fill_extent * farthest), 0.0, out).astype(np.float32)
    conf = np.where(measured, confidence, np.minimum(support, config.inferred_confidence)).astype(np.float32)
    return out, np.where(out > 0, conf, 0.0).astype(np.float32), measured


def near_range_jump(depth: np.ndarray, radius: int, ratio: float) -> np.ndarray:
    """Known pixels of ``depth`` ``(H, W)`` within ``radius`` px of a range jump: the largest and the smallest
    known range in their ``(2r+1)^2`` window differ by more than ``ratio`` (columns wrap)."""
    known = depth > 0
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    pad = lambda x: np.concatenate([x[:, -radius:], x, x[:, :radius]], axis=1)  # noqa: E731
    big = cv2.dilate(pad(np.where(known, depth, 0).astype(np.float32)), k, borderType=cv2.BORDER_REPLICATE)
    small = cv2.erode(pad(np.where(known, depth, np.inf).astype(np.float32)), k, borderType=cv2.BORDER_REPLICATE)
    big, small = big[:, radius:-radius], small[:, radius:-radius]
    return known & (big > ratio * small)


def _windows(x: np.ndarray, radius: int, outside: float, periodic_columns: bool) -> np.ndarray:
    """The ``(2r+1)^2`` values around every pixel of ``x`` ``(H, W)``: a read-only view ``(H, W, (2r+1)^2)``.

    Rows beyond the image read ``outside``; columns wrap when ``periodic_columns`` (ERP), else read ``outside``.
    The window's center is entry ``(2r+1)^2 // 2``.
    """
    r = radius
    if periodic_columns:
        x = np.concatenate([x[:, -r:], x, x[:, :r]], axis=1)
    else:
        x = np.pad(x, ((0, 0), (r, r)), constant_values=outside)
    x = np.pad(x, ((r, r), (0, 0)), constant_values=outside)
    k = 2 * r + 1
    h, w = x.shape[0] - 2 * r, x.shape[1] - 2 * r
    return np.lib.stride_tricks.sliding_window_view(x, (k, k)).reshape(h, w, k * k)


def drop_isolated_outliers(depth: np.ndarray, confidence: np.ndarray, ratio: float = 2.0,
                           max_confidence: float = 0.5, periodic_columns: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Zero the pixels of a range map ``(H, W)`` (0 = unknown) that disagree with their 5x5 neighbourhood.

    A known pixel is dropped when its range differs from the median of the known ranges around it (5x5,
    itself included; the lower median for an even count) by more than a factor ``ratio`` and its
    confidence is below ``max_confidence``.
    Columns wrap when ``periodic_columns`` (ERP). Returns new float32 arrays.
    """
    if ratio <= 1:
        raise ValueError(f"ratio must be > 1, got {ratio}")
    known = np.isfinite(depth) & (depth > 0)
    log_d = np.log(np.where(known, depth, 1.0)).astype(np.float32)
    # the median over the known pixels of each window: unknown ones (and those off the image) sort last
    ordered = np.sort(_windows(np.where(known, log_d, np.inf), 2, np.inf, periodic_columns), axis=-1)
    count = np.isfinite(ordered).sum(-1)
    median = np.take_along_axis(ordered, np.maximum(count - 1, 0)[..., None] // 2, axis=-1)[..., 0]
    outlier = known & (np.abs(log_d - median) > np.log(ratio)) & (confidence < max_confidence)
    return (np.where(outlier, 0.0, depth).astype(np.float32), np.where(outlier, 0.0, confidence).astype(np.float32))


def fill_small_holes(depth: np.ndarray, confidence: np.ndarray, min_neighbours: int = 5,
                     periodic_columns: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Fill pinholes of a range map ``(H, W)`` (0 = unknown) from their 8 neighbours, in one pass.

    A pixel is filled when at least ``min_neighbours`` (1..8) neighbours are known: it takes their median
    range, and their median confidence scaled by the known fraction. Columns wrap when
    ``periodic_columns`` (ERP); rows do not. Larger holes stay unknown (their surroundings may be two
    different surfaces), as do known pixels. Returns new float32 arrays.
    """
    if not 1 <= min_neighbours <= 8:
        raise ValueError(f"min_neighbours must be in 1..8, got {min_neighbours}")
    known = np.isfinite(depth) & (depth > 0)
    neighbours = [0, 1, 2, 3, 5, 6, 7, 8]  # the 3x3 window without its center

    def around(x):
        return _windows(np.where(known, x, np.nan).astype(np.float32), 1, np.nan, periodic_columns)[..., neighbours]

    nd = around(depth)
    count = np.isfinite(nd).sum(-1)
    fill = ~known & (count >= min_neighbours)
    if not fill.any():
        return depth.astype(np.float32), confidence.astype(np.float32)
    d_fill = np.nanmedian(nd[fill], axis=-1)
    c_fill = np.nanmedian(around(confidence)[fill], axis=-1) * count[fill] / 8.0
    out_d, out_c = depth.astype(np.float32).copy(), confidence.astype(np.float32).copy()
    out_d[fill], out_c[fill] = d_fill, c_fill
    return out_d, out_c


def sees_in_grid(camera: Camera, shape: tuple[int, int] | None, grid: ERP) -> np.ndarray:
    """``(H, W)`` bool: the pixels of ``grid`` (``camera``'s own ERP) inside its ``shape`` image (all of them for a
    panoramic camera, or without a shape)."""
    if shape is None or MODELS[camera.model].panoramic:
        return np.ones(grid.shape, bool)
    _, _, valid = camera_projection(camera, *shape).ray_to_pixel(cached_rays(grid)[0])
    return np.asarray(valid, bool)


def _gray(image: np.ndarray) -> np.ndarray:
    """Lightly blurred float32 gray (0..255): the photometric check compares regions, not aliased pixels."""
    return cv2.GaussianBlur(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), 1.0)


def _photo_check(rng: np.ndarray, conf: np.ndarray, pair: StereoPair, grays: Mapping[str, np.ndarray], rig: Rig,
                 grid: ERP, config: PipelineConfig, sees: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Down-weight / drop a non-reference pair's candidates whose colour disagrees with the reference's.

    ``grays`` holds :func:`_gray` of every camera's image, the reference's resampled into ``grid``; ``sees``
    ``(H, W)`` bool, the pixels the reference's image covers (:func:`sees_in_grid`; None: all).
    """
    ref = rig.reference_camera
    # where the reference's own image is blank (beyond a fisheye's field of view) there is nothing to compare with:
    # those candidates stay unchecked, and the blank pixels stay out of the gain match
    checked = rng if sees is None else np.where(sees, rng, 0.0)
    res = np.stack([reprojection_residual(checked, grid, grays[ref.name], ref, cam, grays[cam.name])
                    for cam in (pair.left, pair.right)])
    # the worse of the pair's two views: the background seen past a near object disagrees in both
    e = np.where(np.isnan(res).all(0), 0.0, np.nan_to_num(res, nan=-1.0).max(0))
    keep = (rng > 0) & (e <= config.photo_max)
    conf = np.where(keep, conf * np.exp(-np.square(e / config.photo_scale)), 0.0).astype(np.float32)
    return np.where(keep, rng, 0.0).astype(np.float32), conf


def _fuse_net(model: torch.nn.Module, ranges: torch.Tensor, confs: torch.Tensor, relative: torch.Tensor,
              prior: torch.Tensor, prior_conf: torch.Tensor, images: Mapping[str, np.ndarray], rig: Rig, grid: ERP,
              device, results: Sequence["PairResult"] = ()) -> torch.Tensor:
    ref = rig.reference_camera
    if getattr(model.config, "arch", "unet") == "mode" and model.config.grid == "cassini":
        return _fuse_mode_cassini(model, results, images, rig, grid, device)
    pans = [panoramas_in_grid(torch.from_numpy(np.ascontiguousarray(images[c.name])).permute(2, 0, 1).float()
                              .to(device) / 255.0, c, ref, grid) for c in rig.cameras]
    pans = torch.cat(pans, 0)[None].clamp(0, 1)
    with torch.no_grad():
        if model.config.head == "select":
            return model(ranges, confs, pans, precision=relative, prior=prior, prior_confidence=prior_conf)
        return model(ranges, confs, pans)


def _fuse_mode_cassini(model: torch.nn.Module, results: Sequence["PairResult"], images: Mapping[str, np.ndarray],
                       rig: Rig, grid: ERP, device) -> torch.Tensor:
    """The reference fusion network (:class:`~mcpdepth.fusion.mode.ModeFusionNet`) where it was trained: in the
    first pair's Cassini grid (``2H x H`` for an ``H x 2H`` output, the grid in the first pair's frame, centred
    on the reference camera), every pair splatted there and every camera's colours turned into its orientation,
    as Deep360's ``12_rgb1, 12_rgb2, 34_rgb1, 34_rgb2`` are; the range comes back to the ERP by nearest
    samples, as MCPDepth's ``cassini2Equirec`` does for its evaluation."""
    from .fusion.splat import pair_grid_rotation
    from .geometry.cassini import Cassini
    from .geometry.remap import build_map, remap

    ref = rig.reference_camera
    first = results[0].pair
    if first.left.name != ref.name:
        raise InputError(f"the reference fusion network fuses in the first pair's Cassini grid, whose left camera "
                         f"must be the reference ({ref.name}); the first pair is {first.name}",
                         str(rig.path) if rig.path else None)
    cgrid = Cassini(2 * grid.height, grid.height)
    rot = pair_grid_rotation(first, ref)
    ranges, confs = [], []
    for r in results:
        d = torch.from_numpy(r.disparity).to(device)
        c = torch.from_numpy(r.confidence).to(device)
        rng, rc = splat_pair(d, c, r.pair, r.projection, ref, cgrid, rotation_to_grid=rot)
        ranges.append(rng.float())
        confs.append(rc.float())
    pans = [panoramas_in_grid(torch.from_numpy(np.ascontiguousarray(images[c.name])).permute(2, 0, 1).float()
                              .to(device) / 255.0, c, ref, cgrid, rot) for c in rig.cameras]
    inputs = (torch.stack(ranges)[None], torch.stack(confs)[None], torch.cat(pans, 0)[None].clamp(0, 1))
    with torch.no_grad():  # channels-last, as a net prepared by fusion.mode.for_inference keeps its weights
        out = model(*(t.contiguous(memory_format=torch.channels_last) for t in inputs))
    return remap(out, build_map(cgrid, grid, rotation=rot), mode="nearest")


def range_to_points(depth: np.ndarray, grid: ERP, image: np.ndarray | None = None, stride: int = 1
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """Points ``(N, 3)`` (m, the grid's camera frame) of the known pixels of a range map, with their colors."""
    u, v = grid.pixel_grid()
    rays, _ = grid.pixel_to_ray(u[::stride, ::stride], v[::stride, ::stride])
    d = depth[::stride, ::stride]
    ok = np.isfinite(d) & (d > 0)
    pts = (rays[ok] * d[ok, None]).astype(np.float32)
    cols = image[::stride, ::stride][ok] if image is not None else None
    return pts, cols


def depth_to_png(depth: np.ndarray) -> np.ndarray:
    """Range (m, 0 = unknown) as uint16 millimeters, saturating at 65535 (``shared/spec/conventions.md``)."""
    mm = np.rint(np.where(np.isfinite(depth) & (depth > 0), depth, 0.0) * 1000.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def write_outputs(prediction: Prediction, out_dir: str | Path, max_depth: float | None = None,
                  exr: bool = False, pairs: bool = False) -> dict[str, Path]:
    """Write the spec's outputs into ``out_dir``, each file atomically; returns ``{name: path}``.

    ``depth.npy`` (float32 range, 0 = unknown), ``depth.png`` (uint16 mm), ``confidence.npy``,
    ``points.ply`` (colored, reference camera frame), ``depth_color.png``, ``confidence_color.png``, and
    where the prediction was completed ``measured.png`` (uint8: 255 measured, 0 inferred or unknown); with
    ``exr`` also ``depth.exr`` (float32 range in metres, 0 = unknown, channel ``Y``, ZIP), which tools that read
    EXR depth (Blender, Nuke, OpenCV builds with the codec) take as it is; with ``pairs`` also ``pairs.npz``,
    each pair's aligned range in the grid (float32, 0 = none, one array per pair name), what the fusion saw.
    """
    from .io.atomic import check_writable_dir
    from .io.exr import write_exr
    from .io.images import write_image, write_npy, write_npz
    from .io.ply import write_ply
    from .visualize import colorize_confidence, colorize_depth

    out = check_writable_dir(out_dir)
    pts, cols = range_to_points(prediction.depth, prediction.grid, prediction.image)
    return {
        "depth.npy": write_npy(out / "depth.npy", prediction.depth.astype(np.float32)),
        "depth.png": write_image(out / "depth.png", depth_to_png(prediction.depth)),
        "confidence.npy": write_npy(out / "confidence.npy", prediction.confidence.astype(np.float32)),
        "points.ply": write_ply(out / "points.ply", pts, cols),
        "depth_color.png": write_image(out / "depth_color.png", colorize_depth(prediction.depth, max_depth)),
        "confidence_color.png": write_image(out / "confidence_color.png", colorize_confidence(prediction.confidence)),
        **({} if prediction.measured is None else
           {"measured.png": write_image(out / "measured.png", np.where(prediction.measured, 255, 0).astype(np.uint8))}),
        **({"depth.exr": write_exr(out / "depth.exr", prediction.depth.astype(np.float32))} if exr else {}),
        **({"pairs.npz": write_npz(out / "pairs.npz", **{r.pair.name: r.range.astype(np.float32)
                                                         for r in prediction.pairs})} if pairs else {}),
    }
