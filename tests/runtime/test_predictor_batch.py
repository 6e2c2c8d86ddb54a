"""EmbodiedPredictor.batch: several streams' frames in one forward pass give, bit for bit on CPU, the detections and
memories of the same frames called one at a time; frames of one stream in a batch read the memory as it was before
the batch and write it in list order; a frame at fault is named and changes nothing; the lock covers batches."""
import threading

import numpy as np
import pytest
import torch

from helpers import random_frame as frame
from helpers import synthetic_predictor as predictor

FIELDS = ("pred_boxes", "scores", "pred_classes", "pred_embeddings")


def outputs(instances):
    return {f: (getattr(instances, f).tensor if f == "pred_boxes" else getattr(instances, f)).clone() for f in FIELDS}


def memories(p):
    """Every stream's state as tensors (the MAMBA banks' entries, the spatial memories' tables)."""
    out = {}
    for sid in p.memory_store.stream_ids:
        state = p.memory_store.get(sid).state_dict()
        flat = {}
        for key, value in state.items():
            if torch.is_tensor(value):
                flat[key] = value.clone()
            elif isinstance(value, dict):
                flat.update({f"{key}.{k}": v.clone() for k, v in value.items() if torch.is_tensor(v)})
        out[sid] = flat
    return out


def assert_same_detections(got, want):
    """Boxes, classes and z_o bit for bit; scores to 2 ulp: PyTorch's CPU sigmoid (the zero-shot heads' scores) gives
    an element in the vectorised part of a tensor and one in its scalar tail results that may differ in the last bit,
    and where a score falls depends on the other frames' detections before it in the batch."""
    g, w = outputs(got), outputs(want)
    for name in ("pred_boxes", "pred_classes", "pred_embeddings"):
        assert torch.equal(g[name], w[name]), name
    torch.testing.assert_close(g["scores"], w["scores"], rtol=2.4e-7, atol=0)


@pytest.fixture(autouse=True)
def batch_invariant_convolutions():
    """PyTorch's own CPU convolution (oneDNN's off) computes each image of a batch as it computes it alone; oneDNN's
    blocks its sums by batch size (see test_with_onednn_convolutions_a_batch_is_close_and_sees_the_same_cells)."""
    with torch.backends.mkldnn.flags(enabled=False):
        yield


def assert_same(got, want):
    assert sorted(got) == sorted(want)
    for key in want:
        for name in want[key]:
            assert torch.equal(got[key][name], want[key][name]), (key, name)


@pytest.mark.slow
@pytest.mark.parametrize("memory_type", ["implicit_object", "explicit_object", "implicit_pixel"])
def test_a_batch_of_streams_is_bit_for_bit_the_single_calls(memory_type):
    """4 streams, 3 rounds: one batch a round against the same frames called one by one in the same order."""
    batched, single = predictor(memory_type), predictor(memory_type)
    for k in range(3):
        frames = [frame(s, k) for s in range(4)]
        got = batched.batch(frames)
        want = [single(**f) for f in frames]
        assert len(got) == 4
        for g, w in zip(got, want):
            assert g.image_size == w.image_size == (48, 64)
            assert_same_detections(g, w)
    assert sum(len(w) for w in want) > 0
    got, want = memories(batched), memories(single)
    assert_same(got, want)
    assert sorted(want) == [f"robot{s}" for s in range(4)] and all(want[s]["features"].numel() for s in want)
    assert batched._frame_index == single._frame_index == {f"robot{s}": 3 for s in range(4)}


