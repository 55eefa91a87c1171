"""The loaders on Deep360 and 3D60 trees written as the datasets ship (``tests/real_layouts.py``, not the
project's synth writers), values checked against formulas typed from the reference code's conventions, and
``prepare``, ``train`` and ``evaluate`` run end to end on both trees."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from PIL import Image

import real_layouts as RL
from mcpdepth.errors import InputError

R_CYL = None  # cylinder radius of a pair image: H / (2 pi) (conventions.md)


def cylinder_range(d: np.ndarray, baseline: float) -> tuple[np.ndarray, np.ndarray]:
    """Range of the left view from cylindrical disparity (conventions.md): column centre ``j + 0.5`` sits at
    ``W/2 + R tan(phi)``, ``R = H / (2 pi)``; ``rho = R B / d``, ``r = rho / cos(phi)``. Returns (range, phi)."""
    h, w = d.shape
    radius = h / (2 * math.pi)
    phi = np.arctan((np.arange(w) + 0.5 - w / 2) / radius)[None, :].repeat(h, 0)
    with np.errstate(divide="ignore"):
        r = np.where(d > 0, radius * baseline / d / np.cos(phi), 0.0)
    return r, phi


def nearest_cassini_column(phi: np.ndarray, width: int) -> np.ndarray:
    """Our Cassini column of angle ``phi`` (toward the right camera): centre ``j`` at ``-pi/2 + (j + 0.5) pi / W``."""
    return np.clip(np.floor((phi + math.pi / 2) * width / math.pi), 0, width - 1).astype(int)


# ================================================================ Deep360

@pytest.fixture(scope="module")
def deep360(tmp_path_factory):
    return RL.write_deep360_as_shipped(tmp_path_factory.mktemp("Deep360"))


def test_the_fixture_formulas_invert_each_other():
    """MODE's disparity of a range and MCPDepth's disp2depth of that disparity give the range back."""
    r = RL.deep360_range(7, "14")
    d = RL.mode_disparity(r, RL.DEEP360_B["14"])
    assert (d > 0).all()
    np.testing.assert_allclose(RL.mode_depth(d, RL.DEEP360_B["14"]), r, rtol=1e-6)


def test_deep360_frames_are_the_references_sorted_order(deep360):
    """MCPDepth's list_file: rgb sorted, left/right of disparity i = rgb 2i / 2i+1; episodes ep1..ep6."""
    from mcpdepth.datasets.deep360 import scan_frames

    frames = scan_frames(deep360, "training")
    assert [f.name for f in frames] == ["ep1_500frames/training/000000", "ep1_500frames/training/000001",
                                        "ep2_500frames/training/000500"]
    ours = [(f.pairs[c][0], f.pairs[c][1], f.pairs[c][2]) for f in frames for c in RL.DEEP360_PAIR_CODES]
    ref = []
    for ep in ("ep1_500frames", "ep2_500frames"):
        rgb = sorted((deep360 / ep / "training" / "rgb").iterdir())
        disp = sorted((deep360 / ep / "training" / "disp").iterdir())
        ref += [(rgb[2 * i], rgb[2 * i + 1], disp[i]) for i in range(len(disp))]
    assert ours == ref
    assert all(f.depth is not None and f.depth.name == f.name[-6:] + "_depth.npz" for f in frames)


