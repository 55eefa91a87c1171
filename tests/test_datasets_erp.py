"""ERP-view loaders (3D60, 360SD-Net, native) and `prepare`, on tiny trees of an analytic scene.

The scene is a sphere of radius RS around the origin: the range from a camera at c along a unit ray d is
``-c·d + sqrt((c·d)² - |c|² + RS²)``, so every loader's disparity can be checked against the truth.
"""

import json
import math

import numpy as np
import pytest

from mcpdepth.datasets.frames import THREED60_BASELINES, THREED60_FILE_TAGS, THREED60_POSITIONS
from mcpdepth.datasets.prepare import PreparedPairs, prepare_split
from mcpdepth.datasets.sd360 import BASELINE_M, SD360Pairs, degrees_disparity_to_range
from mcpdepth.datasets.threed60 import ThreeD60Pairs
from mcpdepth.errors import InputError
from mcpdepth.geometry import ERP, Cylindrical
from mcpdepth.geometry.stereo import cylindrical_disparity_to_range
from mcpdepth.io.images import write_image, write_npy

RS = 3.0
EH, EW = 32, 64  # ERP; pair images are 64 x 32


def sphere_range(center, rays):
    c = np.asarray(center, float)
    cd = rays @ c
    return -cd + np.sqrt(cd * cd - c @ c + RS * RS)


def erp_range(center):
    rays, _ = ERP(EH, EW).rays()
    return sphere_range(center, rays)


def noise_image(seed):
    return (np.random.default_rng(seed).random((EH, EW, 3)) * 255).astype(np.uint8)


def check_pair_sample(s, pair_left_center, pair_rotation_to_camera, baseline):
    """The sample's cylindrical disparity -> range equals the sphere's range along each pixel's ray."""
    cyl = Cylindrical.for_pair(*s["disp"].shape)
    rng = cylindrical_disparity_to_range(s["disp"].numpy().astype(np.float64), cyl, baseline)
    rays, _ = cyl.rays()
    truth = sphere_range(pair_left_center, rays @ pair_rotation_to_camera.T)
    ok = rng > 0
    assert ok.mean() > 0.99
    # nearest resampling from a 32-row ERP: the range is that of a ray within half an ERP pixel
    np.testing.assert_allclose(rng[ok], truth[ok], rtol=0.03)
    assert np.median(np.abs(rng[ok] / truth[ok] - 1)) < 0.01


# ---------------------------------------------------------------- 3D60

@pytest.fixture(scope="module")
def tree3d60(tmp_path_factory):
    root = tmp_path_factory.mktemp("3d60")
    lines = []
    for k in range(2):
        row = []
        for view, tag in THREED60_FILE_TAGS.items():
            color = root / "Matterport3D" / f"{k}_scene_color_0_{tag}_0.0.png"
            depth = root / "Matterport3D" / f"{k}_scene_depth_0_{tag}_0.0.npy"  # this OpenCV build has no EXR
            write_image(color, noise_image(k))
            d = erp_range(THREED60_POSITIONS[view]).astype(np.float32)
            d[0, 0] = np.inf  # invalid, as in 3D60
            write_npy(depth, d)
            row += [f"./Matterport3D/{color.name}", f"./Matterport3D/{depth.name}", "./Matterport3D/none.png"]
        lines.append(" ".join(row))
    (root / "train.txt").write_text("\n".join(lines) + "\n")
    return root


def test_threed60_pairs_and_baselines(tree3d60):
    from mcpdepth.datasets.frames import threed60_pairs

    ds = ThreeD60Pairs(tree3d60, "train.txt")
    assert len(ds) == 6 and len(ThreeD60Pairs(tree3d60)) == 6
    assert [p.name for _, p in ds.items[:3]] == ["center-right", "up-center", "up-right"]
    pairs = threed60_pairs()
    for i, pair in enumerate(pairs):
        s = ds[i]
        assert math.isclose(float(s["baseline"]), list(THREED60_BASELINES.values())[i], rel_tol=1e-6)
        assert s["left"].shape == (3, 2 * EH, EH) and s["disp_cassini"].shape == (2 * EH, EH)
        check_pair_sample(s, pair.left.position, pair.left_to_pair.T, pair.baseline)
    assert math.isclose(float(ds[2]["baseline"]), 0.26 * math.sqrt(2), rel_tol=1e-6)


def test_threed60_missing_split_file(tree3d60):
    with pytest.raises(InputError, match="split file not found"):
        ThreeD60Pairs(tree3d60, "nope.txt")


@pytest.fixture(scope="module")
def volumes3d60(tmp_path_factory):
    """3D60 as it ships: one volume per view (Center_Left_Down/, Right/, Up/), each with Matterport3D/; the
    split files as VCL3D writes them (``.\\Matterport3D\\...``) and as MODE does (``./Matterport3D/...``)."""
    from mcpdepth.datasets.threed60 import VOLUMES

    root = tmp_path_factory.mktemp("3d60-volumes")
    vcl, mode = [], []
    for k in range(2):
        row = []
        for view, tag in THREED60_FILE_TAGS.items():
            folder = root / VOLUMES[view] / "Matterport3D"
            color, depth = (folder / f"{k}_scene_color_0_{tag}_0.0.png", folder / f"{k}_scene_depth_0_{tag}_0.0.npy")
            write_image(color, noise_image(10 * k + len(row)))  # each view its own image
            d = erp_range(THREED60_POSITIONS[view]).astype(np.float32)
            d[0, 0] = np.inf
            write_npy(depth, d)
            row += [f"Matterport3D/{color.name}", f"Matterport3D/{depth.name}", f"Matterport3D/{k}_normal.exr"]
        vcl.append(" ".join(".\\" + t.replace("/", "\\") for t in row))
        mode.append(" ".join("./" + t for t in row))
    (root / "test_vcl3d.txt").write_text("\n".join(vcl) + "\n")
    (root / "test_mode.txt").write_text("\n".join(mode) + "\n")
    return root


