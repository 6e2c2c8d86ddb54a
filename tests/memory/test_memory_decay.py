"""MODEL.MEMORY.DECAY: forgetting between visits, checked by hand on the state, the memories and the predictor."""
import pytest
import torch

from detic_memory.memory import ExplicitObjectMemory, ImplicitObjectMemory, ImplicitPixelMemory
from detic_memory.modeling.memory_store import MemoryStore


def hand_state(memory, counts, features):
    """A state of 4 cells (keys 0..3) with view counts ``counts`` and feature sums ``features``; cell 3 has no
    feature row (seen, never an object)."""
    st = memory.init_state()
    rows = st.insert(torch.arange(4, dtype=torch.int64))
    st.counts[rows] = torch.tensor(counts, dtype=torch.int64)
    frows = st.ensure_feature_rows(rows[:3])
    st.features[frows] = torch.tensor(features, dtype=st.features.dtype)
    return st, frows


def test_decay_scales_views_and_sums_keeping_each_mean():
    mem = ImplicitObjectMemory(feature_dim=2)
    st, frows = hand_state(mem, [1, 4, 10, 3], [[2.0, 4.0], [8.0, 0.0], [10.0, -20.0]])
    mem.decay(st, 0.5)
    # V: 1 -> round(0.5) = 0 -> at least 1; 4 -> 2; 10 -> 5; 3 -> round(1.5) = 2
    assert st.counts[:4].tolist() == [1, 2, 5, 2]
    # M scaled by V_new / V: 1, 1/2, 1/2 (cell 3 has no feature row)
    assert st.features[frows].tolist() == [[2.0, 4.0], [4.0, 0.0], [5.0, -10.0]]
    # the means M / V are those before: (2, 4), (2, 0), (1, -2)
    torch.testing.assert_close(st.cell_values(normalise=True)[:3], torch.tensor([[2.0, 4.0], [2.0, 0.0], [1.0, -2.0]]))


def test_after_decay_a_new_view_weighs_more():
    # a cell seen 10 times with mean feature a = (1, 0); one new view writes F = (0, 1). Without decay the mean is
    # (10 a + F) / 11; after decay 0.2 (V 10 -> 2, M -> 2 a) it is (2 a + F) / 3.
    mem = ImplicitObjectMemory(feature_dim=2)
    for factor, expected in ((1.0, [10 / 11, 1 / 11]), (0.2, [2 / 3, 1 / 3])):
        st, frows = hand_state(mem, [10, 1, 1, 1], [[10.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
        mem.decay(st, factor)
        st.features[frows[0]] += torch.tensor([0.0, 1.0])  # the write of Eq. 6-7: M += F, V += 1
        st.counts[0] += 1
        torch.testing.assert_close(st.cell_values(normalise=True)[0], torch.tensor(expected))


def test_explicit_memory_decays_its_norms_with_m_and_keeps_labels():
    emb = torch.nn.functional.normalize(torch.tensor([[1.0, 0.0], [0.0, 1.0]]), dim=1)
    mem = ExplicitObjectMemory(class_embeddings=emb)
    st, frows = hand_state(mem, [4, 4, 4, 1], [[4.0, 0.0], [0.0, 8.0], [2.0, 2.0]])
    st.aux["norm"][frows] = st.features[frows].norm(dim=1)
    st.aux["label"][frows] = torch.tensor([0, 1, 0])
    mem.decay(st, 0.5)
    torch.testing.assert_close(st.aux["norm"][frows], st.features[frows].norm(dim=1))  # still |M|
    assert st.aux["label"][frows].tolist() == [0, 1, 0]


def test_decay_refuses_what_it_cannot_do(tmp_path):
    mem = ImplicitObjectMemory(feature_dim=2)
    st, _ = hand_state(mem, [1, 1, 1, 1], [[1.0, 0.0]] * 3)
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="decay factor must be in"):
            mem.decay(st, bad)
    pixel = ImplicitPixelMemory(pixel_dim=4, hidden_dim=4)
    with pytest.raises(ValueError, match="GRU hidden states"):
        pixel.decay(pixel.init_state(), 0.5)


def test_the_store_decays_only_the_streams_loaded_from_a_file(tmp_path):
    mem = ImplicitObjectMemory(feature_dim=2)
    store = MemoryStore(mem)
    st, _ = hand_state(mem, [8, 8, 8, 8], [[8.0, 0.0]] * 3)
    store.set("office", st)
    store.save(str(tmp_path / "visit1.pth"))
    later = MemoryStore(mem)
    other, _ = hand_state(mem, [6, 6, 6, 6], [[6.0, 0.0]] * 3)
    later.set("kitchen", other)
    loaded = later.load(str(tmp_path / "visit1.pth"))
    assert loaded == ["office"]
    later.decay(0.25, loaded)
    assert later.get("office").counts[:4].tolist() == [2, 2, 2, 2]
    assert later.get("kitchen").counts[:4].tolist() == [6, 6, 6, 6]
