"""Memory drawn as a semantic map, and detection overlays, against hand-made cases."""
import numpy as np
import torch

from detic_memory.visualization import (FREE, PALETTE, UNSEEN, draw_detections, legend, memory_cell_classes,
                                        semantic_map_image)


class FakeState:
    """Three observed cells; the first holds a feature near class 2's text embedding, the second near class 0's,
    the third was seen but holds no object."""

    def cells(self):
        return torch.tensor([[0, 0], [2, 1], [1, 0]])

    def cell_values(self, normalise=True):
        return torch.tensor([[0.1, 0.2, 3.0], [5.0, 0.0, 1.0], [0.0, 0.0, 0.0]])


def test_cells_take_the_class_of_the_nearest_text_embedding():
    text = torch.eye(3) * 7.0  # not normalised: cosine similarity must not depend on the norms
    cells, labels = memory_cell_classes(FakeState(), text)
    assert cells.tolist() == [[0, 0], [2, 1], [1, 0]]
    assert labels.tolist() == [2, 0, -1]
    _, given = memory_cell_classes(FakeState(), text, cell_labels=torch.tensor([4, -1, 1]))
    assert given.tolist() == [4, -1, 1]  # the explicit memory's own labels are used as they are


def test_semantic_map_is_top_down_with_x_right_and_y_up():
    cells = torch.tensor([[0, 0], [2, 1], [1, 0]])
    picture = semantic_map_image(cells, torch.tensor([2, 0, -1]), scale=1)
    assert picture.shape == (2, 3, 3)  # 2 rows (y) x 3 columns (x)
    assert tuple(picture[1, 0]) == tuple(PALETTE[2])  # cell (x=0, y=0): bottom left
    assert tuple(picture[0, 2]) == tuple(PALETTE[0])  # cell (x=2, y=1): top right
    assert tuple(picture[1, 1]) == FREE  # seen, no object
    assert tuple(picture[0, 0]) == UNSEEN and tuple(picture[0, 1]) == UNSEEN
    assert semantic_map_image(cells, torch.tensor([2, 0, -1]), scale=4).shape == (8, 12, 3)


def test_detection_overlay_draws_only_boxes_above_the_score():
    rgb = np.zeros((40, 60, 3), dtype=np.uint8)
    out = draw_detections(rgb, [[10, 10, 30, 30], [35, 5, 55, 35]], [1, 3], ["a", "b", "c", "d"], [0.9, 0.1],
                          min_score=0.5)
    assert tuple(out[20, 10]) == tuple(PALETTE[1])  # left edge of the kept box
    assert tuple(out[30, 55]) == (0, 0, 0) and tuple(out[34, 45]) == (0, 0, 0)  # the low-score box is not drawn
    assert rgb.sum() == 0  # the input is not modified
    assert legend(["a", "b", "c"], [2, 0, 2]) == "a, c"
