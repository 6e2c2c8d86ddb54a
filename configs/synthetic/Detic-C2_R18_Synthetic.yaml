# CPU-sized DETIC-style base detector for the embedded synthetic benchmark (used by `make demo` and the tests):
# the paper's architecture (CenterNet2, zero-shot CLIP classifier over the 15 classes, Eq. 2-3) on a
# ResNet-18 FPN trained from scratch (no pretrained weights can be downloaded here: GroupNorm, and AdamW, which
# learns from scratch in far fewer steps than the paper's SGD fine-tuning), small heads and 160x120 frames.
# One training step (2 episodes x 2 frames) takes about 0.5 s on 2 CPU cores; about 500 steps reach a
# validation AP50 around 10 on the synthetic scenes.
#   python tools/train_net.py --config-file configs/synthetic/Detic-C2_R18_Synthetic.yaml
_BASE_: "../Detic-C2_R50_FPN_MP3D15.yaml"
VERSION: 2
MODEL:
  DEVICE: "cpu"  # set MODEL.DEVICE cuda on a GPU
  BACKBONE:
    FREEZE_AT: 0
  RESNETS:
    DEPTH: 18
    RES2_OUT_CHANNELS: 64
    NORM: "GN"
  FPN:
    OUT_CHANNELS: 128
    NORM: "GN"
  ROI_HEADS:
    BATCH_SIZE_PER_IMAGE: 64
  ROI_BOX_HEAD:
    FC_DIM: 256
    # One sample per ROIAlign bin: at 160x120 every box pools from P3 with < 2 feature pixels per bin, and
    # torchvision's CPU ROIAlign backward is a third of a training step with the adaptive default (0).
    POOLER_SAMPLING_RATIO: 1
  CENTERNET:
    PRE_NMS_TOPK_TRAIN: 256
    POST_NMS_TOPK_TRAIN: 128
    PRE_NMS_TOPK_TEST: 256
    POST_NMS_TOPK_TEST: 64
  MEMORY:
    # z_o of a detection re-pooled from its final box (the default "scored" takes the feature its proposal was
    # scored on, with no second ROI pass): every result in docs/results was measured this way, and reruns reuse
    # its cached trainings and memories. Memory off (this file) it changes nothing.
    OBJECT_EMBEDDING: "final_box"
DATASETS:
  TRAIN: ("embodied_synthetic_train",)
  TEST: ("embodied_synthetic_val",)
DATALOADER:
  EPISODES_PER_BATCH: 2
  FRAMES_PER_EPISODE: 2
  NUM_WORKERS: 0
INPUT:
  MIN_SIZE_TRAIN: (120,)
  MAX_SIZE_TRAIN: 160
  MIN_SIZE_TEST: 120
  MAX_SIZE_TEST: 160
SOLVER:
  IMS_PER_BATCH: 4  # informational: batches are DATALOADER.EPISODES_PER_BATCH x FRAMES_PER_EPISODE frames
  OPTIMIZER: "ADAMW"
  BASE_LR: 0.001
  WEIGHT_DECAY: 0.0001
  STEPS: (1600,)
  MAX_ITER: 2000
  WARMUP_ITERS: 50
  WARMUP_FACTOR: 0.001
  CHECKPOINT_PERIOD: 250
TEST:
  EVAL_PERIOD: 250
  DETECTIONS_PER_IMAGE: 50
OUTPUT_DIR: "output/synthetic/base"