@pytest.mark.slow
def test_with_onednn_convolutions_a_batch_is_close_and_sees_the_same_cells():
    """oneDNN's convolutions (PyTorch's default on CPU) block their float32 sums by batch size, so the features differ
    from a single frame's in the last bits (about 1e-7 relative a layer, some 30 layers; measured here: boxes 0.01
    pixel, scores 2e-6 relative, z_o 4e-4 relative at worst per element, M / V 2e-6 relative L2). Bounds: boxes
    within 0.05 pixel, scores within 1e-4, z_o within 1e-3 and the memory's M / V within 1e-4 (relative L2). Which
    cells a frame sees and their view counts come from its depth and pose alone: equal."""
    with torch.backends.mkldnn.flags(enabled=True):
        batched, single = predictor("implicit_object"), predictor("implicit_object")
        for k in range(2):
            frames = [frame(s, k) for s in range(4)]
            for g, w in zip(batched.batch(frames), [single(**f) for f in frames]):
                assert torch.equal(g.pred_classes, w.pred_classes)
                assert (g.pred_boxes.tensor - w.pred_boxes.tensor).abs().max() <= 0.05
                assert (g.scores - w.scores).abs().max() <= 1e-4
                assert (g.pred_embeddings - w.pred_embeddings).norm() <= 1e-3 * w.pred_embeddings.norm()
    for sid in single.memory_store.stream_ids:
        a, b = single.memory_store.get(sid), batched.memory_store.get(sid)
        n = a.num_cells
        for name in ("keys", "counts", "feature_index", "last_seen"):
            assert torch.equal(getattr(a, name)[:n], getattr(b, name)[: b.num_cells]), name
        m, m_want = b.cell_values(), a.cell_values()
        assert (m - m_want).norm() <= 1e-4 * m_want.norm()


def test_the_memory_a_batch_writes_is_the_single_frame_writes_of_its_detections():
    """Whatever the kernels: each frame of a batch writes its stream's memory exactly as the same detections written
    one frame at a time (oneDNN on: the detections themselves may differ from a single call's in the last bits)."""
    with torch.backends.mkldnn.flags(enabled=True):
        batched, replay = predictor(), predictor()
        written = []
        original = batched.model.detections_to_write

        def spy(context, batched_inputs, outputs):
            detections, mask_outputs = original(context, batched_inputs, outputs)
            written.extend(detections)
            return detections, mask_outputs

        batched.model.detections_to_write = spy
        frames = [frame(s, k) for k in range(2) for s in range(3)]
        batched.batch(frames[:3])
        batched.batch(frames[3:])
        model = replay.model
        with torch.no_grad():
            for f, detections in zip(frames, written):
                context = model._memory_context([replay._model_input(**f)])
                model.memory_writer.write(model.memory, context, [detections])
    assert len(written) == 6 and all(len(d) for d in written)
    assert_same(memories(batched), memories(replay))


@pytest.mark.slow
@pytest.mark.parametrize("memory_type", ["mamba", "mamba_pixel"])
def test_mamba_batches_equal_the_single_calls_when_no_draw_is_random(memory_type):
    """MAMBA draws its reads' and writes' random samples from one generator for all streams, in the order the model
    runs: a batch draws every frame's reads before the writes, calls one by one alternate. With every bank entry read
    (READ_KEYS above the bank's size) and every box pixel written (PIXELS_PER_BOX above a box's pixels) nothing is
    drawn, and a batch is the single calls bit for bit."""
    opts = ("MODEL.MEMORY.MAMBA.READ_KEYS", "100000", "MODEL.MEMORY.MAMBA.PIXELS_PER_BOX", "100000")
    batched, single = predictor(memory_type, *opts), predictor(memory_type, *opts)
    for k in range(2):
        frames = [frame(s, k) for s in range(3)]
        got = batched.batch(frames)
        want = [single(**f) for f in frames]
        for g, w in zip(got, want):
            assert_same_detections(g, w)
    assert_same(memories(batched), memories(single))
    assert all(v.numel() for m in memories(single).values() for v in m.values())


