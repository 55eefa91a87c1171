"""Issue 19's "done when", small: a synthetic recording (``synth --frames --motion walk``) runs through
``predict --frames``, is killed (SIGKILL) after its first frame, resumed, and comes out the same as an
uninterrupted run, every frame written once and whole; then ``mcpdepth view`` serves it with a frame slider
over every frame."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request

import cv2
import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.rig import load_rig

FRAMES = 5
FILES = {"depth.npy", "depth.png", "confidence.npy", "points.ply", "depth_color.png", "confidence_color.png",
         "measured.png"}


@pytest.fixture
def one_opencv_thread():
    """Every run on one OpenCV thread, in this process and the killed one: the completion's fast global
    smoother gives other last bits on another thread count (synth already sets 1 in this process)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    yield {**os.environ, "OPENCV_FOR_THREADS_NUM": "1"}
    cv2.setNumThreads(threads)


def _frame_dirs(out):
    return sorted(p.name for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")) if out.is_dir() else []


def test_a_recording_is_run_killed_resumed_and_viewed(tmp_path, capsys, one_opencv_thread):
    rec = tmp_path / "rec"
    assert main(["synth", "--frames", str(FRAMES), "--motion", "walk", "--height", "24", "--kind", "indoor",
                 "--seed", "1", "--out", str(rec)]) == 0
    rig = load_rig(rec / "rig.json")
    out = tmp_path / "out"
    args = ["predict", "--rig", str(rec / "rig.json"), "--frames", *(str(rec / "frames" / c) for c in rig.names)]

    # run it in a process of its own and kill it as soon as its first frame is there
    proc = subprocess.Popen([sys.executable, "-m", "mcpdepth", *args, "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=one_opencv_thread)
    deadline = time.monotonic() + 300
    while not _frame_dirs(out) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]  # killed, not finished
    proc.stderr.close()
    first = _frame_dirs(out)
    assert 1 <= len(first) < FRAMES
    for name in first:  # what a kill leaves is whole frames only (at most a hidden .partial folder besides)
        assert {p.name for p in (out / name).iterdir()} == FILES
    stamps = {name: (out / name / "depth.npy").stat().st_mtime_ns for name in first}

    capsys.readouterr()
    assert main([*args, "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"{FRAMES - len(first)} written, {len(first)} already there, 0 skipped" in said
    assert "resuming with" in said and "rig_refined.json" in said  # the first run's calibration, kept
    names = [f"{k:06d}" for k in range(FRAMES)]
    assert _frame_dirs(out) == names
    assert sorted(p.name for p in out.iterdir()) == [*names, "rig_refined.json"]  # no partial folder left
    assert all((out / n / "depth.npy").stat().st_mtime_ns == stamps[n] for n in first)  # written once

    # the same bytes as one uninterrupted run
    assert main([*args, "--out", str(tmp_path / "whole"), "--quiet"]) == 0
    for n in names:
        assert {p.name for p in (out / n).iterdir()} == FILES
        for f in FILES:
            assert (out / n / f).read_bytes() == (tmp_path / "whole" / n / f).read_bytes(), (n, f)
    depths = [np.load(out / n / "depth.npy") for n in names]
    assert all((d > 0).mean() > 0.5 for d in depths) and not np.array_equal(depths[0], depths[-1])  # it walks

    from mcpdepth.viewer import Viewer

    viewer = Viewer(out, port=0)
    try:
        assert b"<html" in urllib.request.urlopen(viewer.url, timeout=10).read()[:200].lower()
        assert [p.name for p in viewer.folders] == names
        assert viewer.frame.visible and (viewer.frame.min, viewer.frame.max) == (0, FRAMES - 1)
        assert viewer.cameras == list(rig.names)
        for k in (FRAMES - 1, 0):
            viewer.frame.value = k
            viewer.refresh()
            assert viewer.shown == int((depths[k] > 0).sum()) and names[k] in viewer.info.content
    finally:
        viewer.stop()
