"""What spatial memory costs a user, end to end: the paper's detector through ``EmbodiedPredictor`` with memory
against the same detector, same weights, through Detectron2's ``DefaultPredictor`` without it.

    python tools/benchmark_memory.py [--frames 10] [--device cpu|cuda] [--quick]
    python tools/benchmark_memory.py --soak 10000 [--json docs/results/soak.json]   # a long run's memory and time
    python tools/benchmark_memory.py --batch 4 [--frames 10]   # a batch of 4 streams against 4 single calls
    python tools/benchmark_memory.py --ops [--json docs/results/ops.json]   # kernels and syncs a GPU would see

The detector is the paper's (``configs/Detic-C2_R50_FPN_MP3D15*.yaml``: CenterNet2 R50-FPN P3-P7, zero-shot cascade
heads, d2 = 512) at 640x480, 30 detections a frame, all of them written (tau_s 0 here: a trained detector writes its
confident detections, and 30 is the benchmark's budget). Its weights are random with GroupNorm in the ResNet and the
FPN (FrozenBN's identity statistics let random activations grow without bound through 50 layers); W_m is
zero-initialised, so both arms detect the same boxes and do the same work after the backbone.

Frames are a synthetic indoor walk (floor 1 m below the camera, walls 2.5-7 m away, 0.25 m between frames). The
memory arm's stream starts from a memory written along 10 m or 200 m of path; base and memory frames are
interleaved in one run (the machine may be shared; the base first on even frames and last on odd ones) and each
figure is a median over ``--frames`` frames. A ratio is the median of the per-frame ratios (each frame's arms timed
one after the other); the ratio of the two arms' medians is printed and recorded beside it.

Sections (skip with --quick: only the first):
1. the implicit object memory, box path (the headline ratio) and mask path (``MODEL.MASK_ON True``), with the time
   split per stage: the memory read, the object embeddings z_o, the write, and the rest (geometry checks, depth
   resize and padding);
2. every memory type (explicit object, implicit pixel, MAMBA and MAMBA pixel-only with full banks) on the box path,
   with each one's storage;
3. the per-frame time at 200 m of path over that at 10 m, and the storage per 100 m^2 observed (fp32, fp16);
4. one training step with memory (precomputed memory read, W_m trained) over one without, and the
   precomputation's throughput (frames/s of detection + write, nothing read).

``--batch N`` instead times ``EmbodiedPredictor.batch`` of N frames (N streams, one frame each) against N single
calls of the same frames on a second predictor with the same weights and memories (``--frames`` repeats after 2
warm-up ones, the two arms' order alternating), and checks that both give the same detections.

``--ops`` instead counts, on CPU, the ATen ops dispatched per frame (:mod:`embodied_bench.op_counts`): the
kernel-launching ones and those that force a host-device synchronisation on CUDA, by name. First what the memory adds
to a frame, whole (an ``EmbodiedPredictor`` call less a ``BasePredictor`` call with the same weights): the synthetic
R18 detector at 160x120 with 50 detections and the paper's R50 detector at 640x480 with 100, all written, each with
the box write CUDA runs (``dense``) and the one CPU runs (``grid``); with the dense box write's peak memory at
640x480. Then the memory's stages (read, z_o, write) and the base detector, for the box path and the mask path of the
synthetic detector at 160x120 (``docs/results/ops.json``, rendered in ``docs/results.md``).

``--json FILE`` also writes every figure to a file (``docs/results/cost.json``: the ``cost`` experiment, rendered in
``docs/results.md``). The last line is ``memory_overhead_ratio=<end-to-end time with memory / without, implicit
object memory, box path, 640x480, 200 m map>``.
"""
from .main import main

__all__ = ["main"]
