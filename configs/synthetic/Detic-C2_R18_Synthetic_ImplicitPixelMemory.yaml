# The synthetic base detector fine-tuned with implicit pixel memory (the baseline of Eq. 13): lambda 20, a GRU
# (hidden 256, shared across cells) trained end to end, so its memory is written online during training
# (no precomputed memory): each batch's pixel features update their scene's memory after the loss.
#   python tools/train_net.py --config-file configs/synthetic/Detic-C2_R18_Synthetic_ImplicitPixelMemory.yaml
_BASE_: "Detic-C2_R18_Synthetic.yaml"
MODEL:
  WEIGHTS: "output/synthetic/base/model_final.pth"
  MEMORY:
    ENABLED: True
    TYPE: "implicit_pixel"
    WEIGHT: -1.0  # the paper's 20
    PIXEL_HIDDEN_DIM: 256
SOLVER:
  BASE_LR: 0.0001  # fine-tuning: base layers 1e-4, memory layers 1e-3 (the paper's ratio)
  MEMORY_LR_FACTOR: 10.0
  STEPS: (800,)
  MAX_ITER: 1000
  WARMUP_ITERS: 20
  CHECKPOINT_PERIOD: 250
TEST:
  EVAL_PERIOD: 250
OUTPUT_DIR: "output/synthetic/implicit_pixel"
