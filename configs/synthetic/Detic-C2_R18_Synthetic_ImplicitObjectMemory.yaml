# The synthetic base detector fine-tuned with implicit object memory (the paper's method, Eq. 4-9):
# lambda 5, tau_s 0.3, memory of the training scenes precomputed with the base detector (Section V.A).
#   python tools/precompute_memory.py --config-file configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
#   python tools/train_net.py --config-file configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
_BASE_: "Detic-C2_R18_Synthetic.yaml"
MODEL:
  # Memory from the config alone: Detectron2's own build_model (DefaultTrainer, any train_net.py) builds
  # the base meta-architecture (MEMORY.BASE_META_ARCHITECTURE) made embodied.
  META_ARCHITECTURE: "EmbodiedDetector"
  WEIGHTS: "output/synthetic/base/model_final.pth"
  MEMORY:
    BASE_META_ARCHITECTURE: "GeneralizedRCNN"
    TYPE: "implicit_object"
    WEIGHT: -1.0  # the paper's 5
    SCORE_THRESH: 0.3
    PRECOMPUTED_PATH: "output/synthetic/implicit_object/precomputed_memory.pth"
SOLVER:
  BASE_LR: 0.0001  # fine-tuning at the base run's final learning rate
  # The paper's 10x is for SGD, whose steps scale with the gradient. AdamW moves every weight by about lr per
  # step whatever its gradient, so at 10x the zero-initialised W_m grows within 150 steps to memory features as
  # large as the image features; on the demo's scenes that made results erratic (AP50 4.8-12.8 over 3 runs,
  # against 10.8-13.3 at 1x). Here W_m trains at the base rate.
  MEMORY_LR_FACTOR: 1.0
  STEPS: (800,)
  MAX_ITER: 1000
  WARMUP_ITERS: 20
  CHECKPOINT_PERIOD: 250
TEST:
  EVAL_PERIOD: 250
OUTPUT_DIR: "output/synthetic/implicit_object"
