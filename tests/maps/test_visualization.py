"""Memory drawn as a semantic map, and detection overlays (detectron2's Visualizer), against hand-made cases."""
import numpy as np
import torch

from detic_memory.visualization import (
    FREE,
    PALETTE,
    UNSEEN,
    add_title,
    draw_boxes,
    draw_instances,
    legend,
    semantic_map_image,
)


def test_semantic_map_is_top_down_with_x_right_and_y_up():
    cells = torch.tensor([[0, 0], [2, 1], [1, 0]])
    picture = semantic_map_image(cells, torch.tensor([2, 0, -1]), scale=1)
    assert picture.shape == (2, 3, 3)  # 2 rows (y) x 3 columns (x)
    assert tuple(picture[1, 0]) == tuple(PALETTE[2])  # cell (x=0, y=0): bottom left
    assert tuple(picture[0, 2]) == tuple(PALETTE[0])  # cell (x=2, y=1): top right
    assert tuple(picture[1, 1]) == FREE  # seen, no object
    assert tuple(picture[0, 0]) == UNSEEN and tuple(picture[0, 1]) == UNSEEN
    assert semantic_map_image(cells, torch.tensor([2, 0, -1]), scale=4).shape == (8, 12, 3)


BACKGROUND = np.array([100, 100, 100])


def _instances(boxes, classes, scores, masks=None, size=(48, 64)):
    from detectron2.structures import Boxes, Instances

    instances = Instances(size)
    instances.pred_boxes = Boxes(torch.tensor(boxes, dtype=torch.float32))
    instances.pred_classes = torch.tensor(classes)
    instances.scores = torch.tensor(scores)
    if masks is not None:
        instances.pred_masks = masks
    return instances


def _grey_frame():
    return np.broadcast_to(BACKGROUND.astype(np.uint8), (48, 64, 3)).copy()


def test_draw_instances_outlines_the_boxes_above_the_score_in_their_class_colour():
    rgb = _grey_frame()
    instances = _instances([[10, 10, 30, 30], [40, 5, 60, 40]], [1, 3], [0.9, 0.1])
    out = draw_instances(rgb, instances, ["a", "b", "c", "d"], min_score=0.5)
    # enlarged 10x (the short side to 480 pixels): frame pixel (y, x) is output block (10 y.., 10 x..)
    assert out.shape == (480, 640, 3) and out.dtype == np.uint8
    # the kept box's left edge (frame x = 10), away from its corners and its label: the class colour drawn at
    # alpha 0.5 over the grey
    edge = out[130:270, 100].astype(float)
    blend = 0.5 * PALETTE[1] + 0.5 * BACKGROUND
    assert np.abs(np.median(edge, axis=0) - blend).max() <= 8, np.median(edge, axis=0)
    # inside the box (no mask) and everything right of frame column 35 (the low-score box) unchanged
    assert (out[150:250, 150:250] == BACKGROUND).all()
    assert (out[:, 350:] == BACKGROUND).all()
    assert (rgb == BACKGROUND).all()  # the input is not modified
    # no detection above the score: the frame itself, enlarged
    nothing = draw_instances(rgb, instances, ["a", "b", "c", "d"], min_score=0.95)
    assert (nothing == BACKGROUND).all()


def test_draw_instances_tints_a_mask_with_its_class_colour():
    masks = torch.zeros(1, 48, 64, dtype=torch.bool)
    masks[0, 15:25, 15:25] = True  # a square inside the box [10, 10, 30, 30]
    out = draw_instances(_grey_frame(), _instances([[10, 10, 30, 30]], [2], [0.9], masks), ["a", "b", "c"])
    inside = out[170:230, 170:230].reshape(-1, 3).astype(float)  # the mask's interior, enlarged
    tint = 0.8 * PALETTE[2] + 0.2 * BACKGROUND  # ColorMode.SEGMENTATION: masks at alpha 0.8
    assert np.abs(inside - tint).max() <= 3, inside.mean(0)
    assert (out[115:140, 115:285] == BACKGROUND).all()  # between the box's top edge and the mask: untouched
    assert (out[:, 350:] == BACKGROUND).all()


def test_draw_boxes_labels_ground_truth_in_class_colours():
    out = draw_boxes(_grey_frame(), [[10, 10, 30, 30]], [4], ["a", "b", "c", "d", "e"], title="ground truth")
    edge = out[130:270, 300].astype(float)  # the right edge (frame x = 30)
    assert np.abs(np.median(edge, axis=0) - (0.5 * PALETTE[4] + 0.5 * BACKGROUND)).max() <= 8
    assert (out[150:250, 150:250] == BACKGROUND).all() and (out[:, 350:] == BACKGROUND).all()
    assert (out[2:20, 2:60] != BACKGROUND).any()  # the title, top left


