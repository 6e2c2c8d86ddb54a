"""The op counter (embodied_bench/op_counts.py) and the memory's op budget: what its write and read dispatch per frame,
and the index arithmetic that replaced host reads, against the straightforward computations."""
import pytest
import torch

from detic_memory.memory import ImplicitObjectMemory, ObjectObservations
from detic_memory.memory.grid import counts_of, positions_of, to_device_together
from detic_memory.memory.observations import one_per_box, one_per_box_mask
from embodied_bench.cost.ops import WHOLE_SIZES, count_whole
from embodied_bench.op_counts import OpCounter
from embodied_bench.soak import lap_frames


def test_counter_classifies_views_allocations_syncs_and_host_ops():
    x = torch.randn(10)
    with OpCounter() as c:
        with c.stage("s"):
            x.view(2, 5)  # a view
            torch.empty(3, device=x.device)  # an allocation
            m = x > 0  # a kernel
            x[m]  # bool index: a sync
            m.nonzero()
            bool(m.any())  # _local_scalar_dense
            torch.bincount(torch.arange(4, device=x.device))
            torch.unique(x)
            x.tolist()  # a device tensor read on the host
            host = x.cpu()  # a copy to the host...
            (host + 1).tolist()  # ...whose ops and reads are the host's
            torch.tensor([1.0, 2.0]) * 2  # host data, host op
            torch.tensor([1.0], device=x.device)  # host data copied to the device
    s = c.summary("s")
    assert s["views"] >= 1 and s["allocations"] == 1 and s["host_ops"] >= 2
    assert s["syncs_by_name"] == {"index.Tensor": 1, "nonzero": 1, "_local_scalar_dense": 1, "bincount": 1,
                                  "_unique2": 1, "copy device->host (.tolist())": 1, "copy device->host (.cpu())": 1,
                                  "copy host->device (torch.tensor)": 1}
    assert "add.Tensor" not in s["kernels_by_name"] and "view" not in s["kernels_by_name"]


def test_counter_follows_host_tensors_to_the_device_and_wrapped_numbers():
    with OpCounter() as c:
        with c.stage("s"):
            host = torch.zeros(4)  # a host factory (no device named)
            host[1] = 0.5  # a Python number wrapped for the op: the host's op still
            torch.where(host > 0, host, 0.0)  # the same on the host
            moved = host.to(torch.device("cpu"))  # the upload; on the CPU the same tensor, on a GPU a copy
            moved * 2  # the device's op: a kernel
    s = c.summary("s")
    assert s["syncs_by_name"] == {"copy host->device (.to)": 1}
    assert s["kernels_by_name"] == {"mul.Tensor": 1}, s["kernels_by_name"]
    assert s["host_ops"] >= 3


def test_index_arithmetic_equals_the_masked_computations():
    g = torch.Generator().manual_seed(0)
    for n in (0, 1, 7, 200):
        mask = torch.rand(n, generator=g) < 0.4
        assert torch.equal(positions_of(mask, int(mask.sum())), mask.nonzero().squeeze(1))
        index = torch.randint(0, 30, (n,), generator=g, dtype=torch.int32)
        assert torch.equal(counts_of(index, 31), torch.bincount(index, minlength=31))
    for trial in range(20):  # repeated boxes, tied scores
        n = 12
        boxes = torch.randint(0, 4, (n, 1), generator=g).float().expand(n, 4) * torch.tensor([1.0, 1, 2, 2])
        scores = torch.randint(0, 3, (n,), generator=g).float() / 2
        obs = ObjectObservations(torch.randn(n, 4, generator=g), scores, boxes=boxes.contiguous())
        kept = torch.rand(n, generator=g) < 0.7
        reference = torch.zeros(n, dtype=torch.bool)
        reference[one_per_box(obs, kept.nonzero().squeeze(1))] = True
        assert torch.equal(one_per_box_mask(obs, kept), reference)


def _frame_and_detections(k, n=50, masks=True):
    rgb, depth, K, pose = lap_frames(20)[k]
    H, W = depth.shape
    g = torch.Generator().manual_seed(k)
    x0 = torch.randint(0, W - 20, (n,), generator=g).float()
    y0 = torch.randint(0, H - 20, (n,), generator=g).float()
    boxes = torch.stack([x0, y0, x0 + torch.randint(5, 20, (n,), generator=g), y0 + torch.randint(5, 20, (n,),
                                                                                                generator=g)], 1)
    m = None
    if masks:
        u, v = torch.arange(W) + 0.5, torch.arange(H) + 0.5
        m = ((u[None, None, :] >= boxes[:, 0, None, None]) & (u[None, None, :] <= boxes[:, 2, None, None])
             & (v[None, :, None] >= boxes[:, 1, None, None]) & (v[None, :, None] <= boxes[:, 3, None, None]))
    obs = ObjectObservations(torch.randn(n, 64, generator=g), torch.rand(n, generator=g), masks=m, boxes=boxes)
    return (torch.from_numpy(depth)[None], torch.from_numpy(K).float()[None], torch.from_numpy(pose).float()[None],
            obs)


