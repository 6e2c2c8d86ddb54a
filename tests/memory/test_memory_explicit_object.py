"""ExplicitObjectMemory (Eq. 10-12): occupancy magnitude and class read-back, by hand.

Strip camera (see test_memory_implicit_object.py): columns 0..3 of the 4 x 2 image see cells (10, 1), (10, 0),
(10, -1), (10, -2) at depth 2.1.
"""
import math

import torch

from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.memory import ExplicitObjectMemory, ObjectObservations
from detic_memory.memory.grid import cell_keys

K1 = torch.tensor([[[10.0, 0.0, 1.5], [0.0, 10.0, 0.5], [0.0, 0.0, 1.0]]])
POSE1 = pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0)[None]
DEPTH = torch.full((1, 2, 4), 2.1)
e = torch.eye(4)


def column_obs(entries):
    """entries: list of (feature, column) -> ObjectObservations with one full-column mask per object."""
    if not entries:
        return ObjectObservations.empty(4)
    masks = torch.zeros(len(entries), 2, 4, dtype=torch.bool)
    for k, (_, col) in enumerate(entries):
        masks[k, :, col] = True
    feats = torch.stack([f for f, _ in entries])
    return ObjectObservations(feats, torch.full((len(entries),), 0.9), masks=masks)


def build():
    # class embeddings (not normalised on purpose): class 0 ~ e0, class 1 ~ e1, class 2 ~ e2
    emb = torch.stack([3 * e[0], 0.5 * e[1], 2 * e[2]])
    mem = ExplicitObjectMemory(emb, occupancy_thresh=0.4, feature_dim=4)
    s = mem.init_state()
    n1 = 3 * (0.9 * e[1] + 0.1 * e[0])  # written normalised: unit vector closest to class 1
    for t in range(6):
        entries = []
        if t < 3:
            entries.append((n1, 0))  # column 0: an object in 3 of 6 views -> r_o = 3/6 = 0.5
        entries.append((5 * e[2] if t < 4 else 0.1 * e[0], 1))  # column 1: 4x e2, 2x e0 -> ||M|| = sqrt(20)
        if t < 2:
            entries.append((e[0], 2))  # column 2: 2 of 6 views -> r_o = 1/3 < 0.4
        mem.write([s], DEPTH, K1, POSE1, [column_obs(entries)])
    return mem, s


def test_occupancy_ratio_is_magnitude_over_views():
    mem, s = build()
    rows = s.lookup(cell_keys(torch.tensor([[10, 1], [10, 0], [10, -1], [10, -2]])))
    assert s.counts[rows].tolist() == [6, 6, 6, 6]
    r = mem.occupancy_ratio(s)[rows]
    assert torch.allclose(r, torch.tensor([0.5, math.sqrt(20) / 6, 1 / 3, 0.0]), atol=1e-6)
    assert mem.cell_labels(s)[rows].tolist() == [1, 2, -1, -1]


def test_read_returns_normalised_class_embedding_of_occupied_cells():
    mem, s = build()
    z = mem.read([s], DEPTH, K1, POSE1, [(2, 4), (1, 2)])
    assert z[0].shape == (1, 4, 2, 4)
    expected = [e[1], e[2], torch.zeros(4), torch.zeros(4)]  # unit embeddings of classes 1 and 2; then empty
    for u in range(4):
        for v in range(2):
            assert torch.allclose(z[0][0, :, v, u], expected[u])
    # 1 x 2 map: fx' = 5, cx' = (1.5 + 0.5) / 2 - 0.5 = 0.5; feature column u' is the ray through image
    # coordinate 2u' + 0.5 -> y = -0.21 (2u' - 1) = 0.21, -0.21 -> j = 1 (class 1), -2 (empty)
    assert torch.allclose(z[1][0, :, 0, 0], e[1]) and torch.equal(z[1][0, :, 0, 1], torch.zeros(4))


def test_occupancy_decays_with_more_empty_views_and_vocab_can_change():
    mem, s = build()
    for _ in range(2):  # column 0 now 3 of 8 views: 0.375 < 0.4
        mem.write([s], DEPTH, K1, POSE1, [column_obs([])])
    z = mem.read([s], DEPTH, K1, POSE1, [(2, 4)])[0]
    assert torch.equal(z[0, :, :, 0], torch.zeros(4, 2))
    assert torch.allclose(z[0, :, 0, 1], e[2])  # sqrt(20)/8 = 0.56: still occupied
    # new vocabulary: class order permuted -> cached labels are refreshed
    mem.set_class_embeddings(torch.stack([e[2], e[0], e[1]]))
    assert torch.allclose(mem.read([s], DEPTH, K1, POSE1, [(2, 4)])[0][0, :, 0, 1], e[2])
    rows = s.lookup(cell_keys(torch.tensor([[10, 0]])))
    assert mem.cell_labels(s)[rows].tolist() == [0]