def test_add_title_puts_white_text_on_a_black_bar_at_the_top_left():
    picture = np.full((60, 200, 3), 200, dtype=np.uint8)
    out = add_title(picture, "memory of room")
    assert out.shape == picture.shape and (picture == 200).all()
    bar = out[:10, :60]
    assert (bar == 0).all(2).mean() > 0.5 and (bar == 255).all(2).any()  # black bar, white text
    assert (out[20:] == 200).all() and (out[:, 150:] == 200).all()


def test_legend_names_the_classes_present_in_class_order():
    assert legend(["a", "b", "c"], [2, 0, 2]) == "a, c"


WHITE = np.array([255, 255, 255])


def _label_pixels(out):
    """The pixels of a drawn label: its background box, black at alpha 0.8 over white (51), and darker."""
    return (out.astype(int) <= 90).all(axis=2)


def test_every_boxs_label_is_drawn_whole_inside_the_picture_at_every_edge():
    """detectron2 puts a label at its box's top left corner (or, for a small box, its bottom left, or its top right
    at the bottom edge): off the picture for boxes at the right or bottom edge. Each box here is drawn alone on
    white; its label's background must be as large as that of the same box's label in the middle of the frame
    (the font size follows the box's height), and leave the picture's border rows and columns free."""
    rgb = np.broadcast_to(WHITE.astype(np.uint8), (48, 64, 3)).copy()
    names = ["television"]  # a long label: "television 90%"

    def label_size(x0, y0, x1, y1):
        w, h = x1 - x0, y1 - y0
        centred = [32 - w / 2, 24 - h / 2, 32 + w / 2, 24 + h / 2]
        return _label_pixels(draw_instances(rgb, _instances([centred], [0], [0.9]), names)).sum()

    boxes = {"top left": [0, 0, 20, 14], "top right": [44, 0, 64, 14], "right": [50, 18, 64, 30],
             "bottom right": [44, 34, 64, 48], "bottom": [20, 38, 44, 48], "bottom left": [0, 34, 20, 48],
             "left": [0, 18, 12, 30], "small at the bottom right": [60, 45, 64, 48],
             "whole frame": [0, 0, 64, 48]}
    for where, box in boxes.items():
        out = draw_instances(rgb, _instances([box], [0], [0.9]), names)
        label, middle = _label_pixels(out), label_size(*box)
        assert middle > 300 and label.sum() >= 0.97 * middle, (where, label.sum(), middle)
        assert not (label[0].any() or label[-1].any() or label[:, 0].any() or label[:, -1].any()), where


def test_a_map_picture_has_a_scale_bar_of_round_length_and_a_legend():
    from detic_memory.runtime.video import PANEL_HEIGHT, memory_panel
    from detic_memory.visualization import map_picture

    cells = torch.tensor([[x, 0] for x in range(10)] + [[x, 1] for x in range(10)])  # 10 x 2 cells of 0.2 m
    labels = torch.tensor([3] + [-1] * 19)
    picture = map_picture(cells, labels, ["a", "b", "c", "mug"], 0.2, target=480)
    # 48 pixels a cell (480 // 10): the map is 96 rows; the 2 m it spans get a bar of 0.5 m, 120 pixels
    assert picture.shape[1] == 480
    bar_row = picture[96 + 10]
    black = np.flatnonzero((bar_row == 0).all(axis=1))
    assert black.min() == 6 and black.max() >= 6 + 120 - 1 and ((bar_row[6:126] == 0).all(axis=1)).all()
    assert not (bar_row[126:131] == 0).all(axis=1).any()  # the bar ends at 0.5 m (its label begins at 132)
    legend_rows = picture[96 + 22:]
    assert (legend_rows == PALETTE[3]).all(axis=2).sum() >= 9 * 9  # the mug's colour swatch
    assert (legend_rows == FREE).all(axis=2).any() and (legend_rows == UNSEEN).all(axis=2).any()
    panel = memory_panel(cells, labels, ["a", "b", "c", "mug"], 0.2)
    assert panel.shape == (PANEL_HEIGHT, PANEL_HEIGHT, 3)
    assert (panel == PALETTE[3]).all(axis=2).sum() > 9 * 9  # the legend fits in the video's panel
    assert ((panel == 0).all(axis=2).sum(axis=1) >= 20).any()  # and so does the scale bar