def _count_frame(masks, box_write="auto"):
    """One frame's read and write counted as the predictor runs them: the camera's constants made on the host and
    sent to the device with the depth in one copy (outside the count, as the model does before the forward pass)."""
    memory = ImplicitObjectMemory(feature_dim=64, score_thresh=0.0, box_write=box_write)
    state = memory.init_state()
    for k in range(3):  # a memory already written
        depth, K, pose, obs = _frame_and_detections(k, masks=masks)
        memory.write([state], depth, K, pose, [obs])
    depth, K, pose, obs = _frame_and_detections(3, masks=masks)
    sizes = [(15, 20), (8, 10), (4, 5), (2, 3), (1, 2)]  # the P3-P7 maps of a 160x120 frame
    weight = torch.randn(32, 64)
    memory.read_projected([state], depth, K, pose, sizes, weight)  # the sizes' constants, made once
    image = tuple(depth.shape[-2:])
    with OpCounter() as c:
        host_depth, host_K, host_pose = depth.cpu(), K.cpu(), pose.cpu()  # where a frame arrives
        read = memory.grid.camera_constants(host_K, host_pose, image, memory.max_depth, sizes=sizes)
        write = memory.grid.camera_constants(host_K, host_pose, image, memory.max_depth, size=image)
        with c.stage("upload"):
            moved = to_device_together([host_depth, *read.device_tensors(), *write.device_tensors()], depth.device)
        n = len(read.device_tensors())
        read, write = read.with_device_tensors(moved[1:1 + n]), write.with_device_tensors(moved[1 + n:])
        with c.stage("read"):
            memory.read_projected([state], moved[0], host_K, host_pose, sizes, weight, camera=read)
        with c.stage("write"):
            memory.write([state], moved[0], host_K, host_pose, [obs], camera=write)
    return c.summary("read"), c.summary("write"), c.summary("upload")


def test_the_read_reads_the_host_once_and_the_mask_write_little():
    read, write, upload = _count_frame(masks=True)
    # the frame's upload: one copy of the depth and the camera's constants, no kernel
    assert upload["syncs_by_name"] == {"copy host->device (.to)": 1} and upload["kernels"] == 0
    # the read's one host read: how many cells hold a feature row (W_m is applied once per such cell)
    assert read["syncs_by_name"] == {"copy device->host (.tolist())": 1}
    # the write's: the frame's cells with the kept detections, the new cells, the hit cells; the window's bounds
    # come from the host's rays
    assert write["syncs"] == 3, write["syncs_by_name"]
    _, box_write, _ = _count_frame(masks=False)
    # the box-only write's per-(object, cell) counting on CPU (box_write.py's grid) sizes its tables on the host
    assert box_write["syncs"] <= 16, box_write["syncs_by_name"]


def test_the_box_write_on_cuda_reads_the_host_as_the_mask_write_does():
    # the dense counting the box write runs on CUDA (box_write.algorithm) reads nothing from the host
    _, box_write, _ = _count_frame(masks=False, box_write="dense")
    _, mask_write, _ = _count_frame(masks=True)
    assert box_write["syncs_by_name"] == mask_write["syncs_by_name"], (box_write, mask_write)


def _check_whole(row, detections):
    whole = row["whole"]
    assert row["detections"] >= detections  # every detection written: the write's work is there to count
    assert whole["kernels"] <= 250, whole["kernels_by_name"]
    assert whole["syncs"] <= 8, whole["syncs_by_name"]
    # the one upload of the frame, and the memory's own host reads (its tables' sizes) among them
    assert whole["syncs_by_name"].get("copy host->device (.to)") == 1, whole["syncs_by_name"]
    assert "nonzero" not in whole["syncs_by_name"] and "repeat_interleave.Tensor" not in whole["syncs_by_name"]


def test_what_the_memory_adds_to_a_frame_whole_within_the_budget_at_160x120():
    # tools/benchmark_memory.py --ops: EmbodiedPredictor less BasePredictor with the same weights, the synthetic R18
    # detector at 160x120, 50 detections a frame, all written, the box write CUDA runs
    _check_whole(count_whole(*WHOLE_SIZES[0], frames=1, warmup=2, box_write="dense"), 40)


@pytest.mark.slow
def test_what_the_memory_adds_to_a_frame_whole_within_the_budget_at_640x480():
    # the paper's R50 detector at 640x480, 100 detections a frame (scored object embeddings)
    _check_whole(count_whole(*WHOLE_SIZES[1], frames=1, warmup=1, box_write="dense"), 90)


def test_the_dense_box_write_at_640x480_with_100_boxes_within_64_mib():
    # CUDA's box write alone on 100 distinct boxes of 20-320 x 20-270 pixels: in chunks within
    # MODEL.MEMORY.BOX_WRITE_MAX_MIB (64), 16 kernels and 8 a chunk
    from embodied_bench.cost.ops import dense_box_write_peak

    gpu = dense_box_write_peak(as_on="cuda")  # a GPU's chunks, traced on the CPU
    assert gpu["chunks"] == 3 and gpu["boxes_per_chunk"] == 34, gpu
    assert gpu["kernels"] == 16 + 8 * 3 and gpu["syncs"] == 1  # its own read of the bound a write reads with the cells
    # what a GPU holds: the trace less kthvalue's CPU copies (CUDA's kthvalue selects in place)
    assert 3 * 34 * 307_200 * 4 / 3 < gpu["peak_bytes_without_selection_copies"] <= 64 * 2 ** 20, gpu
    cpu = dense_box_write_peak()  # the CPU's own chunks, kthvalue's copies counted
    assert cpu["chunks"] > gpu["chunks"] and cpu["peak_bytes"] <= 64 * 2 ** 20, cpu
