"""ImplicitPixelMemory: per-cell averaged pixel features through a shared GRU, differentiable.

Strip camera (see test_memory_implicit_object.py): columns 0..3 of the 4 x 2 image -> cells (10, 1), (10, 0),
(10, -1), (10, -2) at depth 2.1.
"""
import torch

from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.memory import ImplicitPixelMemory
from detic_memory.memory.grid import cell_keys

K1 = torch.tensor([[[10.0, 0.0, 1.5], [0.0, 10.0, 0.5], [0.0, 0.0, 1.0]]])
POSE1 = pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0)[None]
DEPTH = torch.full((1, 2, 4), 2.1)


def hidden_of(state, cell):
    row = state.lookup(cell_keys(torch.tensor([cell])))[0]
    return state.features[state.feature_index[row]]


def test_gru_update_of_cell_averages_by_hand():
    torch.manual_seed(0)
    mem = ImplicitPixelMemory(pixel_dim=3, hidden_dim=5)
    s = mem.init_state()
    f1 = torch.randn(1, 3, 2, 4)
    f2 = torch.randn(1, 3, 2, 4)
    with torch.no_grad():
        mem.write([s], DEPTH, K1, POSE1, f1)
        mem.write([s], DEPTH, K1, POSE1, f2)
        gru = mem.gru
        for u, cell in enumerate([(10, 1), (10, 0), (10, -1), (10, -2)]):
            g1 = (f1[0, :, 0, u] + f1[0, :, 1, u]) / 2  # the column's two pixels share the cell
            g2 = (f2[0, :, 0, u] + f2[0, :, 1, u]) / 2
            h1 = gru(g1[None], torch.zeros(1, 5))
            h2 = gru(g2[None], h1)[0]
            assert torch.allclose(hidden_of(s, cell), h2, atol=1e-6)
        z = mem.read([s], DEPTH, K1, POSE1, [(2, 4)])[0]
        assert z.shape == (1, 5, 2, 4)
        assert torch.allclose(z[0, :, 1, 2], hidden_of(s, (10, -1)))
    assert s.counts[: s.num_cells].tolist() == [2, 2, 2, 2]


def test_pixel_features_at_coarser_resolution():
    # 1 x 2 feature map: feature column u' is the ray through image coordinate 2u' + 0.5 (fx' = 5, cx' = 0.5)
    # -> y = 0.21, -0.21 -> cells (10, 1) and (10, -2); depth sampled at image column 1 and 3.
    torch.manual_seed(0)
    mem = ImplicitPixelMemory(pixel_dim=2, hidden_dim=3)
    s = mem.init_state()
    f = torch.randn(1, 2, 1, 2)
    with torch.no_grad():
        mem.write([s], DEPTH, K1, POSE1, f)
        assert sorted(map(tuple, s.cells().tolist())) == [(10, -2), (10, 1)]
        assert torch.allclose(hidden_of(s, (10, -2)), mem.gru(f[0, :, 0, 1][None], torch.zeros(1, 3))[0])


def test_gradients_reach_gru_and_pixel_features_and_detach_cuts_them():
    torch.manual_seed(0)
    mem = ImplicitPixelMemory(pixel_dim=3, hidden_dim=4)
    s = mem.init_state()
    d = DEPTH.clone()
    d[0, 0, 3] = float("nan")  # one pixel without return
    f1 = torch.randn(1, 3, 2, 4, requires_grad=True)
    f2 = torch.randn(1, 3, 2, 4, requires_grad=True)
    mem.write([s], d, K1, POSE1, f1)
    mem.write([s], d, K1, POSE1, f2)  # second update: h_old != 0, so W_hh gets gradient too
    z = mem.read([s], DEPTH, K1, POSE1, [(2, 4), (1, 2)])
    loss = sum((t ** 2).sum() for t in z)
    loss.backward()
    for p in (mem.gru.weight_ih, mem.gru.weight_hh, mem.gru.bias_ih, mem.gru.bias_hh):
        assert p.grad is not None and p.grad.abs().sum() > 0
    for f in (f1, f2):
        assert f.grad[0, :, :, :3].abs().sum(dim=0).gt(0).all()  # every valid pixel contributes
        assert torch.equal(f.grad[0, :, 0, 3], torch.zeros(3))  # the no-return pixel does not
        assert f.grad[0, :, 1, 3].abs().sum() > 0
    s.detach_()
    assert not s.features.requires_grad
    z = mem.read([s], DEPTH, K1, POSE1, [(2, 4)])[0]
    assert not z.requires_grad


def test_shared_state_in_batch_applies_in_order():
    torch.manual_seed(0)
    mem = ImplicitPixelMemory(pixel_dim=3, hidden_dim=4)
    f = torch.randn(2, 3, 2, 4)
    poses = torch.cat([POSE1, pose_from_xyz_theta(0.2, 0.1, 1.0, 0.1)[None]])
    ref = mem.init_state()
    got = mem.init_state()
    with torch.no_grad():
        mem.write([ref], DEPTH, K1, poses[:1], f[:1])
        mem.write([ref], DEPTH, K1, poses[1:], f[1:])
        mem.write([got, got], DEPTH.expand(2, 2, 4), K1.expand(2, 3, 3), poses, f)
    assert got.num_cells == ref.num_cells
    assert torch.equal(got.features[: got.num_feature_rows], ref.features[: ref.num_feature_rows])


def test_read_write_read_within_one_step_backpropagates():
    # the training pattern: each frame reads (enhances) and then writes; one loss over the episode
    torch.manual_seed(0)
    mem = ImplicitPixelMemory(pixel_dim=3, hidden_dim=4)
    s = mem.init_state()
    feats = [torch.randn(1, 3, 2, 4, requires_grad=True) for _ in range(3)]
    loss = 0.0
    for f in feats:
        loss = loss + (mem.read([s], DEPTH, K1, POSE1, [(2, 4)])[0] ** 2).sum()
        mem.write([s], DEPTH, K1, POSE1, f)
    loss = loss + (mem.read([s], DEPTH, K1, POSE1, [(2, 4)])[0] ** 2).sum()
    loss.backward()
    assert all(f.grad is not None and f.grad.abs().sum() > 0 for f in feats)
    assert mem.gru.weight_hh.grad.abs().sum() > 0
