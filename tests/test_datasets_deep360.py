"""Deep360 loader: a tiny tree in the dataset's layout; Cassini -> cylindrical conversion checked analytically."""

import math

import numpy as np
import pytest
import torch

from mcpdepth.datasets.deep360 import Deep360Pairs, scan_frames
from mcpdepth.datasets.frames import DEEP360_BASELINES, DEEP360_PAIRS
from mcpdepth.errors import InputError
from mcpdepth.geometry import Cassini, Cylindrical
from mcpdepth.geometry.stereo import cylindrical_disparity_to_range, range_to_cassini_disparity
from mcpdepth.io.images import write_image, write_npz

H, W = 64, 32


def cassini_range(frame: int) -> np.ndarray:
    """A smooth range field (m) on the Cassini grid: varies along rows and columns."""
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    return 4.0 + frame + np.sin(2 * np.pi * v / H) + 0.5 * np.cos(np.pi * u / W)


def write_deep360(root, splits=(("training", 2), ("validation", 1))):
    rng = np.random.default_rng(0)
    cas = Cassini(H, W)
    for split, n in splits:
        d = root / "ep1_500frames" / split
        for f in range(n):
            r = cassini_range(f)
            for code, b in DEEP360_BASELINES.items():
                for side in (1, 2):
                    write_image(d / "rgb" / f"{f:06d}_{code}_rgb{side}.png",
                                (rng.random((H, W, 3)) * 255).astype(np.uint8))
                write_npz(d / "disp" / f"{f:06d}_{code}_disp.npz",
                          arr_0=range_to_cassini_disparity(r, cas, b).astype(np.float32))
            write_npz(d / "depth" / f"{f:06d}_depth.npz", arr_0=r.astype(np.float32))
    return root


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return write_deep360(tmp_path_factory.mktemp("deep360"))


def test_scan_finds_frames_and_pairs(tree):
    frames = scan_frames(tree, "training")
    assert [f.name.split("/")[-1] for f in frames] == ["000000", "000001"]
    assert list(frames[0].pairs) == list(DEEP360_PAIRS) and frames[0].depth is not None
    ds = Deep360Pairs(tree, "training")
    assert len(ds) == 12 and [ds.items[i][1] for i in range(6)] == list(DEEP360_PAIRS)
    assert len(Deep360Pairs(tree, "training", limit=5)) == 5


@pytest.mark.parametrize("index", [0, 2, 9])  # pairs 12 (B=1), 14 (B=√2), frame 1 pair 24
def test_cylindrical_disparity_is_the_range_of_the_nearest_cassini_pixel(tree, index):
    ds = Deep360Pairs(tree, "training")
    s = ds[index]
    frame, code = ds.items[index]
    b = DEEP360_BASELINES[code]
    assert s["left"].shape == (3, H, W) and s["disp"].shape == (H, W) and math.isclose(float(s["baseline"]), b, rel_tol=1e-6)
    cyl = Cylindrical.for_pair(H, W)
    rng = cylindrical_disparity_to_range(s["disp"].numpy().astype(np.float64), cyl, b)
    # where the cylinder pixel looks: same row (same theta), Cassini column of phi = atan(tan phi)
    tan_phi = cyl.column_to_tan_phi(np.arange(W))
    u_cas = np.floor(Cassini(H, W).phi_to_column(np.arange(W) * 0 + np.arctan(tan_phi)) + 0.5).astype(int)
    expected = cassini_range(int(frame.name[-1]))[:, u_cas]
    np.testing.assert_allclose(rng, expected, rtol=1e-4)
    # the Cassini ground truth travels unchanged
    np.testing.assert_allclose(s["disp_cassini"].numpy(),
                               range_to_cassini_disparity(cassini_range(int(frame.name[-1])), Cassini(H, W), b), rtol=1e-5)


def test_cassini_projection_passes_files_through(tree):
    s = Deep360Pairs(tree, "training", projection="cassini")[0]
    assert torch.equal(s["disp"], s["disp_cassini"])


def test_bad_trees_raise_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        Deep360Pairs(tmp_path / "missing")
    (tmp_path / "ep1_500frames" / "training" / "rgb").mkdir(parents=True)
    with pytest.raises(InputError):
        Deep360Pairs(tmp_path, "training")
    with pytest.raises(InputError, match="unknown Deep360 split"):
        Deep360Pairs(tmp_path, "train")


def test_the_reference_cylindrical_tree_is_refused_not_converted_twice(tmp_path):
    """MCPDepth's Deep360_Cy has Deep360's file names with npz key 'data': one line, naming the file. The
    original tree (key arr_0) is read as before (the control)."""
    import shutil

    root = write_deep360(tmp_path / "orig", splits=(("training", 1),))
    assert len(Deep360Pairs(root, "training")) == 6
    cy = tmp_path / "cy"
    shutil.copytree(root, cy)
    for p in (cy / "ep1_500frames" / "training" / "disp").glob("*.npz"):
        write_npz(p, data=np.load(p)["arr_0"])
    with pytest.raises(InputError, match="Deep360_Cy") as e:
        Deep360Pairs(cy, "training")
    assert "_disp.npz" in str(e.value) and "\n" not in str(e.value)


def test_the_soiled_variant_is_chosen_by_the_data_config(tmp_path):
    from mcpdepth.training.config import DataConfig
    from mcpdepth.training.data import make_pair_dataset

    root = write_deep360(tmp_path / "d", splits=(("training", 1),))
    split = root / "ep1_500frames" / "training"
    (split / "rgb_soiled").mkdir()
    for p in (split / "rgb").glob("*.png"):
        write_image(split / "rgb_soiled" / p.name, np.zeros((H, W, 3), np.uint8))  # soiled: all black here
    clean = make_pair_dataset(DataConfig(kind="deep360", root=str(root)), "training")[0]
    soiled = make_pair_dataset(DataConfig(kind="deep360", root=str(root), soiled=True), "training")[0]
    assert float(clean["left"].abs().sum()) > 0 and float(soiled["left"].abs().sum()) == 0
