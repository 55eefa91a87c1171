"""Video input of ``predict --frames``: one video file per camera, decoded with PyAV; frame k of the file is
frame k of the recording, named 000k; resumed; unreadable videos and frame counts that differ are one line,
exit 2, before anything is written. The test videos are written here by PyAV itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mcpdepth.cli import main
from mcpdepth.errors import InputError
from mcpdepth.io.video import VideoReader, probe_video
from mcpdepth.rig import load_rig
from mcpdepth.sequence import FrameLoader, match_frames

from test_pipeline import TRIANGLE, render_sphere_room, write_rig


def write_video(path: Path, frames, codec: str = "ffv1", fps: int = 10) -> Path:
    """``frames`` (each ``(H, W, 3)`` uint8 RGB) as a video: ffv1 in bgr0 is lossless RGB, libx264 lossy."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec, rate=fps)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "bgr0" if codec == "ffv1" else "yuv420p"
        if codec == "libx264":
            stream.options = {"crf": "12"}
        for image in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def indexed_frames(count: int, height: int = 32, seed: int = 0) -> list[np.ndarray]:
    """Frames whose index is in the image: a texture of their own seed and, top left, an 8x8 block of
    gray level 20 k + 10 (so frame k cannot pass for frame k +- 1, even after lossy coding)."""
    out = []
    for k in range(count):
        img = np.random.default_rng([seed, k]).integers(0, 256, (height, 2 * height, 3), dtype=np.uint8)
        img[:8, :8] = 20 * k + 10
        out.append(img)
    return out


def test_lossless_video_frames_are_read_exactly_and_in_order(tmp_path):
    frames = indexed_frames(6)
    path = write_video(tmp_path / "cam.mkv", frames)
    info = probe_video(path)
    assert (info.frames, info.width, info.height) == (6, 64, 32)
    reader = VideoReader(path)
    try:
        for k in (0, 1, 4, 5, 2):  # forward, skipping, then back (the reader starts again)
            np.testing.assert_array_equal(reader.read(k), frames[k])
        with pytest.raises(InputError, match=r"cam\.mkv.*ends before frame 6"):
            reader.read(6)
    finally:
        reader.close()


def test_a_lossy_video_with_reordered_frames_gives_frame_k_as_k(tmp_path):
    # H.264 with B-frames decodes out of order internally; frame k must still be the k-th shown
    frames = indexed_frames(12, height=64)
    path = write_video(tmp_path / "cam.mp4", frames, codec="libx264")
    assert probe_video(path).frames == 12
    reader = VideoReader(path)
    try:
        for k in range(12):
            got = reader.read(k).astype(np.float64)
            errors = [np.abs(got - f).mean() for f in frames]
            assert int(np.argmin(errors)) == k
            assert abs(got[:8, :8].mean() - (20 * k + 10)) < 4  # the index block
    finally:
        reader.close()


def test_videos_are_matched_by_index_and_bad_ones_refused_up_front(tmp_path):
    a = write_video(tmp_path / "a.mkv", indexed_frames(3))
    b = write_video(tmp_path / "b.mkv", indexed_frames(3, seed=1))
    frames = match_frames([a, b], ["a", "b"])
    assert [(f.name, f.index) for f in frames] == [("000000", 0), ("000001", 1), ("000002", 2)]
    assert frames[2].images == (a, b)
    short = write_video(tmp_path / "short.mkv", indexed_frames(2))
    with pytest.raises(InputError, match=r"short\.mkv.*a: 3, b: 2"):
        match_frames([a, short], ["a", "b"])
    (tmp_path / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(200))
    with pytest.raises(InputError, match=r"broken\.mp4: not a readable video"):
        match_frames([a, tmp_path / "broken.mp4"], ["a", "b"])
    with pytest.raises(InputError, match=r"nope\.mp4: video file not found"):
        match_frames([a, tmp_path / "nope.mp4"], ["a", "b"])
    (tmp_path / "folder").mkdir()
    with pytest.raises(InputError, match="not both"):
        match_frames([a, tmp_path / "folder"], ["a", "b"])