def test_frames_of_one_stream_in_a_batch_read_the_memory_before_the_batch_and_write_in_order():
    first, second = frame(0, 0), frame(0, 1)
    warm = frame(0, 2)
    batched, reference = predictor(), predictor()
    for p in (batched, reference):
        p(**warm)  # the stream holds a memory before the batch
    before = reference.memory_store.get("robot0").clone()
    got = batched.batch([first, second])
    # each frame's detections: what a call gives on the memory as it was before the batch
    for f, g in zip((first, second), got):
        reference.memory_store.set("robot0", before.clone())
        assert_same_detections(g, reference(**f))
    # not what the second frame gives after the first one's write
    reference.memory_store.set("robot0", before.clone())
    reference(**first)
    assert not torch.equal(reference(**second).scores, got[1].scores)
    # the writes in list order: with W_m zero the read changes nothing, and the batch's memory is the calls' one
    batched, reference = predictor("implicit_object", "MODEL.MEMORY.PROJ_INIT", "zeros"), predictor(
        "implicit_object", "MODEL.MEMORY.PROJ_INIT", "zeros")
    for p in (batched, reference):
        p(**warm)
    got = batched.batch([first, second])
    want = [reference(**first), reference(**second)]
    for g, w in zip(got, want):
        assert_same_detections(g, w)
    assert_same(memories(batched), memories(reference))
    assert batched._frame_index["robot0"] == 3


def test_a_frame_at_fault_is_named_and_changes_nothing():
    p = predictor()
    p(**frame(0, 0))
    before, indices = memories(p), dict(p._frame_index)
    bad_depth = dict(frame(1, 0), depth=np.ones((10, 10), np.float32))
    with pytest.raises(ValueError, match=r"frames\[1\]: depth has shape"):
        p.batch([frame(0, 1), bad_depth])
    with pytest.raises(ValueError, match=r"batched_inputs\[1\].*'pose' is not rigid"):
        p.batch([frame(0, 1), dict(frame(1, 0), pose=2 * np.eye(4))])
    with pytest.raises(KeyError, match=r"frames\[0\]: unknown keys \['image'\]"):
        p.batch([dict(frame(0, 1), image=None)])
    with pytest.raises(KeyError, match=r"frames\[0\]: missing \['pose'\]"):
        p.batch([{k: v for k, v in frame(0, 1).items() if k != "pose"}])
    with pytest.raises(TypeError, match="list of frames"):
        p.batch(frame(0, 1))
    assert_same(memories(p), before)
    assert p.batch([]) == []
    # a frame at fault in the model's own checks comes after the frames were numbered; the memory is unchanged
    assert p._frame_index["robot0"] == indices["robot0"] + 1


def test_frames_of_different_sizes_run_in_one_batch_at_their_own_resolution():
    p = predictor()
    small = frame(1, 0, size=(36, 48))
    got = p.batch([frame(0, 0), small])
    assert got[0].image_size == (48, 64) and got[1].image_size == (36, 48)
    assert all(torch.isfinite(g.pred_boxes.tensor).all() for g in got)
    assert sorted(p.memory_store.stream_ids) == ["robot0", "robot1"]


@pytest.mark.slow
def test_batches_and_calls_from_several_threads_are_serialised():
    threaded, errors, results = predictor(), [], {}
    start = threading.Barrier(3)

    def batches(streams):
        try:
            start.wait()
            for k in range(2):
                for s, out in zip(streams, threaded.batch([frame(s, k) for s in streams])):
                    results[s, k] = out
        except Exception as e:  # reported by the main thread
            errors.append(e)

    def calls(stream):
        try:
            start.wait()
            for k in range(2):
                results[stream, k] = threaded(**frame(stream, k))
        except Exception as e:
            errors.append(e)

    workers = [threading.Thread(target=batches, args=([0, 1],)), threading.Thread(target=batches, args=([2, 3],)),
               threading.Thread(target=calls, args=(4,))]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert not errors, errors
    sequential = predictor()
    want = {(s, k): sequential(**frame(s, k)) for s in range(5) for k in range(2)}
    assert sorted(results) == sorted(want)
    for key in want:
        assert_same_detections(results[key], want[key])
    assert_same(memories(threaded), memories(sequential))
