"""Samplers: whole episodes in order, test walks in order, whole scenes per worker."""
import itertools

import numpy as np
import pytest
from detectron2.data import build_detection_train_loader

from detic_memory.data.samplers import (
    EpisodeBatchSampler,
    EpisodeTrainingSampler,
    SceneStreamSampler,
    group_episodes,
    stream_plan,
)


def fake_dataset(scenes=3, episodes=3, frames=20, seed=0):
    dicts = [{"scene_id": f"sc{s}", "episode_id": e, "frame_index": f, "image_id": (s, e, f)}
             for s in range(scenes) for e in range(episodes) for f in range(frames)]
    order = np.random.default_rng(seed).permutation(len(dicts))  # stored in any order
    return [dicts[i] for i in order]


def _check_whole_episodes(ds, batch, E, F):
    assert len(batch) == E * F
    for k in range(E):
        chunk = [ds[i] for i in batch[k * F:(k + 1) * F]]
        assert len({(d["scene_id"], d["episode_id"]) for d in chunk}) == 1
        idx = [d["frame_index"] for d in chunk]
        assert idx == list(range(idx[0], idx[0] + F))


def test_training_batches_are_whole_episodes_in_order():
    ds = fake_dataset()
    s = EpisodeBatchSampler(ds, episodes_per_batch=2, frames_per_episode=20, seed=1, num_replicas=1, rank=0)
    batches = list(itertools.islice(iter(s), 9))  # 18 episodes = two passes over the 9
    for b in batches:
        _check_whole_episodes(ds, b, 2, 20)
        assert [ds[i]["frame_index"] for i in b[:20]] == list(range(20))
    eps = [(ds[b[k * 20]]["scene_id"], ds[b[k * 20]]["episode_id"]) for b in batches for k in range(2)]
    assert sorted(eps[:9]) == sorted(set(eps)) and len(set(eps)) == 9  # each pass uses every episode once
    # longer episodes give consecutive windows; shorter ones are left out
    long = fake_dataset(2, 2, 25) + [{"scene_id": "short", "episode_id": 0, "frame_index": f} for f in range(5)]
    s = EpisodeBatchSampler(long, 1, 20, seed=0, num_replicas=1, rank=0)
    for b in itertools.islice(iter(s), 10):
        _check_whole_episodes(long, b, 1, 20)
        assert long[b[0]]["scene_id"] != "short"


def test_detectron2_train_loader_with_episode_sampler():
    ds = fake_dataset(2, 2, 20)
    sampler = EpisodeTrainingSampler(ds, 2, 20, seed=0, num_replicas=1, rank=0)
    loader = build_detection_train_loader(ds, mapper=lambda d: d, sampler=sampler, total_batch_size=40,
                                          aspect_ratio_grouping=False, num_workers=0)
    for batch in itertools.islice(iter(loader), 3):
        _check_whole_episodes(batch, list(range(40)), 2, 20)


def test_test_walk_orders_scenes_episodes_frames():
    ds = fake_dataset(2, 3, 4)
    plan = stream_plan(ds, "scene")
    walked = [(ds[p.index]["scene_id"], ds[p.index]["episode_id"], ds[p.index]["frame_index"]) for p in plan]
    assert walked == [(f"sc{s}", e, f) for s in range(2) for e in range(3) for f in range(4)]
    assert [p.index for p in plan] == list(SceneStreamSampler(ds, "scene", 1, 0))
    assert [p.memory_reset for p in plan].count(True) == 2  # once per scene
    ep = stream_plan(ds, "episode")
    assert [p.index for p in ep] == [p.index for p in plan]
    assert [i for i, p in enumerate(ep) if p.memory_reset] == list(range(0, 24, 4))  # every episode
    x2 = stream_plan(ds, "scene_x2")
    assert len(x2) == 2 * len(plan)
    first = [(ds[p.index]["scene_id"], ds[p.index]["episode_id"], p.pass_index) for p in x2 if p.frame_index == 0]
    assert first[:6] == [("sc0", 0, 0), ("sc0", 1, 0), ("sc0", 2, 0), ("sc0", 0, 1), ("sc0", 1, 1), ("sc0", 2, 1)]
    assert [p.stream_step for p in x2 if p.frame_index == 0][:6] == [0, 1, 2, 3, 4, 5]
    assert sum(p.memory_reset for p in x2) == 2
    with pytest.raises(ValueError):
        stream_plan(ds, "forever")


def test_episode_ids_sort_numerically():
    ds = [{"scene_id": "a", "episode_id": str(e), "frame_index": 0} for e in (10, 2, 1)]
    assert list(group_episodes(ds)["a"]) == ["1", "2", "10"]


def test_two_workers_never_share_a_scene():
    ds = fake_dataset(5, 2, 20)
    for make in (lambda r: SceneStreamSampler(ds, "scene", 2, r),
                 lambda r: itertools.chain.from_iterable(
                     itertools.islice(iter(EpisodeBatchSampler(ds, 1, 20, seed=0, num_replicas=2, rank=r)), 12))):
        scenes = [{ds[i]["scene_id"] for i in make(r)} for r in (0, 1)]
        assert scenes[0] and scenes[1] and not scenes[0] & scenes[1]
        assert scenes[0] | scenes[1] == {f"sc{s}" for s in range(5)}
    frames = [len(SceneStreamSampler(ds, "scene", 2, r)) for r in (0, 1)]
    assert sum(frames) == len(ds)
    with pytest.raises(ValueError):
        SceneStreamSampler(fake_dataset(1, 2, 3), "scene", 2, 0)
