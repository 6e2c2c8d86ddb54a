"""Pictures of detections and of memory: detection overlays (detectron2's ``Visualizer``), and a memory drawn as a
semantic map (Section VI).

An implicit object memory stores, per ground-plane cell, the mean object embedding |M| = M / V of what was seen
there (Eq. 9). Its embeddings live in the classifier's text-embedding space, so the memory can be read as an
explicit semantic map: each cell that holds an object feature takes the class whose text embedding is most
cosine-similar to |M|. The explicit object memory's own labels (Eq. 11-12) are drawn the same way.
"""
import functools
import math
from typing import List, Optional, Sequence

import numpy as np
import torch

__all__ = ["PALETTE", "add_title", "class_color", "draw_boxes", "draw_instances", "legend", "legend_image",
           "cell_classes", "semantic_map_image", "map_scale", "scale_bar_length", "scale_bar_image", "map_picture"]

PALETTE = np.array(
    [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
     [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255], [170, 110, 40],
     [128, 0, 0], [170, 255, 195]], dtype=np.uint8,
)
UNSEEN, FREE = (40, 40, 40), (120, 120, 120)


def class_color(index: int):
    return tuple(int(c) for c in PALETTE[int(index) % len(PALETTE)])


OVERLAY_SHORT_SIDE = 480  # pixels: small frames are drawn enlarged to this, so labels stay readable


def _metadata(names: Sequence[str]):
    """Detectron2 metadata (not registered in the ``MetadataCatalog``): the class names and their palette colours."""
    from detectron2.data import Metadata

    return Metadata(thing_classes=list(names), thing_colors=[class_color(k) for k in range(len(names))])


@functools.lru_cache(maxsize=None)
def _visualizer_class():
    """detectron2's ``Visualizer`` drawing ``ColorMode.SEGMENTATION``'s class colours as they are (not jittered), its
    text as large on an enlarged small frame as on an unscaled one."""
    from detectron2.utils.visualizer import ColorMode, Visualizer

    class ClassColourVisualizer(Visualizer):
        def __init__(self, img_rgb, metadata, scale):
            super().__init__(img_rgb, metadata, scale=scale, instance_mode=ColorMode.SEGMENTATION)
            # text at least the 10 points an unscaled picture gets (the base class rounds 10 / scale down)
            self._default_font_size = max(self._default_font_size, 10.0 / scale)

        def _jitter(self, color):
            return tuple(color)

        def draw_text(self, text, position, **kwargs):
            # the base class puts a label at its box's corner, off the picture for a box at its right or bottom
            # edge: the label is moved, whole, inside
            out = super().draw_text(text, position, **kwargs)
            _keep_inside(self.output, self.output.ax.texts[-1])
            return out

    return ClassColourVisualizer


def _keep_inside(output, artist, margin: float = 2.0) -> None:
    """Move the text ``artist`` of detectron2's ``VisImage`` ``output`` (with its background box) inside the
    picture, ``margin`` pixels from each edge, when it reaches past one."""
    renderer = output.canvas.get_renderer()
    box = artist.get_window_extent(renderer)  # display pixels, origin at the bottom left
    pad = artist.get_bbox_patch().get_boxstyle().pad * artist.get_size() * output.fig.dpi / 72.0 \
        if artist.get_bbox_patch() is not None else 0.0
    width, height = output.width * output.scale, output.height * output.scale
    x0, x1, y0, y1 = box.x0 - pad - margin, box.x1 + pad + margin, box.y0 - pad - margin, box.y1 + pad + margin
    dx = min(0.0, width - x1)
    dx = dx if x0 + dx >= 0 else -x0
    dy = min(0.0, height - y1)
    dy = dy if y0 + dy >= 0 else -y0
    if dx or dy:
        x, y = artist.get_position()  # data coordinates: pixels of the unscaled image, y down
        artist.set_position((x + dx / output.scale, y - dy / output.scale))


def _visualizer(rgb: np.ndarray, names: Sequence[str], short_side: int):
    """A detectron2 ``Visualizer`` of ``rgb`` that colours each instance with its class's palette colour (the
    colours of the memory map and its legend), enlarged so its short side is at least ``short_side`` pixels."""
    scale = max(1.0, short_side / max(1, min(rgb.shape[:2])))
    return _visualizer_class()(rgb, _metadata(names), scale)


