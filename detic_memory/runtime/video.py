"""The video of a stream run (``run.mp4``, or ``run.gif`` where no MP4 encoder works): each frame's overlay beside
the memory map as it grows (:func:`~detic_memory.runtime.stream_runner.run_stream`)."""
import os
from typing import List, Optional

import numpy as np

from ..visualization import legend_image, map_picture

__all__ = ["PANEL_HEIGHT", "fit_picture", "memory_panel", "VideoWriter"]

PANEL_HEIGHT = 240  # rows of each panel of the video


def fit_picture(picture: np.ndarray, height: int, width: Optional[int] = None) -> np.ndarray:
    """``picture`` scaled to ``height`` rows, keeping its aspect (enlarged: nearest; shrunk: box filter, so text
    stays legible), then padded (black) to ``width``."""
    from PIL import Image

    h, w = picture.shape[:2]
    new_h, new_w = height, max(1, int(round(w * height / h)))
    if width is not None and new_w > width:
        new_h, new_w = max(1, int(round(h * width / w))), width
    resample = Image.NEAREST if new_h >= h else Image.BOX
    out = np.asarray(Image.fromarray(picture).resize((new_w, new_h), resample))
    width = width or new_w
    canvas = np.zeros((height, width, 3), dtype=np.uint8)
    canvas[: out.shape[0], : out.shape[1]] = out
    return canvas


def memory_panel(cells, labels, names, cell_size: float, size: int = PANEL_HEIGHT) -> np.ndarray:
    """The video's map panel, ``size`` x ``size``: the memory's semantic map with its scale bar and legend
    (:func:`~detic_memory.visualization.map_picture`), the map drawn small enough for both to fit unshrunk."""
    present = labels[labels >= 0].tolist() if len(labels) else []
    below = 22 + legend_image(list(names), present, size).shape[0]  # the scale bar's strip and the legend
    picture = map_picture(cells, labels, names, cell_size, target=max(size // 4, size - below), min_width=size)
    return fit_picture(picture, size, size)


class VideoWriter:
    """Frames (H x W x 3 uint8, all one size) to MP4 files (OpenCV's encoder) or, where none opens, animated GIFs,
    in parts of ``part_frames`` frames: ``<stem>.mp4``, then ``<stem>_part0002.mp4``, ... Each part is finished when
    it is full, so a run killed loses its last part at most, and a GIF part holds no more than ``part_frames``
    frames in memory until it is written."""

    def __init__(self, stem: str, fps: float = 10.0, part_frames: int = 1000):
        if part_frames < 1:
            raise ValueError(f"part_frames={part_frames}: a part holds at least one frame")
        self.stem, self.fps, self.part_frames = stem, fps, int(part_frames)
        self._mp4 = None
        self._gif: List[np.ndarray] = []
        self._in_part = 0
        self.path: Optional[str] = None  # the part being written (or the last one, once closed)
        self.paths: List[str] = []  # every part begun, in order

    def add(self, frame: np.ndarray) -> None:
        if self._in_part == self.part_frames:
            self._finish_part()
        if self._in_part == 0:
            self._open(frame.shape[1], frame.shape[0])
        if self._mp4 is not None:
            self._mp4.write(np.ascontiguousarray(frame[:, :, ::-1]))
        else:
            self._gif.append(frame)
        self._in_part += 1

    def _open(self, width: int, height: int) -> None:
        stem = self.stem if not self.paths else f"{self.stem}_part{len(self.paths) + 1:04d}"
        self.path = stem + ".gif"
        try:
            import cv2

            writer = cv2.VideoWriter(stem + ".mp4", cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (width, height))
            if writer.isOpened():
                self._mp4, self.path = writer, stem + ".mp4"
            else:
                writer.release()
        except ImportError:
            pass
        self.paths.append(self.path)

    def _finish_part(self) -> None:
        if self._mp4 is not None:
            self._mp4.release()
            self._mp4 = None
        elif self._gif:
            from PIL import Image

            frames = [Image.fromarray(f) for f in self._gif]
            tmp = self.path + ".tmp"
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(1000 / self.fps), loop=0)
            os.replace(tmp, self.path)
            self._gif = []
        self._in_part = 0

    def close(self) -> Optional[str]:
        """Finish the part being written; returns its path (None when no frame was added)."""
        self._finish_part()
        return self.path
