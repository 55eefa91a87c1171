"""The 3D viewer: serves the page on a port the system picks, shows the cloud, the rig's cameras, a working
confidence threshold and measured-only switch, a frame slider for sequences; bad folders are one line."""

from __future__ import annotations

import shutil
import urllib.request

import numpy as np
import pytest

from mcpdepth.cli import main

from test_pipeline import TRIANGLE, write_rig


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    rig_file, _ = write_rig(root / "rig", TRIANGLE, height=32)
    assert main(["predict", "--rig", str(rig_file), "--out", str(root / "out"), "--quiet", "--pairs"]) == 0
    return root / "out"


def test_the_viewer_serves_the_cloud_and_the_cameras(out_dir):
    from mcpdepth.viewer import Viewer

    viewer = Viewer(out_dir, port=0)
    try:
        assert viewer.url.startswith("http://127.0.0.1:")
        page = urllib.request.urlopen(viewer.url, timeout=10).read()
        assert b"<html" in page[:200].lower()
        depth = np.load(out_dir / "depth.npy")
        assert viewer.shown == int((depth > 0).sum())  # every known pixel, nothing thinned at this size
        assert viewer.cameras == list(TRIANGLE)  # from rig_refined.json
        conf = np.load(out_dir / "confidence.npy")[depth > 0]
        viewer.threshold.value = 0.5
        viewer.refresh()
        assert viewer.shown == int((conf >= 0.5).sum()) and 0 < viewer.shown < len(conf)
        viewer.threshold.value = 0.0
        viewer.measured_only.value = True
        viewer.refresh()
        from mcpdepth.io.images import read_image

        measured = read_image(out_dir / "measured.png", color=False)[depth > 0] == 255
        assert viewer.shown == int(measured.sum()) and 0 < viewer.shown < len(measured)
        assert not viewer.frame.visible  # one frame: no slider
        # each pair's own cloud, off until switched on
        with np.load(out_dir / "pairs.npz") as z:
            counts = {name: int((z[name] > 0).sum()) for name in z.files}
        assert sorted(viewer.pair_toggles) == sorted(counts) and len(counts) == 3
        assert not any(viewer.pairs_shown.values())
        first = sorted(counts)[0]
        viewer.pair_toggles[first].value = True
        viewer.refresh()
        assert viewer.pairs_shown[first] == counts[first] > 0
        viewer.pair_toggles[first].value = False
        viewer.refresh()
        assert not any(viewer.pairs_shown.values())
    finally:
        viewer.stop()


def test_a_sequence_gets_a_frame_slider(out_dir, tmp_path):
    from mcpdepth.viewer import Viewer

    for name in ("000", "001"):
        shutil.copytree(out_dir, tmp_path / "seq" / name)
    viewer = Viewer(tmp_path / "seq", port=0)
    try:
        assert viewer.frame.visible and viewer.frame.max == 1 and len(viewer.folders) == 2
        viewer.frame.value = 1
        viewer.refresh()
        assert viewer.shown > 0
    finally:
        viewer.stop()


def test_bad_folders_are_one_line(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["view", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "no predict outputs" in err and len(err.strip().splitlines()) == 1