def _title(visualizer, title: str) -> None:
    if title:
        visualizer.draw_text(title, (1, 1), color="white", horizontal_alignment="left",
                             font_size=visualizer._default_font_size * 0.9)


def draw_instances(rgb: np.ndarray, instances, names: Sequence[str], min_score: float = 0.0, title: str = "",
                   short_side: int = OVERLAY_SHORT_SIDE) -> np.ndarray:
    """``rgb`` (H x W x 3 uint8) with a detector's ``instances`` scoring at least ``min_score`` drawn by detectron2's
    ``Visualizer``: boxes, masks where the instances have ``pred_masks``, "class score%" labels, in class colours.

    Returns an RGB uint8 picture, enlarged (``short_side``) from a small frame; ``title`` at its top left."""
    instances = instances.to("cpu")
    if instances.has("scores"):
        instances = instances[instances.scores >= min_score]
    visualizer = _visualizer(rgb, names, short_side)
    visualizer.draw_instance_predictions(instances)
    _title(visualizer, title)
    return visualizer.get_output().get_image()


def draw_boxes(rgb: np.ndarray, boxes, classes, names: Sequence[str], title: str = "",
               short_side: int = OVERLAY_SHORT_SIDE) -> np.ndarray:
    """``rgb`` with XYXY ``boxes`` (ground truth: no scores) labelled with their class names, drawn as
    :func:`draw_instances` draws detections."""
    boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    classes = np.asarray(classes, dtype=np.int64).reshape(-1)
    visualizer = _visualizer(rgb, names, short_side)
    visualizer.overlay_instances(boxes=boxes, labels=[names[c] for c in classes],
                                 assigned_colors=[tuple(c / 255.0 for c in class_color(k)) for k in classes])
    _title(visualizer, title)
    return visualizer.get_output().get_image()


def add_title(picture: np.ndarray, title: str) -> np.ndarray:
    """A copy of ``picture`` (H x W x 3 uint8) with ``title`` in white on a black bar at its top left."""
    from PIL import Image, ImageDraw

    out = Image.fromarray(np.ascontiguousarray(picture))
    draw = ImageDraw.Draw(out)
    _, _, right, bottom = draw.textbbox((3, 1), title)
    draw.rectangle([0, 0, right + 3, bottom + 2], fill=(0, 0, 0))
    draw.text((3, 1), title, fill=(255, 255, 255))
    return np.asarray(out)


def cell_classes(state, class_embeddings: torch.Tensor, cell_labels: Optional[torch.Tensor] = None):
    """(cells (N x 2), class per cell (N,), -1 where no object) of a memory state.

    ``cell_labels``: labels the memory computed itself (the explicit memory's Eq. 11-12); otherwise the class
    of the text embedding nearest (cosine) to each cell's |M|, for cells that hold an object feature.
    """
    cells = state.cells()
    if cell_labels is not None:
        return cells, cell_labels.to(torch.long)
    values = state.cell_values(normalise=True)
    has_object = values.abs().sum(1) > 0
    text = torch.nn.functional.normalize(class_embeddings.to(values.dtype), dim=1)
    nearest = (torch.nn.functional.normalize(values, dim=1) @ text.T).argmax(1)
    return cells, torch.where(has_object, nearest, torch.full_like(nearest, -1))


