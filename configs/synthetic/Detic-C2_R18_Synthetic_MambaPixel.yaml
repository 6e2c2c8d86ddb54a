# The synthetic base detector fine-tuned with the pixel-only MAMBA baseline (the paper's "MAMBA Pixel only", Table 2):
# a pixel bank per FPN level, 16-head attention over 2 000 sampled entries enhancing the pixels before the proposal
# generator; no instance bank. The banks fill online during training (each batch's ground-truth box pixels, after
# the loss); no precomputed memory, no geometry.
#   python tools/train_net.py --config-file configs/synthetic/Detic-C2_R18_Synthetic_MambaPixel.yaml
_BASE_: "Detic-C2_R18_Synthetic.yaml"
MODEL:
  META_ARCHITECTURE: "EmbodiedDetector"
  WEIGHTS: "output/synthetic/base/model_final.pth"
  MEMORY:
    BASE_META_ARCHITECTURE: "GeneralizedRCNN"
    TYPE: "mamba_pixel"
    WEIGHT: -1.0  # 1: the attention's residual as is
SOLVER:
  BASE_LR: 0.0001
  MEMORY_LR_FACTOR: 1.0  # as the other synthetic memory configs (AdamW)
  STEPS: (800,)
  MAX_ITER: 1000
  WARMUP_ITERS: 20
  CHECKPOINT_PERIOD: 250
TEST:
  EVAL_PERIOD: 250
OUTPUT_DIR: "output/synthetic/mamba_pixel"
