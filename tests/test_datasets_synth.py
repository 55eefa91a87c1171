"""The loaders on trees written by mcpdepth.synth's writers (the real layouts, tiny renders)."""

import numpy as np
import pytest

from mcpdepth.datasets.deep360 import Deep360Pairs
from mcpdepth.datasets.native import NativePairs
from mcpdepth.datasets.threed60 import ThreeD60Pairs, read_depth
from mcpdepth.geometry import Cassini, Cylindrical
from mcpdepth.geometry.stereo import cassini_disparity_to_range, cylindrical_disparity_to_range
from mcpdepth.io.images import read_npy
from mcpdepth.synth.rigs import builtin_rig
from mcpdepth.synth.scene import make_scene
from mcpdepth.synth.writers import write_3d60, write_deep360, write_native, write_split


def median_rel(a, b, ok):
    return float(np.median(np.abs(a[ok] / b[ok] - 1)))


def test_deep360_from_writer(tmp_path):
    rig = builtin_rig("deep360")
    write_deep360(tmp_path, 0, make_scene(1, "outdoor", rig), rig, height=32)
    ds = Deep360Pairs(tmp_path, "training")
    assert len(ds) == 6
    s = ds[3]  # pair 23, baseline √2
    frame, code = ds.items[3]
    np.testing.assert_array_equal(s["disp_cassini"].numpy(), read_npy(frame.pairs[code][2]))
    # the cylindrical disparity is the range of the Cassini ground truth, re-expressed
    b = float(s["baseline"])
    r_cyl = cylindrical_disparity_to_range(s["disp"].numpy().astype(np.float64), Cylindrical.for_pair(64, 32), b)
    r_cas = cassini_disparity_to_range(s["disp_cassini"].numpy().astype(np.float64), Cassini(64, 32), b)
    # the middle column looks along phi = 0 in both images
    ok = (r_cyl[:, 16] > 0) & (r_cas[:, 16] > 0)
    assert ok.mean() > 0.9 and median_rel(r_cyl[:, 16], r_cas[:, 16], ok) < 1e-3


def test_threed60_from_writer_reads_exr(tmp_path):
    rig = builtin_rig("3d60")
    line = write_3d60(tmp_path, 0, "scene", make_scene(2, "indoor", rig), rig, height=16)
    write_split(tmp_path, "train", [line])
    depth = read_depth(tmp_path / line.split()[3])
    assert depth.shape == (16, 32) and (depth > 0).mean() > 0.9 and depth.max() <= 20
    ds = ThreeD60Pairs(tmp_path, "train.txt")
    assert len(ds) == 3 and ds[2]["disp"].shape == (32, 16) and (ds[2]["disp"] > 0).float().mean() > 0.5


def test_native_from_writer(tmp_path):
    rig = builtin_rig("deep360")
    scene = make_scene(3, "indoor", rig)
    write_split(tmp_path, "train", [write_native(tmp_path, "s0", scene, rig, height=16)])
    ds = NativePairs(tmp_path, "train")
    assert len(ds) == 6 and [p.name for p in ds.pairs][0] == f"{rig.cameras[0].name}-{rig.cameras[1].name}"
    s = ds[0]
    pair = ds.pairs[0]
    rng = cylindrical_disparity_to_range(s["disp"].numpy().astype(np.float64), Cylindrical.for_pair(32, 16),
                                         pair.baseline)
    assert (rng > 0).mean() > 0.9 and float(rng.max()) <= scene.max_range * 1.01


def _warp_error(left, right, disp):
    """Median |left(u) - right(u - d)| (gray, 0..1) over textured pixels with a disparity whose match lies in
    the right image: small when the loader gives the images in the disparity's order and alignment."""
    import cv2

    gl, gr = (np.asarray(x, np.float32).mean(0) for x in (left, right))
    h, w = gl.shape
    u = np.arange(w, dtype=np.float32)[None].repeat(h, 0) - disp
    v = np.arange(h, dtype=np.float32)[:, None].repeat(w, 1)
    warped = cv2.remap(gr, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    grad = np.hypot(*np.gradient(gl))
    ok = (disp > 0) & np.isfinite(warped) & (u >= 1) & (u <= w - 2) & (grad > np.percentile(grad, 50))
    assert ok.sum() > 100
    return float(np.median(np.abs(gl[ok] - warped[ok])))


def _check_images_match_disparity(sample):
    left, right, disp = sample["left"].numpy(), sample["right"].numpy(), sample["disp"].numpy()
    right_ok = _warp_error(left, right, disp)
    swapped = _warp_error(right, left, disp)  # a loader that swaps left and right
    rolled = _warp_error(left, np.roll(right, right.shape[1] // 8, axis=1), disp)  # or rolls one along the ring
    assert right_ok < 0.5 * swapped and right_ok < 0.5 * rolled, (right_ok, swapped, rolled)
    return right_ok, swapped, rolled


@pytest.mark.parametrize("kind", ["deep360", "3d60", "native"])
def test_loaded_images_match_their_disparity(tmp_path, kind):
    """left(u) = right(u - d) on the pixels with texture, for every loader, and not with the images swapped or
    one of them rolled along the 360° axis (issue 23 item 1: before this, swapping the images in
    datasets/base.py left the suite green)."""
    if kind == "deep360":
        rig = builtin_rig("deep360")
        write_deep360(tmp_path, 0, make_scene(1, "indoor", rig), rig, height=64)
        ds = Deep360Pairs(tmp_path, "training")
    elif kind == "3d60":
        rig = builtin_rig("3d60")
        write_split(tmp_path, "train", [write_3d60(tmp_path, 0, "scene", make_scene(2, "indoor", rig), rig, height=64)])
        ds = ThreeD60Pairs(tmp_path, "train.txt")
    else:
        rig = builtin_rig("deep360")
        write_split(tmp_path, "train", [write_native(tmp_path, "s0", make_scene(3, "indoor", rig), rig, height=64)])
        ds = NativePairs(tmp_path, "train")
    for i in (0, len(ds) - 1):
        _check_images_match_disparity(ds[i])
