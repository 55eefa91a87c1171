"""Sequences: frames matched across cameras by name or index, each written whole or not at all, resumed,
unreadable frames skipped in one line; ``predict --frames`` end to end on a small rig."""

from __future__ import annotations

import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.errors import InputError
from mcpdepth.io.images import write_image
from mcpdepth.rig import load_rig
from mcpdepth.sequence import Frame, match_frames, run_sequence

from test_pipeline import TRIANGLE, render_sphere_room, write_rig


def _folders(tmp_path, names: dict[str, list[str]]):
    out = []
    for cam, files in names.items():
        d = tmp_path / cam
        d.mkdir(parents=True)
        for f in files:
            (d / f).write_bytes(b"")
        out.append(d)
    return out


def test_frames_match_by_name_then_by_index(tmp_path):
    by_name = _folders(tmp_path / "n", {"a": ["2.png", "1.png", "notes.txt"], "b": ["1.png", "2.png"]})
    frames = match_frames(by_name, ["a", "b"])
    assert [f.name for f in frames] == ["1", "2"]
    assert [p.name for p in frames[0].images] == ["1.png", "1.png"] and frames[0].images[0].parent.name == "a"
    by_index = _folders(tmp_path / "i", {"a": ["a_000.png", "a_001.png"], "b": ["b_000.jpg", "b_001.jpg"]})
    frames = match_frames(by_index, ["a", "b"])
    assert [f.name for f in frames] == ["000000", "000001"]
    assert [p.name for p in frames[1].images] == ["a_001.png", "b_001.jpg"]


def test_frame_counts_that_differ_are_an_error_up_front(tmp_path):
    folders = _folders(tmp_path, {"a": ["x0.png", "x1.png", "x2.png"], "b": ["y0.png", "y1.png"]})
    with pytest.raises(InputError, match="a: 3, b: 2"):
        match_frames(folders, ["a", "b"])
    with pytest.raises(InputError, match="one folder per camera"):
        match_frames(folders[:1], ["a", "b"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no images"):
        match_frames([folders[0], tmp_path / "empty"], ["a", "b"])
    with pytest.raises(InputError, match="not found"):
        match_frames([folders[0], tmp_path / "nope"], ["a", "b"])


def test_run_writes_whole_frames_resumes_and_skips_bad_ones(tmp_path):
    frames = [Frame(n, ()) for n in ("f0", "f1", "f2")]
    calls = []

    def process(frame, folder):
        calls.append(frame.name)
        if frame.name == "f1":
            raise InputError("cannot read image", "cam/f1.png")
        (folder / "depth.npy").write_bytes(b"x")

    class Log:
        text = ""

        def write(self, s):
            Log.text += s

        def flush(self):
            pass

    first = run_sequence(frames, tmp_path / "out", process, progress=False, log=Log())
    assert first["done"] == ["f0", "f2"] and first["failed"] == ["f1"]
    assert "frame f1: skipped" in Log.text and "cam/f1.png" in Log.text
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["f0", "f2"]  # no partial folder left
    # a rerun does only what is missing
    calls.clear()
    second = run_sequence(frames, tmp_path / "out", process, progress=False, log=Log())
    assert calls == ["f1"] and second["skipped"] == ["f0", "f2"]


def test_a_killed_frame_leaves_no_frame_folder(tmp_path):
    frames = [Frame("f0", ()), Frame("f1", ())]

    def process(frame, folder):
        (folder / "depth.npy").write_bytes(b"half")
        if frame.name == "f1":
            raise KeyboardInterrupt  # the run stops in the middle of f1

    with pytest.raises(KeyboardInterrupt):
        run_sequence(frames, tmp_path / "out", process, progress=False)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["f0"]
    (tmp_path / "out" / ".f1.partial").mkdir()  # what a SIGKILL would leave
    (tmp_path / "out" / ".f1.partial" / "junk").write_bytes(b"")

    def finish(frame, folder):
        assert not (folder / "junk").exists()  # the leftover was cleared first
        (folder / "depth.npy").write_bytes(b"x")

    assert run_sequence(frames, tmp_path / "out", finish, progress=False)["done"] == ["f1"]


def test_predict_frames_end_to_end(tmp_path, capsys):
    rig_file, _ = write_rig(tmp_path / "rig", TRIANGLE, height=32)
    rig = load_rig(rig_file)
    renders = {s: render_sphere_room(rig, 32, seed=s)
               for s in (0, 1)}
    folders = []
    for cam in TRIANGLE:
        d = tmp_path / "frames" / cam
        for s in (0, 1):
            write_image(d / f"{s:03d}.png", renders[s][cam][0])
        folders.append(d)
    (folders[1] / "002.png").write_bytes(b"not a png")  # frame 002: unreadable in camera b
    for cam_dir, cam in zip(folders, TRIANGLE):
        if cam != "b":
            write_image(cam_dir / "002.png", renders[0][cam][0])
    out = tmp_path / "out"
    code = main(["predict", "--rig", str(rig_file), "--out", str(out), "--frames", *map(str, folders), "--no-refine"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert sorted(p.name for p in out.iterdir()) == ["000", "001"]
    assert "frame 002: skipped" in captured.err and "002.png" in captured.err
    assert "2 written" in captured.out and "1 skipped" in captured.out
    d0, d1 = (np.load(out / n / "depth.npy") for n in ("000", "001"))
    assert (d0 > 0).mean() > 0.9 and not np.array_equal(d0, d1)  # two frames, two scenes
    assert main(["predict", "--rig", str(rig_file), "--out", str(out), "--frames", *map(str, folders),
                 "--no-refine"]) == 0
    assert "2 already there" in capsys.readouterr().out
    assert main(["predict", str(folders[0] / "000.png"), "--rig", str(rig_file), "--out", str(tmp_path / "o2"),
                 "--frames", *map(str, folders)]) == 2  # images and --frames: one line
    assert "not both" in capsys.readouterr().err
    # --temporal: the same frames, filtered over two; the first frame is its own history
    code = main(["predict", "--rig", str(rig_file), "--out", str(tmp_path / "t"), "--frames", *map(str, folders),
                 "--no-refine", "--temporal", "2"])
    assert code == 0
    np.testing.assert_array_equal(np.load(tmp_path / "t" / "000" / "depth.npy"), d0)
    t1 = np.load(tmp_path / "t" / "001" / "depth.npy")
    assert ((t1 > 0) == (d1 > 0)).all() and not np.array_equal(t1, d1)
    assert main(["predict", "--rig", str(rig_file), "--out", str(tmp_path / "t2"), "--temporal", "3"]) == 2
    assert "needs --frames" in capsys.readouterr().err
