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
    """Frames (H x W x 3 uint8, all one size) to an MP4 (OpenCV's encoder) or, where none opens, an animated GIF."""

    def __init__(self, stem: str, fps: float = 10.0):
        self.stem, self.fps = stem, fps
        self._mp4 = None
        self._gif: List[np.ndarray] = []
        self.path: Optional[str] = None

    def add(self, frame: np.ndarray) -> None:
        if self._mp4 is None and not self._gif and self.path is None:
            self._open(frame.shape[1], frame.shape[0])
        if self._mp4 is not None:
            self._mp4.write(np.ascontiguousarray(frame[:, :, ::-1]))
        else:
            self._gif.append(frame)

    def _open(self, width: int, height: int) -> None:
        try:
            import cv2

            writer = cv2.VideoWriter(self.stem + ".mp4", cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (width, height))
            if writer.isOpened():
                self._mp4, self.path = writer, self.stem + ".mp4"
                return
            writer.release()
        except ImportError:
            pass
        self.path = self.stem + ".gif"

    def close(self) -> Optional[str]:
        if self._mp4 is not None:
            self._mp4.release()
        elif self._gif:
            from PIL import Image

            frames = [Image.fromarray(f) for f in self._gif]
            tmp = self.path + ".tmp"
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(1000 / self.fps), loop=0)
            os.replace(tmp, self.path)
        return self.path
