"""MemoryState: growth keeps cells stable, hard limit, exact round-trips, clone/reset/to, sparse storage."""
import io

import pytest
import torch

from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.memory import (
    ExplicitObjectMemory,
    ImplicitObjectMemory,
    ImplicitPixelMemory,
    MemoryCapacityError,
    MemoryState,
    ObjectObservations,
)
from detic_memory.memory.grid import cell_keys

K1 = torch.tensor([[[10.0, 0.0, 1.5], [0.0, 10.0, 0.5], [0.0, 0.0, 1.0]]])
POSE1 = pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0)[None]


def keys_of(cells):
    return cell_keys(torch.tensor(cells))


def test_grid_grows_without_changing_earlier_cells():
    s = MemoryState(feature_dim=3)
    first = keys_of([[5, -3], [0, 0], [-7, 2]])
    rows0 = s.insert(first)
    assert rows0.tolist() == [0, 1, 2]
    f = s.ensure_feature_rows(rows0)
    s.features[f] = torch.tensor([[1.0, 2, 3], [4, 5, 6], [7, 8, 9]])
    s.counts[rows0] = torch.tensor([1, 2, 3])
    # grow far past the initial capacity, with keys interleaving the old ones in sort order
    i = torch.arange(-40, 40)
    many = cell_keys(torch.stack(torch.meshgrid(i, i, indexing="ij"), -1).reshape(-1, 2))  # 6400 cells, includes old
    perm = torch.randperm(many.numel(), generator=torch.Generator().manual_seed(0))
    rows = s.insert(many[perm])
    assert s.num_cells == 6400 and s.keys.shape[0] >= 6400
    assert s.lookup(first).tolist() == [0, 1, 2]  # same rows
    assert torch.equal(s.cells()[:3], torch.tensor([[5, -3], [0, 0], [-7, 2]]))
    assert torch.equal(s.features[s.feature_index[:3]], torch.tensor([[1.0, 2, 3], [4, 5, 6], [7, 8, 9]]))
    assert s.counts[:3].tolist() == [1, 2, 3]
    # every key maps to a distinct row that decodes back to it
    got = s.lookup(many)
    assert (got >= 0).all() and got.unique().numel() == 6400
    assert torch.equal(s.keys[got], many)
    assert torch.equal(rows, got[perm])  # insert returned each key's row, in the order the keys came
    assert s.lookup(keys_of([[100, 100]])).tolist() == [-1]


def test_a_frame_larger_than_the_cap_is_skipped_and_counted_when_evicting_and_raises_otherwise():
    depth = torch.full((1, 2, 4), 2.1)  # the frame views 4 cells
    mem = ImplicitObjectMemory(feature_dim=4, max_cells=3, on_full="evict")
    s = mem.init_state()
    mem.write([s], depth, K1, POSE1, [ObjectObservations.empty(4)])
    assert s.num_cells == 0 and s.frame == 0 and s.frames_over_capacity == 1  # nothing written, the frame counted
    mem.write([s], depth, K1, POSE1, [ObjectObservations.empty(4)])
    assert s.frames_over_capacity == 2
    assert mem.init_state().load_state_dict(s.state_dict()).frames_over_capacity == 2  # saved with the state
    mem = ImplicitObjectMemory(feature_dim=4, max_cells=3, on_full="error")
    s = mem.init_state()
    with pytest.raises(MemoryCapacityError, match="max_cells=3") as err:
        mem.write([s], depth, K1, POSE1, [ObjectObservations.empty(4)])
    assert "Raise MODEL.MEMORY.MAX_CELLS" in str(err.value) and s.frames_over_capacity == 0
    mem2 = ImplicitObjectMemory(feature_dim=4, max_cells=4)
    s2 = mem2.init_state()
    mem2.write([s2], torch.full((1, 2, 4), 2.1), K1, POSE1, [ObjectObservations.empty(4)])
    assert s2.num_cells == 4


def test_storage_is_proportional_to_observed_area_not_bounding_square():
    mem = ImplicitObjectMemory(feature_dim=4)
    s = mem.init_state()
    for x in (0.0, 5000.0):  # two places 5 km apart: a bounding square would be 25000 x 25000 cells
        mem.write([s], torch.full((1, 2, 4), 2.1), K1, pose_from_xyz_theta(x, 0.0, 1.0, 0.0)[None],
                  [ObjectObservations.empty(4)])
    assert s.num_cells == 8
    assert s.nbytes() < 64 * 1024


def _filled_state(mem, obs_feat=None):
    s = mem.init_state()
    d = torch.full((1, 2, 4), 2.1)
    for k in range(3):
        if obs_feat is None:
            o = ObjectObservations(torch.tensor([[1.0 + k, -2.0, 0.5, 3.0]]), torch.tensor([0.9]),
                                   masks=torch.tensor([[[True, k == 1, False, False], [False, False, True, False]]]))
            mem.write([s], d, K1, pose_from_xyz_theta(0.1 * k, 0.0, 1.0, 0.05 * k)[None], [o])
        else:
            mem.write([s], d, K1, pose_from_xyz_theta(0.1 * k, 0.0, 1.0, 0.05 * k)[None], obs_feat)
    return s


