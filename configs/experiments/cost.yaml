description: >
  What each memory costs (the paper's cost comparison): the paper's detector (CenterNet2 R50-FPN, zero-shot heads,
  d2 = 512) at 640x480 with 30 detections a frame, through EmbodiedPredictor with each memory type against the same
  weights without memory, frames interleaved in one run; the time per stage, the storage per area observed, the
  growth with the map, a training step and the precomputation's throughput (tools/benchmark_memory.py).
kind: benchmark
frames: 30  # medians of 30 frames: single frames vary by up to +-20 % on a shared machine