def test_deep360_cassini_disparity_and_its_unknown_values(deep360):
    """Cassini pairs pass the files through; NaN, inf and 0 become 0 (unknown: the reference masks them), and
    MCPDepth's disp2depth of what is kept is the range the files were made from, sky = 1000 m included."""
    from mcpdepth.datasets.deep360 import Deep360Pairs

    ds = Deep360Pairs(deep360, "validation", projection="cassini")
    assert len(ds) == 12
    for s in (ds[0], ds[11]):
        code = s["pair"]
        frame_id = int(s["name"].split("/")[-1][:6])
        for key in ("disp", "disp_cassini"):
            d = s[key].numpy()
            assert np.isfinite(d).all()
            assert d[RL.DISP_NAN] == 0 and d[RL.DISP_INF] == 0 and d[RL.DISP_ZERO] == 0
        d = s["disp"].numpy()
        ok = d > 0
        assert ok.sum() == d.size - 3
        r = RL.mode_depth(d.astype(np.float64), RL.DEEP360_B[code])
        truth = RL.deep360_range(frame_id, code)
        np.testing.assert_allclose(r[ok], truth[ok], rtol=2e-3)  # float32 files; sky rows: d ~ 0.01 px
        assert np.allclose(r[list(RL.SKY_ROWS)], RL.SKY, rtol=2e-3)
        ep = s["name"].split("/")[0]
        img = np.asarray(Image.open(deep360 / ep / "validation" / "rgb" / f"{frame_id:06d}_{code}_rgb1.png"))
        np.testing.assert_array_equal((s["left"].numpy().transpose(1, 2, 0) * 255).round(), img)


@pytest.mark.parametrize("index", [0, 3, 17])  # pairs 12 (B = 1), 23 (B = sqrt 2), ep2's pair 34
def test_deep360_cylindrical_disparity_is_the_range_of_the_nearest_cassini_pixel(deep360, index):
    from mcpdepth.datasets.deep360 import Deep360Pairs

    ds = Deep360Pairs(deep360, "training")
    s = ds[index]
    code, frame_id = s["pair"], int(s["name"].split("/")[-1][:6])
    b = RL.DEEP360_B[code]
    assert math.isclose(float(s["baseline"]), b, rel_tol=1e-6)
    d = s["disp"].numpy().astype(np.float64)
    assert np.isfinite(d).all() and d.shape == (RL.D_H, RL.D_W)
    r, phi = cylinder_range(d, b)
    jc = nearest_cassini_column(phi, RL.D_W)
    truth = RL.deep360_range(frame_id, code)[np.arange(RL.D_H)[:, None], jc]
    bad = np.zeros((RL.D_H, RL.D_W), bool)
    for i, j in (RL.DISP_NAN, RL.DISP_INF, RL.DISP_ZERO):
        bad[i] = jc[i] == j  # cylinder pixels whose nearest Cassini pixel is unknown
    assert bad.any() and (d[bad] == 0).all()
    np.testing.assert_allclose(r[~bad], truth[~bad], rtol=2e-3)


def test_deep360_soiled_images_come_from_rgb_soiled(deep360):
    from mcpdepth.training.config import DataConfig
    from mcpdepth.training.data import make_pair_dataset

    def left(soiled):
        s = make_pair_dataset(DataConfig(kind="deep360", root=str(deep360), projection="cassini", soiled=soiled),
                              "testing")[0]
        return (s["left"].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)

    np.testing.assert_array_equal(left(True), RL.deep360_image(400, "12", 1, soiled=True))
    np.testing.assert_array_equal(left(False), RL.deep360_image(400, "12", 1))


def test_deep360_a_missing_rgb_soiled_folder_is_one_line(deep360, tmp_path):
    from mcpdepth.datasets.deep360 import Deep360Pairs

    root = tmp_path / "d"
    shutil.copytree(deep360 / "ep1_500frames" / "testing", root / "ep1_500frames" / "testing")
    shutil.rmtree(root / "ep1_500frames" / "testing" / "rgb_soiled")
    with pytest.raises(InputError, match="not found") as e:
        Deep360Pairs(root, "testing", soiled=True)
    assert "rgb_soiled" in str(e.value) and "\n" not in str(e.value)


# ================================================================ 3D60

@pytest.fixture(scope="module")
def threed60(tmp_path_factory):
    return RL.write_3d60_as_shipped(tmp_path_factory.mktemp("3D60"))


