"""The run's video in parts: each finished when full (a kill loses one part at most), a GIF part holding no more
frames than a part has."""
import sys

import numpy as np
import pytest

from detic_memory.runtime.video import VideoWriter


def frames(n):
    return [np.full((16, 24, 3), 10 * k, dtype=np.uint8) for k in range(n)]


def test_gif_parts_hold_at_most_a_parts_frames_and_each_is_written_when_full(tmp_path, monkeypatch):
    from PIL import Image

    monkeypatch.setitem(sys.modules, "cv2", None)  # no MP4 encoder: the GIF fallback
    writer = VideoWriter(str(tmp_path / "run"), part_frames=3)
    held = []
    for k, frame in enumerate(frames(7)):
        writer.add(frame)
        held.append(len(writer._gif))
        if k == 3:  # the first part was finished when the fourth frame came
            assert Image.open(tmp_path / "run.gif").n_frames == 3
    assert max(held) == 3
    assert writer.close() == str(tmp_path / "run_part0003.gif")
    assert writer.paths == [str(tmp_path / name) for name in ("run.gif", "run_part0002.gif", "run_part0003.gif")]
    assert [Image.open(p).n_frames for p in writer.paths] == [3, 3, 1]


def test_mp4_parts_have_their_frames(tmp_path):
    cv2 = pytest.importorskip("cv2")
    writer = VideoWriter(str(tmp_path / "run"), part_frames=4)
    for frame in frames(9):
        writer.add(frame)
    writer.close()
    if not writer.paths[0].endswith(".mp4"):
        pytest.skip("OpenCV has no MP4 encoder here")
    counts = []
    for path in writer.paths:
        capture = cv2.VideoCapture(path)
        n = 0
        while capture.read()[0]:
            n += 1
        capture.release()
        counts.append(n)
    assert counts == [4, 4, 1] and writer.paths[1].endswith("run_part0002.mp4")
    with pytest.raises(ValueError, match="at least one frame"):
        VideoWriter(str(tmp_path / "x"), part_frames=0)
