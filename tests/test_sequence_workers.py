"""``predict --frames --workers N``: frames predicted in worker processes come out byte for byte as separate
``predict`` calls and as one worker; an unreadable frame is still one line; ``--workers 0`` is refused."""

from __future__ import annotations

import shutil

import cv2
import pytest

from mcpdepth.cli import main
from mcpdepth.io.images import write_image
from mcpdepth.rig import load_rig

from test_pipeline import TRIANGLE, render_sphere_room, write_rig

OPTIONS = ["--exr", "--pairs", "--glb"]  # every output there is


@pytest.fixture
def one_opencv_thread(monkeypatch):
    """This process and the spawned workers on one OpenCV thread: the completion's last bits depend on it."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    monkeypatch.setenv("OPENCV_FOR_THREADS_NUM", "1")
    yield
    cv2.setNumThreads(threads)


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Four frames of the triangle rig (three scenes and a repeat); frame 002 unreadable in camera b."""
    root = tmp_path_factory.mktemp("frames")
    rig_file, _ = write_rig(root / "rig", TRIANGLE, height=32)
    rig = load_rig(rig_file)
    renders = [render_sphere_room(rig, 32, seed=s) for s in (0, 1, 2, 0)]
    for cam in TRIANGLE:
        for k, r in enumerate(renders):
            write_image(root / cam / f"{k:03d}.png", r[cam][0])
    (root / "b" / "002.png").write_bytes(b"not a png")
    return rig_file, [root / cam for cam in TRIANGLE]


def _same_files(a, b):
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n


def test_workers_write_what_separate_predict_calls_write(frames, tmp_path, capsys, monkeypatch, one_opencv_thread):
    import mcpdepth.cli.predict_frames as predict_frames

    def not_here(*_, **__):
        raise AssertionError("predicted in the parent process")

    rig_file, folders = frames
    out = tmp_path / "out"
    with monkeypatch.context() as m:  # the spawned workers import their own, unpatched module
        m.setattr(predict_frames, "_predict_frame", not_here)
        code = main(["predict", "--rig", str(rig_file), "--out", str(out), "--frames", *map(str, folders),
                     "--no-refine", "--workers", "2", *OPTIONS])
    assert code == 0
    said = capsys.readouterr()
    assert "3 written" in said.out and "1 skipped" in said.out
    assert "frame 002: skipped" in said.err and "002.png" in said.err
    assert sorted(p.name for p in out.iterdir()) == ["000", "001", "003"]
    for name in ("000", "001", "003"):
        alone = tmp_path / "alone" / name
        assert main(["predict", *(str(f / f"{name}.png") for f in folders), "--rig", str(rig_file),
                     "--out", str(alone), "--no-refine", "--quiet", *OPTIONS]) == 0
        _same_files(out / name, alone)
    _same_files(out / "000", out / "003")  # the same images, the same bytes, whichever worker had it


def test_workers_with_calibration_and_temporal_equal_one_worker(frames, tmp_path, one_opencv_thread):
    rig_file, folders = frames
    for n in ("1", "2"):
        assert main(["predict", "--rig", str(rig_file), "--out", str(tmp_path / n), "--frames", *map(str, folders),
                     "--temporal", "2", "--workers", n, "--quiet"]) == 0
    assert sorted(p.name for p in (tmp_path / "2").iterdir()) == ["000", "001", "003", "rig_refined.json"]
    assert (tmp_path / "1" / "rig_refined.json").read_bytes() == (tmp_path / "2" / "rig_refined.json").read_bytes()
    for name in ("000", "001", "003"):
        _same_files(tmp_path / "1" / name, tmp_path / "2" / name)


def test_workers_must_be_positive(frames, tmp_path, capsys):
    rig_file, folders = frames
    assert main(["predict", "--rig", str(rig_file), "--out", str(tmp_path / "o"), "--frames", *map(str, folders),
                 "--workers", "0"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err
    assert not any((tmp_path / "o").iterdir())
    shutil.rmtree(tmp_path / "o")


def test_worker_takes_its_share_of_torch_threads():
    """N workers on all of the parent's torch threads oversubscribe the cores (docs/results.md section k)."""
    import torch

    from mcpdepth.cli.predict_frames import _WORKER, _init_worker

    before = torch.get_num_threads()
    try:
        _init_worker(None, None, torch_threads=1)
        assert torch.get_num_threads() == 1
        assert _WORKER == {"args": None, "rig": None, "setup": None}
    finally:
        torch.set_num_threads(before)
        _WORKER.clear()