@pytest.mark.parametrize("kind", ["implicit", "explicit", "pixel"])
def test_state_dict_roundtrip_is_exact(kind):
    if kind == "implicit":
        mem = ImplicitObjectMemory(feature_dim=4)
        s = _filled_state(mem)
    elif kind == "explicit":
        mem = ExplicitObjectMemory(torch.randn(5, 4, generator=torch.Generator().manual_seed(1)))
        s = _filled_state(mem)
    else:
        torch.manual_seed(0)
        mem = ImplicitPixelMemory(pixel_dim=3, hidden_dim=4)
        s = mem.init_state()
        with torch.no_grad():
            for k in range(3):
                mem.write([s], torch.full((1, 2, 4), 2.1), K1, pose_from_xyz_theta(0.1 * k, 0.0, 1.0, 0.0)[None],
                          torch.randn(1, 3, 2, 4))
    assert s.num_cells > 4
    buf = io.BytesIO()
    torch.save(s.state_dict(), buf)
    buf.seek(0)
    sd = torch.load(buf, weights_only=True)
    t = mem.init_state().load_state_dict(sd)
    assert t.num_cells == s.num_cells and t.num_feature_rows == s.num_feature_rows
    for k, v in s.state_dict().items():
        w = t.state_dict()[k]
        assert (torch.equal(v, w) and v.dtype == w.dtype) if torch.is_tensor(v) else v == w, k
    d = torch.full((1, 2, 4), 2.1)
    sizes = [(2, 4), (1, 2)]
    with torch.no_grad():
        for a, b in zip(mem.read([s], d, K1, POSE1, sizes), mem.read([t], d, K1, POSE1, sizes)):
            assert torch.equal(a, b)
    # wrong memory -> clear error
    with pytest.raises(ValueError):
        MemoryState(feature_dim=7).load_state_dict(sd)


def test_clone_reset_and_to():
    mem = ImplicitObjectMemory(feature_dim=4)
    s = _filled_state(mem)
    c = s.clone()
    before = s.state_dict()
    mem.write([c], torch.full((1, 2, 4), 2.1), K1, pose_from_xyz_theta(3.0, 0.0, 1.0, 0.0)[None],
              [ObjectObservations.empty(4)])
    assert c.num_cells > s.num_cells
    for k, v in s.state_dict().items():  # original untouched
        assert torch.equal(v, before[k]) if torch.is_tensor(v) else v == before[k]
    # dtype / device moves keep the content; to() is in place and returns self
    d64 = s.clone().to("cpu", dtype=torch.float64)
    assert d64.features.dtype == torch.float64 and d64.device == torch.device("cpu")
    z32 = mem.read([s], torch.full((1, 2, 4), 2.1), K1, POSE1, [(2, 4)])[0]
    z64 = mem.read([d64], torch.full((1, 2, 4), 2.1), K1, POSE1, [(2, 4)])[0]
    assert z64.dtype == torch.float64 and torch.allclose(z64.float(), z32)
    assert s.to("cpu") is s
    s.reset()
    assert s.num_cells == 0 and s.num_feature_rows == 0
    assert torch.equal(mem.read([s], torch.full((1, 2, 4), 2.1), K1, POSE1, [(2, 4)])[0], torch.zeros(1, 4, 2, 4))


def test_state_on_another_device_is_rejected():
    mem = ImplicitObjectMemory(feature_dim=4)
    s = mem.init_state(device="meta")
    assert s.device == torch.device("meta")
    with pytest.raises(ValueError, match="state.to"):
        mem.write([s], torch.full((1, 2, 4), 2.1), K1, POSE1, [ObjectObservations.empty(4)])


def test_float16_storage_halves_the_features_and_reads_in_float32(tmp_path):
    """MODEL.MEMORY.STORAGE_DTYPE float16: the store creates and loads float16 states; writes compute in float32 and
    round each frame's sum to float16, reads return float32 within float16's rounding of the float32 memory."""
    from detic_memory.geometry import pose_from_xyz_theta
    from detic_memory.memory import ImplicitObjectMemory, ObjectObservations
    from detic_memory.modeling.memory_store import MemoryStore

    memory = ImplicitObjectMemory(feature_dim=8)
    full, half = MemoryStore(memory), MemoryStore(memory, dtype=torch.float16)
    K = torch.tensor([[[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]]])
    gen = torch.Generator().manual_seed(0)
    for frame in range(5):
        depth = 1.0 + 4.0 * torch.rand(1, 48, 64, generator=gen)
        pose = pose_from_xyz_theta(0.2 * frame, 0.0, 1.0, 0.1 * frame)[None]
        obs = ObjectObservations(torch.randn(3, 8, generator=gen), torch.full((3,), 0.9),
                                 boxes=torch.tensor([[0.0, 0.0, 30.0, 40.0], [20.0, 5.0, 64.0, 30.0], [5, 30, 50, 48]]))
        memory.write([full.state("s"), half.state("s")], depth.expand(2, -1, -1), K.expand(2, -1, -1),
                     pose.expand(2, -1, -1), [obs, obs])
    a, b = full.get("s"), half.get("s")
    assert b.features.dtype == torch.float16 and torch.equal(a.cells(), b.cells())
    assert torch.equal(a.counts[: a.num_cells], b.counts[: b.num_cells])
    assert b.state_dict()["features"].element_size() == 2
    depth = torch.full((1, 48, 64), 2.0)
    pose = pose_from_xyz_theta(0.4, 0.0, 1.0, 0.2)[None]
    za, zb = memory.read([a], depth, K, pose, [(12, 16)])[0], memory.read([b], depth, K, pose, [(12, 16)])[0]
    assert zb.dtype == torch.float32 and za.abs().sum() > 0
    torch.testing.assert_close(zb, za, rtol=5e-3, atol=5e-3)
    path = str(tmp_path / "half.pth")
    half.save(path)
    loaded = MemoryStore(memory, dtype=torch.float16)
    loaded.load(path)
    assert loaded.get("s").features.dtype == torch.float16
    assert torch.equal(loaded.get("s").cell_values(normalise=False), b.cell_values(normalise=False))
