"""Real captures (``../shared/realdata``, skipped when absent): the calibration conventions and cross-pair consistency.

- SweepNet's 4-fisheye rig (OCamCalib + poses.txt): rectified pairs put matched features on one row only with
  the importer's convention (poses camera-to-rig), and where two pairs see the same point their depths agree.
- 360SD-Net's top-bottom ERP pair (baseline not published: 0.2 m, the authors' synthetic value): rows match and
  disparities are positive with the upper camera as L.
Small images keep it quick (fisheyes at 1/4 size, 256-row pair panoramas).
"""

from pathlib import Path

import cv2
import numpy as np
import pytest

from mcpdepth.calibration import rig_from_ocamcalib
from mcpdepth.cli.rig import DEFAULT_TOP_BOTTOM_BASELINE_M, top_bottom_rig
from mcpdepth.geometry.cylindrical import Cylindrical
from mcpdepth.geometry.erp import ERP
from mcpdepth.geometry.stereo import cylindrical_disparity_to_range
from mcpdepth.pairs import pair_projection, rectification_map, rectify_pair
from mcpdepth.rig import rig_from_json

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata"
SWEEP = REAL / "sweepnet-real-indoor"
SD360 = REAL / "360sd-realworld"
pytestmark = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/realdata is not here")

SCALE = 0.25
PAIR_HEIGHT = 256
#: pairs of neighbouring cameras (~0.3 m, 90° apart): the opposite pairs overlap only in a thin band at the rims
NEIGHBOURS = ("cam1-cam2", "cam2-cam3", "cam3-cam4", "cam1-cam4")


def _sweep_rig(invert: bool = False):
    data = rig_from_ocamcalib(SWEEP, fov_deg=220)
    if invert:  # the other reading of poses.txt: rig-to-camera
        for cam in data["cameras"]:
            r, t = np.array(cam["rotation"]), np.array(cam["position"])
            cam["rotation"], cam["position"] = r.T.tolist(), (-r.T @ t).tolist()
    return rig_from_json(data)


def _sweep_images(frame: str) -> dict[str, np.ndarray]:
    out = {}
    for i in range(1, 5):
        img = cv2.imread(str(SWEEP / f"cam{i}" / f"{frame}.png"), cv2.IMREAD_COLOR)
        out[f"cam{i}"] = np.ascontiguousarray(cv2.resize(img, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA)[..., ::-1])
    return out