def mode_3d60_disparity(r: np.ndarray | float, baseline: float, height: int, width: int) -> np.ndarray:
    """MCPDepth's 3D60 ``__depth2disp`` on its Cassini grid (phi_l = pi/2 - (j + 0.5) pi / W, away from R):
    ``W (arcsin((r sin phi + B) / sqrt(r^2 + B^2 - 2 r B cos(phi + pi/2))) - phi) / pi``."""
    phi = RL.mode_phi_l(width)[None, :].repeat(height, 0)
    r = np.broadcast_to(np.asarray(r, np.float64), phi.shape)
    s = (r * np.sin(phi) + baseline) / np.sqrt(r * r + baseline ** 2 - 2 * r * baseline * np.cos(phi + math.pi / 2))
    return width * (np.arcsin(np.clip(s, -1, 1)) - phi) / math.pi


def test_3d60_split_lines_in_the_real_column_order(threed60):
    """Both split forms (VCL3D's .\\ paths, MODE's ./), 9 columns color L R U, depth L R U, normal L R U: each
    view's colour and depth come from its own volume, normals are not read."""
    from mcpdepth.datasets.threed60 import ThreeD60Pairs

    train = ThreeD60Pairs(threed60, "splits/train.txt")
    test = ThreeD60Pairs(threed60, threed60 / "splits" / "test.txt")
    assert [f.name for f in train.frames] == [f"{s}/{f}" for s, f in sorted(RL.FRAMES_3D60["train"])]
    assert [f.name for f in test.frames] == ["Stanford2D3D/area1/0_area_11"] and len(test) == 3
    for frame in train.frames + test.frames:
        subset, frame_id = frame.name.rsplit("/", 1)
        for view in RL.VOLUME:
            folder = threed60 / RL.VOLUME[view] / subset
            assert frame.images[view] == folder / f"{frame_id}_color_0_{RL.TAG[view]}_0.0.png"
            assert frame.ranges[view] == folder / f"{frame_id}_depth_0_{RL.TAG[view]}_0.0.exr"


def test_3d60_the_same_id_in_two_folders_is_two_frames(threed60, tmp_path):
    """Frame names carry their folder: an id that repeats in another area is another frame, and prepare writes
    both (with the id alone as the name, the second would overwrite the first's items)."""
    from mcpdepth.datasets.prepare import prepare_split
    from mcpdepth.datasets.threed60 import ThreeD60Pairs

    root = tmp_path / "3D60"
    shutil.copytree(threed60, root)
    for view in RL.VOLUME:
        shutil.copytree(root / RL.VOLUME[view] / "Stanford2D3D/area1", root / RL.VOLUME[view] / "Stanford2D3D/area2")
    line = (root / "splits" / "test.txt").read_text()
    (root / "splits" / "two.txt").write_text(line + line.replace("area1", "area2"))
    ds = ThreeD60Pairs(root, "splits/two.txt")
    assert [f.name for f in ds.frames] == ["Stanford2D3D/area1/0_area_11", "Stanford2D3D/area2/0_area_11"]
    assert prepare_split("3d60", root, tmp_path / "out", "splits/two.txt", processes=1, progress=False) == (6, 0)
    assert len(list((tmp_path / "out" / "two").glob("*/meta.json"))) == 6