def test_a_video_whose_size_does_not_fit_its_camera_is_refused_before_any_frame(tmp_path):
    rig_file, _ = write_rig(tmp_path / "rig", TRIANGLE, height=16)
    rig = load_rig(rig_file)
    good = [write_video(tmp_path / f"{c}.mkv", indexed_frames(2, height=16)) for c in TRIANGLE]
    assert FrameLoader(rig, match_frames(good, rig.names))(match_frames(good, rig.names)[1])["b"].shape == (16, 32, 3)
    square = write_video(tmp_path / "square.mkv", [f[:, :16] for f in indexed_frames(2, height=16)])
    with pytest.raises(InputError, match=r"square\.mkv.*2:1"):
        FrameLoader(rig, match_frames([good[0], square, good[2]], rig.names))
    bigger = write_video(tmp_path / "bigger.mkv", indexed_frames(2, height=32))
    with pytest.raises(InputError, match=r"bigger\.mkv.*one size"):
        FrameLoader(rig, match_frames([good[0], good[1], bigger], rig.names))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Three frames of the triangle rig (three scenes), as PNG folders and as lossless videos."""
    from mcpdepth.io.images import write_image

    root = tmp_path_factory.mktemp("rec")
    rig_file, _ = write_rig(root / "rig", TRIANGLE, height=32)
    rig = load_rig(rig_file)
    renders = [render_sphere_room(rig, 32, seed=s) for s in range(3)]
    videos, folders = [], []
    for cam in TRIANGLE:
        for k, r in enumerate(renders):
            write_image(root / "png" / cam / f"{k:06d}.png", r[cam][0])
        folders.append(root / "png" / cam)
        videos.append(write_video(root / "video" / f"{cam}.mkv", [r[cam][0] for r in renders]))
    return rig_file, folders, videos


def _predict(rig_file, out, sources) -> int:
    return main(["predict", "--rig", str(rig_file), "--out", str(out), "--frames", *map(str, sources),
                 "--no-refine", "--quiet"])


def test_predict_from_videos_equals_predict_from_their_frames_and_resumes(recording, tmp_path, capsys):
    rig_file, folders, videos = recording
    assert _predict(rig_file, tmp_path / "png", folders) == 0
    assert _predict(rig_file, tmp_path / "video", videos) == 0
    names = ["000000", "000001", "000002"]
    assert sorted(p.name for p in (tmp_path / "video").iterdir()) == names
    for n in names:  # lossless video: the same images, the same depth, frame by frame
        np.testing.assert_array_equal(np.load(tmp_path / "video" / n / "depth.npy"),
                                      np.load(tmp_path / "png" / n / "depth.npy"))
    assert not np.array_equal(np.load(tmp_path / "video" / names[0] / "depth.npy"),
                              np.load(tmp_path / "video" / names[2] / "depth.npy"))
    # resume: a lost frame in the middle is decoded again (the frames before it skipped) and comes out the same
    first = np.load(tmp_path / "video" / "000001" / "depth.npy")
    mtime = (tmp_path / "video" / "000002" / "depth.npy").stat().st_mtime_ns
    import shutil

    shutil.rmtree(tmp_path / "video" / "000001")
    capsys.readouterr()
    assert main(["predict", "--rig", str(rig_file), "--out", str(tmp_path / "video"), "--frames",
                 *map(str, videos), "--no-refine"]) == 0
    assert "1 written, 2 already there" in capsys.readouterr().out
    np.testing.assert_array_equal(np.load(tmp_path / "video" / "000001" / "depth.npy"), first)
    assert (tmp_path / "video" / "000002" / "depth.npy").stat().st_mtime_ns == mtime  # not rewritten


def test_predict_refuses_a_bad_video_in_one_line_writing_nothing(recording, tmp_path, capsys):
    rig_file, _, videos = recording
    bad = tmp_path / "b.mp4"
    bad.write_bytes(b"this is not a video")
    capsys.readouterr()
    assert _predict(rig_file, tmp_path / "out", [videos[0], bad, videos[2]]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "b.mp4" in err and "not a readable video" in err
    assert "Traceback" not in err
    assert list((tmp_path / "out").iterdir()) == []
    short = write_video(tmp_path / "short.mkv", indexed_frames(2))
    assert _predict(rig_file, tmp_path / "out", [videos[0], videos[1], short]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "short.mkv" in err and "a: 3, b: 3, c: 2" in err
    assert list((tmp_path / "out").iterdir()) == []


def test_a_resumed_run_keeps_the_calibration_of_the_frames_already_there(recording, tmp_path, capsys):
    import json
    import shutil

    rig_file, _, videos = recording
    out = tmp_path / "out"
    assert main(["predict", "--rig", str(rig_file), "--out", str(out), "--frames", *map(str, videos), "--quiet"]) == 0
    plain = np.load(out / "000002" / "depth.npy")
    # as if the earlier run had calibrated camera b 2 cm further out: the frames left must use that too
    data = json.loads((out / "rig_refined.json").read_text())
    data["cameras"][1]["position"][0] += 0.02
    (out / "rig_refined.json").write_text(json.dumps(data))
    shutil.rmtree(out / "000002")
    capsys.readouterr()
    assert main(["predict", "--rig", str(rig_file), "--out", str(out), "--frames", *map(str, videos)]) == 0
    assert "resuming with" in capsys.readouterr().out
    assert json.loads((out / "rig_refined.json").read_text()) == data  # not calibrated again
    assert not np.array_equal(np.load(out / "000002" / "depth.npy"), plain)