def map_scale(cells: torch.Tensor, target: int = 480) -> int:
    """Pixels per cell of :func:`semantic_map_image`'s picture of ``cells``: its longer side at most ``target``."""
    if len(cells) == 0:
        return 1
    extent = (cells.max(0).values - cells.min(0).values + 1).tolist()
    return max(1, target // max(extent))


def semantic_map_image(cells: torch.Tensor, labels: torch.Tensor, scale: int = 0, target: int = 480) -> np.ndarray:
    """Top-down picture (x to the right, y up): unseen dark, seen free cells grey, object cells in class colour;
    ``scale`` pixels per cell (0: :func:`map_scale`). :func:`map_picture` adds its scale bar and legend."""
    if len(cells) == 0:
        return np.full((target, target, 3), UNSEEN[0], dtype=np.uint8)
    lo = cells.min(0).values
    extent = (cells.max(0).values - lo + 1).tolist()
    picture = np.empty((extent[0], extent[1], 3), dtype=np.uint8)
    picture[:] = UNSEEN
    xy = (cells - lo).numpy()
    picture[xy[:, 0], xy[:, 1]] = FREE
    occupied = (labels >= 0).numpy()
    picture[xy[occupied, 0], xy[occupied, 1]] = PALETTE[labels[occupied].numpy() % len(PALETTE)]
    picture = np.ascontiguousarray(np.flipud(np.transpose(picture, (1, 0, 2))))
    scale = scale or max(1, target // max(picture.shape[:2]))
    return np.repeat(np.repeat(picture, scale, axis=0), scale, axis=1)


def scale_bar_length(width_m: float) -> float:
    """A round length (1, 2 or 5 times a power of ten, metres) of about a quarter of ``width_m``, at most it."""
    target = max(float(width_m), 1e-9) / 4
    power = 10.0 ** math.floor(math.log10(target))
    for step in (5, 2, 1):
        if step * power <= target * (1 + 1e-9):
            return step * power
    return power


def scale_bar_image(width: int, pixels_per_metre: float, span_m: float) -> np.ndarray:
    """A white strip ``width`` pixels wide with a black bar of :func:`scale_bar_length` (``span_m``: the width the
    map shows) at ``pixels_per_metre``, labelled with its length."""
    from PIL import Image, ImageDraw

    length = scale_bar_length(span_m)
    bar = max(1, int(round(length * pixels_per_metre)))
    strip = Image.new("RGB", (width, 22), (255, 255, 255))
    draw = ImageDraw.Draw(strip)
    draw.rectangle([6, 8, 6 + bar - 1, 12], fill=(0, 0, 0))
    draw.line([6, 4, 6, 16], fill=(0, 0, 0))
    draw.line([5 + bar, 4, 5 + bar, 16], fill=(0, 0, 0))
    label = f"{length:g} m" if length >= 1 else f"{length * 100:g} cm"
    draw.text((12 + bar, 4), label, fill=(0, 0, 0))
    return np.asarray(strip)


def map_picture(cells: torch.Tensor, labels: torch.Tensor, names: Sequence[str], cell_size: float,
                title: str = "", target: int = 480, min_width: int = 160) -> np.ndarray:
    """The semantic map of ``cells`` (``cell_size`` metres each) as a user reads it: :func:`semantic_map_image`
    (its longer side ``target`` pixels at most), ``title`` at its top left, a scale bar under it and the legend of
    its classes' colours (``names``) under that; at least ``min_width`` pixels wide (white beside the map)."""
    scale = map_scale(cells, target)
    picture = semantic_map_image(cells, labels, scale=scale, target=target)
    if title:
        picture = add_title(picture, title)
    width = max(picture.shape[1], min_width)
    canvas = np.full((picture.shape[0], width, 3), 255, dtype=np.uint8)
    canvas[:, : picture.shape[1]] = picture
    span = picture.shape[1] / scale * cell_size if len(cells) else target * cell_size
    bar = scale_bar_image(width, scale / cell_size, span)
    present = labels[labels >= 0].tolist() if len(labels) else []
    key = legend_image(list(names), present, width)
    return np.concatenate([canvas, bar, key], axis=0)


def legend(names: List[str], present: Sequence[int]) -> str:
    """The names of the classes in ``present`` (indices), in class order, comma-separated."""
    return ", ".join(names[i] for i in sorted(set(int(p) for p in present)))


def legend_image(names: List[str], present: Sequence[int], width: int, row_height: int = 14) -> np.ndarray:
    """A strip ``width`` pixels wide naming the colours of the classes in ``present`` (plus free/unseen)."""
    from PIL import Image, ImageDraw

    entries = [(names[i], class_color(i)) for i in sorted(set(int(p) for p in present))]
    entries += [("seen, no object", FREE), ("not seen", UNSEEN)]
    per_row = max(1, width // 150)
    rows = -(-len(entries) // per_row)
    picture = Image.new("RGB", (width, rows * row_height + 4), (255, 255, 255))
    draw = ImageDraw.Draw(picture)
    for k, (name, color) in enumerate(entries):
        x, y = (k % per_row) * 150 + 4, (k // per_row) * row_height + 2
        draw.rectangle([x, y + 1, x + 10, y + 11], fill=color, outline=(0, 0, 0))
        draw.text((x + 14, y), name, fill=(0, 0, 0))
    return np.asarray(picture)