def test_3d60_lr_cassini_disparity_is_the_references_formula(threed60):
    """lr (center -> right, B = 0.26): the center view's range 3 + x is 3 - sin(phi_M) on MODE's Cassini grid;
    the half-float PIZ EXR's invalid cap (inf, NaN, 0, 25 m) is 0 on the columns it covers."""
    from mcpdepth.datasets.threed60 import ThreeD60Pairs

    s = ThreeD60Pairs(threed60, "splits/train.txt", projection="cassini")[0]
    assert s["pair"] == "center-right"
    d = s["disp_cassini"].numpy()
    h, w = d.shape
    phi_m = RL.mode_phi_l(w)
    expected = mode_3d60_disparity(3.0 - np.sin(phi_m)[None, :], 0.26, h, w)
    cap = -np.sin(phi_m) > RL.INVALID_CAP  # ray component toward R = -sin(phi_M)
    inside = -np.sin(phi_m) > RL.INVALID_CAP + 0.04  # clear of the cap's nearest-sampled edge
    outside = -np.sin(phi_m) < RL.INVALID_CAP - 0.04
    assert (d[:, inside] == 0).all() and np.isfinite(d).all()
    np.testing.assert_allclose(d[:, outside], expected[:, outside], rtol=0.02)
    assert np.median(np.abs(d[:, outside] / expected[:, outside] - 1)) < 0.005
    assert cap.any() and outside.sum() > w // 2


@pytest.mark.parametrize("index, baseline", [(1, 0.26), (2, 0.26 * math.sqrt(2))])
def test_3d60_ud_and_ur_disparity_and_the_diagonal_baseline(threed60, index, baseline):
    """ud and ur (the up view, constant range 2.5 m): the reference's formula with B = 0.26 (ud) and
    0.26 sqrt 2 (ur; the reference code's 0.26 there is the spec's noted mistake, and gives other values)."""
    from mcpdepth.datasets.threed60 import ThreeD60Pairs

    s = ThreeD60Pairs(threed60, "splits/test.txt", projection="cassini")[index]
    d = s["disp_cassini"].numpy()
    expected = mode_3d60_disparity(RL.R_UP, baseline, *d.shape)
    np.testing.assert_allclose(d, expected, rtol=2e-3)  # half-float 2.5 is exact
    if index == 2:  # control: the reference code's ur baseline
        assert not np.allclose(d, mode_3d60_disparity(RL.R_UP, 0.26, *d.shape), rtol=0.05)


def test_3d60_lr_cylindrical_disparity_is_the_range(threed60):
    from mcpdepth.datasets.threed60 import ThreeD60Pairs

    s = ThreeD60Pairs(threed60, "splits/train.txt")[3]  # the second frame's lr
    assert s["pair"] == "center-right" and s["name"].startswith("SunCG/00a2a04a")
    d = s["disp"].numpy().astype(np.float64)
    r, phi = cylinder_range(d, 0.26)
    ok = np.sin(phi) < RL.INVALID_CAP - 0.04
    np.testing.assert_allclose(r[ok], 3.0 + np.sin(phi[ok]), rtol=0.02)
    assert (d[np.sin(phi) > RL.INVALID_CAP + 0.04] == 0).all()


def mode_erp_sample(fn, rot_z: float, height: int, width: int) -> np.ndarray:
    """``fn`` sampled where MCPDepth's ``erp2rect_cassini`` looks: Cassini pixel (i, j) at theta = pi - (i + 0.5)
    2 pi / H, phi = pi/2 - (j + 0.5) pi / W, X = (sin phi, cos phi sin theta, cos phi cos theta), camera ray
    R^-1 X with R = Rodrigues((0, 0, rot_z)); its ERP has lon = atan2(x, z) at grid -lon/pi and lat = asin(y)
    at grid -lat/(pi/2), i.e. x to the image's left and y up: ours is (-x, -y, z)."""
    theta = math.pi - (np.arange(height) + 0.5) * 2 * math.pi / height
    phi = RL.mode_phi_l(width)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    x = np.stack([np.sin(ph), np.cos(ph) * np.sin(th), np.cos(ph) * np.cos(th)], -1)
    c, s = math.cos(rot_z), math.sin(rot_z)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    cam = x @ rot  # rows: R^T x = R^-1 x
    return fn(cam * np.array([-1.0, -1.0, 1.0]))


def smooth_colour(rays: np.ndarray) -> np.ndarray:
    x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
    return np.stack([128 + 90 * x, 128 + 90 * y, 128 + 60 * z + 30 * x * y], -1)


