"""MAMBA's banks and attention (detic_memory/memory/mamba.py), checked by hand."""
import math

import pytest
import torch

from detic_memory.memory.mamba import FeatureBank, MambaMemory, MambaState, MemoryAttention


def identity_attention(dim, heads):
    att = MemoryAttention(dim, heads)
    with torch.no_grad():
        for lin in (att.query, att.key):
            lin.weight.copy_(torch.eye(dim))
            lin.bias.zero_()
        d = dim // heads
        att.out.weight.copy_(torch.eye(d).repeat(heads, 1)[:, :, None])  # each group: the identity
        att.out.bias.zero_()
    return att


def test_attention_by_hand_one_head():
    att = identity_attention(2, 1)
    x, m = torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    # scores x.m / sqrt(2) = (0.7071, 0); softmax; values the raw entries; x + that
    p = math.exp(1 / math.sqrt(2)) / (math.exp(1 / math.sqrt(2)) + 1)
    torch.testing.assert_close(att(x, m), torch.tensor([[1.0 + p, 1.0 - p]]))


def test_attention_by_hand_two_heads_are_separate_channel_groups():
    att = identity_attention(4, 2)
    x = torch.tensor([[1.0, 0.0, 0.0, 2.0]])
    m = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    # head 1 (channels 0-1): scores (1, 0)/sqrt(2); head 2 (channels 2-3): scores (0, 2)/sqrt(2)
    p1 = math.exp(1 / math.sqrt(2)) / (math.exp(1 / math.sqrt(2)) + 1)
    p2 = math.exp(2 / math.sqrt(2)) / (1 + math.exp(2 / math.sqrt(2)))
    expected = torch.tensor([[1.0 + p1, 0.0, 0.0, 2.0 + p2]])
    torch.testing.assert_close(att(x, m), expected)


def test_new_attention_is_the_identity_and_empty_memory_changes_nothing():
    att = MemoryAttention(32, 16)
    x, m = torch.randn(5, 32), torch.randn(7, 32)
    assert torch.equal(att(x, m), x)  # the output projection starts at zero
    assert torch.equal(identity_attention(4, 2)(x[:, :4], torch.zeros(0, 4)), x[:, :4])
    with pytest.raises(ValueError, match="do not split into 16 heads"):
        MemoryAttention(40, 16)


def test_bank_limits_and_replacement():
    g = torch.Generator().manual_seed(0)
    bank = FeatureBank(1, capacity=5)
    bank.append(torch.tensor([[1.0], [2.0], [3.0]]), g)
    assert bank.entries.flatten().tolist() == [1.0, 2.0, 3.0]
    bank.append(torch.tensor([[4.0], [5.0], [6.0], [7.0]]), g)
    held = sorted(bank.entries.flatten().tolist())
    # 4, 5 fill the room; 6, 7 replace two of the three old entries: all new ones kept, one old one left
    assert len(bank) == 5 and {4.0, 5.0, 6.0, 7.0} <= set(held) and len(set(held) & {1.0, 2.0, 3.0}) == 1
    fresh = FeatureBank(1, capacity=5)
    fresh.append(torch.arange(7.0)[:, None], g)  # more than the capacity at once: 5 distinct of them
    assert len(fresh) == 5 and len(set(fresh.entries.flatten().tolist())) == 5
    with pytest.raises(ValueError, match=r"bank entries must be \(m, 1\)"):
        fresh.append(torch.zeros(2, 3), g)


def test_sampling_is_reproducible_under_a_seed_and_distinct():
    def sample(seed):
        memory = MambaMemory({"p3": 4}, heads=1, read_keys=10, seed=seed)
        state = memory.init_state()
        state.banks["p3"].append(torch.arange(200.0).view(50, 4), memory.generator)
        return state.banks["p3"].sample(10, memory.generator)

    a, b, c = sample(3), sample(3), sample(4)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert len({tuple(r.tolist()) for r in a}) == 10  # distinct entries
    bank = FeatureBank(4)
    bank.append(torch.ones(3, 4), torch.Generator())
    assert bank.sample(10, torch.Generator()).shape == (3, 4)  # fewer than asked: all


def test_box_pixels_by_hand():
    memory = MambaMemory({"p3": 1}, heads=1, pixels_per_box=100, seed=0)
    # stride 8: the box [8, 8, 24, 16) covers feature columns 1, 2 and row 1 of a 6 x 10 map
    box, pixel = memory.box_pixels(torch.tensor([[8.0, 8.0, 24.0, 16.0]]), 8, (6, 10))
    assert box.tolist() == [0, 0] and pixel.tolist() == [11, 12]
    # a box beyond the map is clipped to it (and keeps at least one pixel)
    box, pixel = memory.box_pixels(torch.tensor([[70.0, 40.0, 500.0, 500.0]]), 8, (6, 10))
    assert pixel.tolist() == [5 * 10 + 8, 5 * 10 + 9]
    # a large box: up to 100 distinct pixels, all inside it
    box, pixel = memory.box_pixels(torch.tensor([[0.0, 0.0, 640.0, 480.0], [0.0, 0.0, 16.0, 16.0]]), 8, (60, 80))
    big = pixel[box == 0]
    assert 60 <= big.numel() <= 100 and big.unique().numel() == big.numel()
    assert pixel[box == 1].tolist() == [0, 1, 80, 81]


def test_writes_keep_the_scores_and_top_proposals_the_paper_says():
    memory = MambaMemory({"p3": 2}, instance_dim=3, heads=1, top_proposals=75, seed=0)
    state = memory.init_state()
    features = torch.arange(2 * 4 * 4, dtype=torch.float32).view(2, 4, 4)
    boxes = torch.tensor([[0.0, 0.0, 8.0, 8.0], [8.0, 8.0, 16.0, 16.0]])
    memory.write_pixels(state, "p3", features, 8, boxes, torch.tensor([0.19, 0.2]))  # only the second (>= 0.2)
    torch.testing.assert_close(state.banks["p3"].entries, features[:, 1, 1][None])
    scores = torch.rand(100, generator=torch.Generator().manual_seed(1))
    inst = torch.arange(300.0).view(100, 3)
    memory.write_instances(state, inst, scores)
    top = torch.sort(torch.argsort(scores, descending=True)[:75]).values
    got = torch.sort(state.banks["instance"].entries[:, 0] / 3).values.long()
    assert torch.equal(got, top)


def test_state_round_trip_and_refusals():
    memory = MambaMemory({"p3": 2, "p4": 2}, instance_dim=3, heads=1, capacity=10)
    state = memory.init_state()
    state.banks["p4"].append(torch.ones(4, 2), memory.generator)
    back = memory.init_state().load_state_dict(state.state_dict())
    assert len(back.banks["p4"]) == 4 and len(back.banks["p3"]) == 0 and back.kind == "mamba"
    pixel_only = MambaMemory({"p3": 2, "p4": 2}, heads=1)
    with pytest.raises(ValueError, match="a 'mamba' state cannot be loaded into a 'mamba_pixel' memory"):
        pixel_only.init_state().load_state_dict(state.state_dict())
    sd = state.state_dict()
    sd["bank.p4"] = torch.ones(11, 2)
    with pytest.raises(ValueError, match="holds 11 entries, above its capacity 10"):
        memory.init_state().load_state_dict(sd)
    with pytest.raises(ValueError, match="DECAY"):
        memory.decay(state, 0.5)
    assert isinstance(state.to("cpu"), MambaState) and len(state.clone().banks["p4"]) == 4
