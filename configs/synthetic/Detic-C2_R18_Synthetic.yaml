# CPU-sized DETIC-style base detector for the embedded synthetic benchmark (used by `make demo` and the tests):
# the paper's architecture (CenterNet2, zero-shot CLIP classifier over the 15 classes, Eq. 2-3) on a
# ResNet-18 FPN trained from scratch (GroupNorm: no pretrained weights can be downloaded here), small heads
# and 320x240 frames. One training step (2 episodes x 2 frames) takes about 0.5 s on 2 CPU cores.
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
  CENTERNET:
    PRE_NMS_TOPK_TRAIN: 256
    POST_NMS_TOPK_TRAIN: 128
    PRE_NMS_TOPK_TEST: 256
    POST_NMS_TOPK_TEST: 64
DATASETS:
  TRAIN: ("embodied_synthetic_train",)
  TEST: ("embodied_synthetic_val",)
DATALOADER:
  EPISODES_PER_BATCH: 2
  FRAMES_PER_EPISODE: 2
  NUM_WORKERS: 0
INPUT:
  MIN_SIZE_TRAIN: (240,)
  MAX_SIZE_TRAIN: 320
  MIN_SIZE_TEST: 240
  MAX_SIZE_TEST: 320
SOLVER:
  IMS_PER_BATCH: 4  # informational: batches are DATALOADER.EPISODES_PER_BATCH x FRAMES_PER_EPISODE frames
  BASE_LR: 0.02
  STEPS: (2000,)
  MAX_ITER: 2400
  WARMUP_ITERS: 100
  WARMUP_FACTOR: 0.001
  CHECKPOINT_PERIOD: 400
TEST:
  EVAL_PERIOD: 400
  DETECTIONS_PER_IMAGE: 50
OUTPUT_DIR: "output/synthetic/base"