def test_3d60_pair_frames_are_mcpdepths_pixel_for_pixel(threed60, tmp_path):
    """The lr, ud and ur pair images are the reference's (Rodrigues about z by 0, -pi/2, -pi/4 in MODE's frame),
    row for row: a smooth colour field in the ERP views comes out where the reference's sampling puts it, and
    rolling the rows by a quarter turn (another roll of the pair frame) is far off (the control)."""
    from mcpdepth.datasets.threed60 import ThreeD60Pairs

    root = tmp_path / "3D60"
    shutil.copytree(threed60, root)
    for view in RL.VOLUME:  # smooth colours in the test frame's three views
        p = root / RL.VOLUME[view] / "Stanford2D3D/area1" / f"0_area_11_color_0_{RL.TAG[view]}_0.0.png"
        Image.fromarray(np.clip(smooth_colour(RL.erp_rays()), 0, 255).round().astype(np.uint8)).save(p)
    ds = ThreeD60Pairs(root, "splits/test.txt", projection="cassini")
    for index, rot_z in ((0, 0.0), (1, -math.pi / 2), (2, -math.pi / 4)):
        s = ds[index]
        ours = s["left"].numpy().transpose(1, 2, 0) * 255
        h, w = ours.shape[:2]
        ref = mode_erp_sample(smooth_colour, rot_z, h, w)
        err = np.abs(ours - ref)
        assert np.median(err) < 1 and np.percentile(err, 95) < 3, (s["pair"], np.median(err))
        rolled = np.abs(np.roll(ours, h // 4, axis=0) - ref)
        assert np.median(rolled) > 10 and np.median(rolled) > 5 * np.median(err)


def test_3d60_both_directions_are_the_references_mirrored_items(threed60):
    """data.both_directions: after each pair, the reference's flipped item: left = mirror(right image), right =
    mirror(left image), disparity = depth2disp(mirror(right view's depth)). lr: the right view's range 2 + 0.5 x
    is 2 - 0.5 sin(phi_M) on lr's grid, so 2 + 0.5 sin(phi_M) mirrored (unmirrored it would be the other sign)."""
    from mcpdepth.datasets.threed60 import ThreeD60Pairs

    one = ThreeD60Pairs(threed60, "splits/test.txt", projection="cassini")
    both = ThreeD60Pairs(threed60, "splits/test.txt", projection="cassini", both_directions=True)
    assert len(both) == 2 * len(one) == 6
    assert [both[i]["pair"] for i in range(6)] == ["center-right", "center-right-mirrored", "up-center",
                                                   "up-center-mirrored", "up-right", "up-right-mirrored"]
    fwd, mir = both[0], both[1]
    np.testing.assert_array_equal(mir["left"].numpy(), fwd["right"].numpy()[:, :, ::-1])
    np.testing.assert_array_equal(mir["right"].numpy(), fwd["left"].numpy()[:, :, ::-1])
    d = mir["disp_cassini"].numpy()
    phi_m = RL.mode_phi_l(d.shape[1])[None, :]
    np.testing.assert_allclose(d, mode_3d60_disparity(RL.R_RIGHT + 0.5 * np.sin(phi_m), 0.26, *d.shape), rtol=0.02)
    assert not np.allclose(d, mode_3d60_disparity(RL.R_RIGHT - 0.5 * np.sin(phi_m), 0.26, *d.shape), rtol=0.05)
    cyl = ThreeD60Pairs(threed60, "splits/test.txt", both_directions=True)[1]  # cylindrical: phi' toward the center
    r, phi = cylinder_range(cyl["disp"].numpy().astype(np.float64), 0.26)
    np.testing.assert_allclose(r, RL.R_RIGHT - 0.5 * np.sin(phi), rtol=0.02)
    for k in (3, 5):  # ud, ur mirrored: the center's and the right view's ranges
        dk = both[k]["disp_cassini"].numpy()
        assert (dk >= 0).all() and np.isfinite(dk).all() and (dk > 0).mean() > 0.9


def test_both_directions_needs_a_right_view_range(deep360):
    from mcpdepth.training.config import DataConfig
    from mcpdepth.training.data import make_pair_dataset

    with pytest.raises(InputError, match="both_directions"):
        make_pair_dataset(DataConfig(kind="deep360", root=str(deep360), both_directions=True), "training")


# ================================================================ prepare, train, evaluate end to end

MICRO = ('model.options={"stem_channels": 8, "layer_channels": [8, 8, 16, 16], "layer_blocks": [1, 1, 1, 1], '
         '"spp_channels": 4, "feature_channels": 16, "volume_channels": 4, "attention_heads": 2}')
TRAIN = ["data.workers=0", "model.name=mcp-lite", "model.max_disp=16", "optim.epochs=1", "optim.batch_size=2",
         "data.limit=2", "run.progress=false", "run.log_every=1", "run.device=cpu", MICRO]


def run_cli(args, capsys):
    from mcpdepth.cli import main

    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return out.out


def test_deep360_prepare_train_evaluate(deep360, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    prepared = tmp_path / "prepared"
    out = run_cli(["prepare", "deep360", deep360, prepared, "--split", "testing", "-j", "1", "--no-progress"], capsys)
    assert "testing: converted 12" in out  # two episodes' testing frames, 6 pairs each
    item = prepared / "testing" / "ep2_500frames_testing_000900_34"
    assert np.isfinite(np.load(item / "disp.npy")).all() and np.isfinite(np.load(item / "disp_cassini.npy")).all()

    run_cli(["train", "stereo", f"data.root={deep360}", "data.val_split=", f"run.out={tmp_path / 'stereo'}", *TRAIN],
            capsys)
    weights = tmp_path / "stereo" / "stereo.safetensors"
    assert weights.is_file()
    run_cli(["train", "stereo", "data.kind=prepared", f"data.root={prepared}", "data.train_split=testing",
             "data.val_split=", f"run.out={tmp_path / 'prep'}", *TRAIN], capsys)
    assert (tmp_path / "prep" / "stereo.safetensors").is_file()

    res = json.loads(run_cli(["evaluate", "--data", "deep360", "--root", deep360, "--weights", weights,
                              "--limit", "2", "--json", "--device", "cpu"], capsys).strip().splitlines()[-1])
    assert all(math.isfinite(v) for v in res["disparity"].values()) and res["disparity"]["mae"] > 0


def tiny_stereo_weights(path):
    from mcpdepth.stereo import create_model, save_model

    opts = json.loads(MICRO.split("=", 1)[1])
    weights, _ = save_model(create_model("mcp-lite", max_disparity=16, **opts), path)
    return weights


FUSION = ["data.workers=0", "model.matcher=net", "model.max_disp=16", "optim.epochs=1", "optim.batch_size=1",
          "data.limit=1", "data.val_split=", "model.fusion_channels=[4,4,8,8]", "run.progress=false",
          "run.device=cpu"]


def test_deep360_fusion_takes_34s_images_and_the_depth_as_shipped(deep360, tmp_path, capsys, monkeypatch):
    """The fusion cache of a real-layout frame: cameras 3 and 4's colours are 34_rgb1 and 34_rgb2 as they are
    (MCPDepth's rgb3 / rgb4: sorted rgb 12f+10, 12f+11); the ground truth is the depth file's, sky = 1000 kept,
    NaN, inf and 0 unknown (0). Then evaluate scores depth with the trained fusion weights."""
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    out, stereo = tmp_path / "fusion", tiny_stereo_weights(tmp_path / "stereo.safetensors")
    run_cli(["train", "fusion", f"data.root={deep360}", f"run.out={out}", f"model.stereo_weights={stereo}",
             *FUSION], capsys)
    cache = np.load(out / "cache" / "training" / "ep1_500frames_training_000000.npz")
    pano = cache["panoramas"]
    assert pano.shape == (4, 3, RL.D_H, RL.D_W) and cache["range"].shape == (6, RL.D_H, RL.D_W)
    rgb = sorted((deep360 / "ep1_500frames" / "training" / "rgb").iterdir())
    for cam, k in ((0, 0), (1, 1), (2, 10), (3, 11)):
        np.testing.assert_array_equal(pano[cam].transpose(1, 2, 0), np.asarray(Image.open(rgb[k])), err_msg=rgb[k].name)
    gt = cache["gt"]
    assert gt[RL.DISP_NAN] == 0 and gt[RL.DISP_INF] == 0 and gt[RL.DISP_ZERO] == 0
    assert (gt[list(RL.SKY_ROWS)] == RL.SKY).all()
    np.testing.assert_allclose(gt[5:15], RL.deep360_range(0, "12")[5:15], rtol=1e-6)
    fusion = out / "fusion.safetensors"
    res = json.loads(run_cli(["evaluate", "--data", "deep360", "--root", deep360, "--weights", stereo,
                              "--fusion-weights", fusion, "--limit", "1", "--json", "--device", "cpu"],
                             capsys).strip().splitlines()[-1])
    assert {"mae", "rmse", "absrel"} <= set(res["depth"]) and math.isfinite(res["depth"]["mae"])


def test_3d60_fusion_takes_each_pair_one_way(threed60, tmp_path, capsys, monkeypatch):
    """With data.both_directions on, the 3D60 fusion still fuses the three pairs' left views (3 candidates), in the
    center ERP, with the center depth (inf, NaN, 0, 25 m unknown) as ground truth."""
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    out, stereo = tmp_path / "fusion", tiny_stereo_weights(tmp_path / "stereo.safetensors")
    run_cli(["train", "fusion", "data.kind=3d60", f"data.root={threed60}", "data.train_split=splits/test.txt",
             "data.both_directions=true", "model.max_depth=20", f"run.out={out}", f"model.stereo_weights={stereo}",
             *FUSION], capsys)
    cache = np.load(next((out / "cache").glob("*/Stanford2D3D_area1_0_area_11.npz")))
    assert cache["range"].shape == (3, RL.T_H, RL.T_W) and cache["panoramas"].shape == (3, 3, RL.T_H, RL.T_W)
    truth = RL.center_range()
    ok = np.isfinite(truth) & (truth > 0) & (truth <= 20)
    assert (cache["gt"][~ok] == 0).all()
    np.testing.assert_allclose(cache["gt"][ok], truth[ok], rtol=2 ** -10)  # half float


def test_3d60_prepare_train_evaluate(threed60, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    prepared = tmp_path / "prepared"
    split = threed60 / "splits" / "test.txt"  # an absolute split path: the items still land under OUT
    out = run_cli(["prepare", "3d60", threed60, prepared, "--split", split, "--split", "splits/train.txt",
                   "-j", "1", "--no-progress", "--both-directions"], capsys)
    assert f"-> {prepared / 'test'}: converted 6" in out and f"-> {prepared / 'train'}: converted 12" in out
    assert sorted(p.name for p in prepared.iterdir()) == ["test", "train"]
    assert len(list((prepared / "test").glob("*-mirrored/meta.json"))) == 3

    run_cli(["train", "stereo", "data.kind=3d60", f"data.root={threed60}", "data.train_split=splits/train.txt",
             "data.val_split=splits/test.txt", "data.both_directions=true", f"run.out={tmp_path / 'stereo'}",
             *TRAIN], capsys)
    weights = tmp_path / "stereo" / "stereo.safetensors"
    assert weights.is_file()
    res = json.loads(run_cli(["evaluate", "--data", "3d60", "--root", threed60, "--split", "splits/test.txt",
                              "--weights", weights, "--json", "--device", "cpu"], capsys).strip().splitlines()[-1])
    assert all(math.isfinite(v) for v in res["disparity"].values())


def test_3d60_evaluate_with_a_split_line_naming_a_missing_file_is_one_line(threed60, tmp_path, capsys):
    from mcpdepth.cli import main

    root = tmp_path / "3D60"
    shutil.copytree(threed60, root)
    (root / "Right" / "Stanford2D3D" / "area1" / "0_area_11_depth_0_Right_0.0.exr").write_bytes(b"junk")
    from mcpdepth.datasets.threed60 import ThreeD60Pairs

    with pytest.raises(InputError, match="OpenEXR") as e:
        ThreeD60Pairs(root, "splits/test.txt", both_directions=True)[1]
    assert "0_area_11_depth_0_Right" in str(e.value) and "\n" not in str(e.value)
    rc = main(["prepare", "3d60", str(root), str(tmp_path / "out"), "--split", "splits/nope.txt", "-j", "1",
               "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "split file not found" in err and len(err.splitlines()) == 1


def test_both_directions_trains_both_ways_and_validates_one_way(threed60):
    """The 3D60 stereo config trains as the reference does (both directions); validation, like evaluate, scores
    each pair one way."""
    from pathlib import Path

    from mcpdepth.training.config import load_config
    from mcpdepth.training.stereo import StereoTask

    config = Path(__file__).resolve().parents[1] / "configs" / "3d60_stereo.json"
    cfg = load_config("stereo", config, [f"data.root={threed60}", "data.train_split=splits/test.txt",
                                         "data.val_split=splits/test.txt"])
    assert cfg.data.both_directions
    task = StereoTask(cfg)
    assert len(task.train_dataset()) == 6 and len(task.val_dataset()) == 3


def test_deep360_the_papers_fusion_network_trains_and_a_reference_checkpoint_evaluates(deep360, tmp_path, capsys,
                                                                                        monkeypatch):
    """model.fusion_arch=mode trains MODE's ModeFusion in pair 12's Cassini grid; a reference-layout .tar,
    imported with ``mcpdepth weights import``, scores the same frame through ``evaluate --fusion-weights``."""
    import torch

    from mcpdepth.fusion import load_fusion_net

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    out, stereo = tmp_path / "fusion", tiny_stereo_weights(tmp_path / "stereo.safetensors")
    run_cli(["train", "fusion", f"data.root={deep360}", f"run.out={out}", f"model.stereo_weights={stereo}",
             *[a for a in FUSION if not a.startswith("model.fusion_channels")], "model.fusion_arch=mode",
             "model.fusion_channels=[4,8,16,32]"], capsys)
    trained = load_fusion_net(out / "fusion.safetensors")
    assert (trained.config.arch, trained.config.grid, trained.config.periodic_axis) == ("mode", "cassini", "v")
    state = {f"module.feature_extraction.{k}": v for k, v in trained.state_dict().items()}
    torch.save({"state_dict": state, "epoch": 1}, tmp_path / "MCPDepth_fusion_Deep360.tar")
    run_cli(["weights", "import", tmp_path / "MCPDepth_fusion_Deep360.tar", "--out", tmp_path / "ref.safetensors"],
            capsys)
    scores = {}
    for name, weights in (("trained", out / "fusion.safetensors"), ("imported", tmp_path / "ref.safetensors")):
        res = json.loads(run_cli(["evaluate", "--data", "deep360", "--root", deep360, "--weights", stereo,
                                  "--fusion-weights", weights, "--limit", "1", "--json", "--device", "cpu"],
                                 capsys).strip().splitlines()[-1])
        scores[name] = res["depth"]
        assert math.isfinite(res["depth"]["mae"])
    # the same weights, but the import is the reference's: zero padding and the 3-column RGB shift
    assert scores["trained"] != scores["imported"]