@pytest.mark.parametrize("split", [None, "test_vcl3d.txt", "test_mode.txt"])
def test_threed60_as_it_ships_in_per_view_volumes(volumes3d60, split):
    from mcpdepth.datasets.frames import threed60_pairs
    from mcpdepth.datasets.threed60 import VOLUMES

    ds = ThreeD60Pairs(volumes3d60, split)
    assert len(ds) == 6  # 2 frames x 3 pairs: the three volumes' files joined into frames
    frame, pair = ds.items[0]
    for view, path in frame.images.items():
        assert path.parent.parent.name == VOLUMES[view]  # each view read from its own volume
    for i, pair in enumerate(threed60_pairs()):
        check_pair_sample(ds[i], pair.left.position, pair.left_to_pair.T, pair.baseline)


def test_threed60_evaluation_needs_a_split(volumes3d60, tmp_path):
    from mcpdepth.training.evaluate_dataset import evaluate_dataset

    with pytest.raises(InputError, match="no default test split"):
        evaluate_dataset("3d60", volumes3d60, tmp_path / "weights.safetensors")


# ---------------------------------------------------------------- 360SD-Net

def sd360_degrees(h=EH, w=EW):
    """Angular disparity (degrees) of the sphere on the up image, from the geometry (not the loader's formula)."""
    rays, _ = ERP(h, w).rays()
    t = sphere_range((0, 0, 0), rays)
    p = rays * t[..., None]
    down = np.array([0.0, BASELINE_M, 0.0])
    q = p - down
    theta = np.arccos(np.clip(rays[..., 1], -1, 1))  # angle from the downward baseline
    beta = np.arccos(np.clip(q[..., 1] / np.linalg.norm(q, axis=-1), -1, 1))
    return np.degrees(beta - theta), t


def test_sd360_degrees_formula_matches_geometry():
    deg, t = sd360_degrees()
    np.testing.assert_allclose(degrees_disparity_to_range(deg), t, rtol=1e-4)
    assert (degrees_disparity_to_range(np.zeros((4, 8))) == 0).all()


def test_sd360_loader(tmp_path):
    deg, _ = sd360_degrees()
    for name in ("0001", "0002"):
        write_image(tmp_path / "train" / "image_up" / f"{name}.png", noise_image(1))
        write_image(tmp_path / "train" / "image_down" / f"{name}.png", noise_image(2))
        write_npy(tmp_path / "train" / "disp_up" / f"{name}.npy", deg.astype(np.float32))
    ds = SD360Pairs(tmp_path, "train")
    assert len(ds) == 2
    from mcpdepth.datasets.sd360 import sd360_pair

    pair = sd360_pair()
    check_pair_sample(ds[1], (0, 0, 0), pair.left_to_pair.T, BASELINE_M)
    with pytest.raises(InputError):
        SD360Pairs(tmp_path, "val")


# ---------------------------------------------------------------- native + prepare

def write_native(root, n=2):
    positions = {"a": (0.0, 0.0, 0.0), "b": (0.4, 0.0, 0.0), "c": (0.0, 0.0, 0.4)}
    for k in range(n):
        d = root / "train" / f"frame{k}"
        cams = []
        for i, (name, pos) in enumerate(positions.items()):
            write_image(d / f"{name}.png", noise_image(i))
            write_npy(d / f"{name}_range.npy", erp_range(pos).astype(np.float32))
            cams.append({"name": name, "model": "erp", "image": f"{name}.png", "position": list(pos),
                         "rotation": np.eye(3).tolist()})
        (d / "rig.json").write_text(json.dumps({"reference": "a", "cameras": cams}))
    return root


def test_native_loader(tmp_path):
    from mcpdepth.datasets.native import NativePairs

    ds = NativePairs(write_native(tmp_path), "train")
    assert len(ds) == 6 and [p.name for p in ds.pairs] == ["a-b", "a-c", "b-c"]
    for i, pair in enumerate(ds.pairs):
        check_pair_sample(ds[i], pair.left.position, pair.left_to_pair.T, pair.baseline)


def test_prepare_matches_on_the_fly_and_resumes(tmp_path):
    from mcpdepth.datasets.native import NativePairs

    root = write_native(tmp_path / "src", n=1)
    out = tmp_path / "out"
    assert prepare_split("native", root, out, "train", processes=1, progress=False) == (3, 0)
    # a killed run leaves items without meta.json: they are redone, finished ones skipped
    (out / "train" / "frame0_b-c" / "meta.json").unlink()
    assert prepare_split("native", root, out, "train", processes=1, progress=False) == (1, 2)
    prepared, live = PreparedPairs(out, "train"), NativePairs(root, "train")
    assert len(prepared) == 3
    for i in range(3):
        a, b = prepared[i], live[i]
        assert a["name"] == b["name"]
        for key in ("left", "right", "disp", "disp_cassini"):
            np.testing.assert_array_equal(a[key].numpy(), b[key].numpy())