def _row_offsets(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column differences (L - R) of SIFT matches (ratio test) between two rectified images."""
    sift = cv2.SIFT_create(2000)
    gl, gr = (cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY) for a in (left, right))
    (kl, dl), (kr, dr) = sift.detectAndCompute(gl, None), sift.detectAndCompute(gr, None)
    if dl is None or dr is None:
        return np.zeros(0), np.zeros(0)
    good = [m[0] for m in cv2.BFMatcher().knnMatch(dl, dr, k=2) if len(m) == 2 and m[0].distance < 0.75 * m[1].distance]
    pl = np.array([kl[g.queryIdx].pt for g in good]).reshape(-1, 2)
    pr = np.array([kr[g.trainIdx].pt for g in good]).reshape(-1, 2)
    return pl[:, 1] - pr[:, 1], pl[:, 0] - pr[:, 0]


def _epipolar_fraction(rig, images) -> float:
    """Share of feature matches, over the neighbour pairs, that lie within 1 px of the same row."""
    dst = pair_projection(PAIR_HEIGHT)
    dys = []
    for pair in rig.pairs():
        if pair.name in NEIGHBOURS:
            dy, _ = _row_offsets(*rectify_pair(images[pair.left.name], images[pair.right.name], pair, dst))
            dys.append(dy)
    dy = np.concatenate(dys)
    assert dy.size > 50
    return float(np.mean(np.abs(dy) < 1.0))


def test_sweepnet_pose_convention_puts_matches_on_rows():
    images = _sweep_images("00001")
    right = _epipolar_fraction(_sweep_rig(), images)
    wrong = _epipolar_fraction(_sweep_rig(invert=True), images)
    print(f"\nSweepNet matches within 1 px of their row: camera-to-rig {right:.2f}, rig-to-camera {wrong:.2f}")
    assert right > 0.5 and wrong < 0.25


def _sgbm(left: np.ndarray, right: np.ndarray, num: int) -> np.ndarray:
    """Left disparity (px, NaN = none) of gray images, left-right checked (OpenCV SGBM; R->L by mirroring)."""
    sgbm = cv2.StereoSGBM_create(0, num, 5, P1=8 * 25, P2=48 * 25, uniquenessRatio=5, speckleWindowSize=50,
                                 speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    dl = sgbm.compute(left, right).astype(np.float32) / 16
    dr = sgbm.compute(right[:, ::-1].copy(), left[:, ::-1].copy())[:, ::-1].astype(np.float32) / 16
    cols = np.arange(left.shape[1])[None] - np.rint(dl).astype(int)
    back = dr[np.arange(left.shape[0])[:, None], np.clip(cols, 0, left.shape[1] - 1)]
    ok = (dl > 0) & (cols >= 0) & (np.abs(back - dl) <= 1.0)
    return np.where(ok, dl, np.nan)


def _pair_ranges(rig, images, grid: ERP) -> dict[str, np.ndarray]:
    """Range of each neighbour pair in the reference camera's ERP grid (0 = none), nearest-pixel z-buffer.

    Each pair is rectified on a cylinder widened by the search range (so every left column has its match
    inside the right image), matched with SGBM, masked to the lenses' FoV, lifted to 3D and projected.
    """
    ref = rig.reference_camera
    out = {}
    for pair in rig.pairs():
        if pair.name not in NEIGHBOURS:
            continue
        proj = pair_projection(PAIR_HEIGHT)
        num = 64
        wide = Cylindrical(height=proj.height, width=proj.width + 2 * num, radius=proj.radius)
        li, ri = images[pair.left.name], images[pair.right.name]
        lw, rw = (cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY) for a in rectify_pair(li, ri, pair, wide))
        valid_l = rectification_map(pair.left, li.shape[:2], pair, wide).valid
        valid_r = rectification_map(pair.right, ri.shape[:2], pair, wide).valid
        disp = _sgbm(lw, rw, num)
        cols = np.arange(wide.width)[None] - np.nan_to_num(np.rint(disp), nan=0).astype(int)
        ok = valid_l & np.isfinite(disp) & valid_r[np.arange(wide.height)[:, None], np.clip(cols, 0, wide.width - 1)]
        rng = cylindrical_disparity_to_range(np.where(ok, disp, 0), wide, pair.baseline)
        rays, _ = wide.rays()
        pts = (rays * rng[..., None])[rng > 0] @ pair.rotation.T + pair.left.position  # pair -> rig
        local = (pts - ref.position) @ ref.rotation  # rig -> reference camera
        dist = np.linalg.norm(local, axis=1)
        u, v, _ = grid.ray_to_pixel(local / dist[:, None])
        flat = np.rint(v).astype(int).clip(0, grid.height - 1) * grid.width + np.rint(u).astype(int) % grid.width
        zbuf = np.full(grid.height * grid.width, np.inf)
        np.minimum.at(zbuf, flat, dist)
        out[pair.name] = np.where(np.isfinite(zbuf), zbuf, 0).reshape(grid.shape)
    return out


@pytest.mark.parametrize("frame", ["00001", "00002"])
def test_sweepnet_pairs_agree_where_they_overlap(frame):
    rig = _sweep_rig()
    grid = ERP(PAIR_HEIGHT // 2, PAIR_HEIGHT)
    ranges = _pair_ranges(rig, _sweep_images(frame), grid)
    rng = np.random.default_rng(0)
    same, unrelated = [], []
    names = sorted(ranges)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            ra, rb = ranges[a], ranges[b]
            both = (ra > 0) & (rb > 0)
            x, y = ra[both], rb[both]
            same.append(np.abs(x - y) / (0.5 * (x + y)))
            other = rb[rb > 0][rng.integers(0, int((rb > 0).sum()), x.size)]  # b's depth at unrelated pixels
            unrelated.append(np.abs(x - other) / (0.5 * (x + other)))
    same, unrelated = np.concatenate(same), np.concatenate(unrelated)
    med_same, med_unrelated = float(np.median(same)), float(np.median(unrelated))
    print(f"\nSweepNet {frame}: {same.size} pixels seen by two pairs, median relative disagreement "
          f"{med_same:.3f} (unrelated pixels {med_unrelated:.3f})")
    assert same.size > 1000
    assert med_same < 0.2 and med_same < 0.5 * med_unrelated
    depth = np.concatenate([r[r > 0] for r in ranges.values()])
    assert 1.0 < float(np.median(depth)) < 6.0  # an office room


@pytest.mark.skipif(not SD360.is_dir(), reason="360sd-realworld is not here")
def test_360sd_top_bottom_pair_rows_and_disparity_sign():
    rig = rig_from_json(top_bottom_rig(DEFAULT_TOP_BOTTOM_BASELINE_M))
    pair = rig.pairs()[0]
    assert pair.name == "up-down"
    up, down = (np.ascontiguousarray(cv2.imread(str(SD360 / f"image_{n}" / "room.png"))[..., ::-1]) for n in ("up", "down"))
    dy, dx = _row_offsets(*rectify_pair(up, down, pair, pair_projection(2 * up.shape[0] // 2)))
    close = np.abs(dy) < 1.0
    print(f"\n360SD room: {dy.size} matches, {close.mean():.2f} within 1 px of their row, "
          f"{(dx[close] > -0.5).mean():.2f} of those with disparity >= 0")
    assert dy.size > 50 and close.mean() > 0.6 and (dx[close] > -0.5).mean() > 0.9


def test_self_calibration_on_the_real_rigs_keeps_or_improves_the_row_alignment():
    """360SD-Net's hall pair is corrected (its matches' median row error drops); SweepNet's fisheyes overlap too
    little for a significant correction at this size, and the calibration is kept unchanged (not made worse)."""
    from mcpdepth.calibration.refine import refine_rig
    from mcpdepth.io.images import read_image

    images = {"up": read_image(SD360 / "image_up" / "hall.png"), "down": read_image(SD360 / "image_down" / "hall.png")}
    rig = rig_from_json(top_bottom_rig(DEFAULT_TOP_BOTTOM_BASELINE_M))
    res = refine_rig(rig, images, 512)
    print(f"\n360SD-Net hall: {res.summary()}")
    assert res.applied and 0.02 < res.rotation_deg["down"] < 0.5
    (before, _), (after, _) = res.row_error_px["up-down"]
    assert after < before
    sweep, sweep_images = _sweep_rig(), _sweep_images("00001")
    kept = refine_rig(sweep, sweep_images, PAIR_HEIGHT)
    print(f"SweepNet: {kept.summary()}")
    assert _epipolar_fraction(kept.rig, sweep_images) >= _epipolar_fraction(sweep, sweep_images)


def test_the_pipeline_on_the_360sd_pair_matches_only_in_the_right_order():
    """``predict`` itself (SGBMMatcher, the pipeline's splat) on a real top-bottom pair: a room's ranges over most
    of what the pair can see; with the cameras' images swapped (a loader bug) the disparities turn negative
    and almost nothing is matched (the control)."""
    from mcpdepth.io.images import read_image
    from mcpdepth.matching import SGBMMatcher
    from mcpdepth.pipeline import PipelineConfig, predict

    rig = rig_from_json(top_bottom_rig(DEFAULT_TOP_BOTTOM_BASELINE_M))
    up, down = (read_image(SD360 / f"image_{n}" / "room.png") for n in ("up", "down"))
    config = PipelineConfig(height=128)
    right = predict(rig, {"up": up, "down": down}, SGBMMatcher(), config)
    swapped = predict(rig, {"up": down, "down": up}, SGBMMatcher(), config)
    cover, cover_swapped = float((right.depth > 0).mean()), float((swapped.depth > 0).mean())
    print(f"\n360SD room through predict: coverage {cover:.2f} (swapped images {cover_swapped:.2f}), "
          f"median range {np.median(right.depth[right.depth > 0]):.2f} m")
    assert 0.35 < cover < 0.8 and cover_swapped < 0.5 * cover
    assert 1.0 < float(np.median(right.depth[right.depth > 0])) < 8.0  # a room, at the assumed 0.2 m baseline


def test_completion_on_the_sweepnet_rig_keeps_what_was_measured():
    """On the real fisheye rig the completed map keeps the uncompleted one's range wherever it says "measured"
    (exactly on this grid, coarser than ``plane_snap_min_height``; on finer ones the plane snap may move it within
    its tolerances), fills more of the view, and gives its inferred pixels no more than the capped confidence."""
    from mcpdepth.matching import SGBMMatcher
    from mcpdepth.pipeline import PipelineConfig, predict

    rig, images = _sweep_rig(), _sweep_images("00001")
    plain = predict(rig, images, SGBMMatcher(), PipelineConfig(height=PAIR_HEIGHT // 2, complete=False))
    done = predict(rig, images, SGBMMatcher(), PipelineConfig(height=PAIR_HEIGHT // 2))
    m = done.measured
    print(f"\nSweepNet completed: coverage {(plain.depth > 0).mean():.2f} -> {(done.depth > 0).mean():.2f}, "
          f"measured {m.mean():.2f}")
    assert m.any() and (plain.depth[m] > 0).all()
    config = PipelineConfig()
    snaps = PAIR_HEIGHT // 2 >= config.plane_snap_min_height
    bound = max(config.plane_snap, config.plane_snap_plain) if snaps else 0.0
    assert np.abs(np.log(done.depth[m] / plain.depth[m])).max() <= bound
    assert (done.depth > 0).mean() > (plain.depth > 0).mean()
    inferred = (done.depth > 0) & ~m
    assert inferred.any() and done.confidence[inferred].max() <= PipelineConfig().inferred_confidence
