# DETIC-style detector as in the paper: CenterNet2 (R50-FPN, P3-P7) with a zero-shot classifier over
# CLIP text embeddings of the paper's 15 Matterport3D classes (Eq. 2-3). Memory off by default:
#   tools/train_net.py --config-file configs/Detic-C2_R50_FPN_MP3D15.yaml MODEL.MEMORY.ENABLED True
_BASE_: "Base-CenterNet2.yaml"
VERSION: 2
MODEL:
  ROI_HEADS:
    NAME: "ZeroShotCascadeROIHeads"
    NUM_CLASSES: 15
    SCORE_THRESH_TEST: 0.02
  ROI_BOX_HEAD:
    # CLIP ViT-B/32 text embeddings, rows in classes.json "rows_of_npy_files" order (20 classes);
    # ZEROSHOT_WEIGHT_ROWS picks the paper's 15 (classes.json "paper_15_classes" order).
    ZEROSHOT_WEIGHT_PATH: "datasets/metadata/mp3d_clip.npy"
    ZEROSHOT_WEIGHT_ROWS: [0, 2, 3, 4, 5, 6, 7, 9, 12, 13, 14, 15, 16, 17, 19]
    ZEROSHOT_WEIGHT_DIM: 512
    NORM_TEMP: 50.0
    USE_SIGMOID_CE: True
    MULT_PROPOSAL_SCORE: True
    CAT_FREQ_PATH: ""
  CENTERNET:
    NUM_CLASSES: 15
INPUT:
  FORMAT: "RGB"
# The paper's data (Section V): convert it with tools/convert_paper_hdf5.py into datasets/mp3d/<split>/,
# which `import detic_memory` registers as embodied_mp3d_<split> (datasets/README.md).
DATASETS:
  TRAIN: ("embodied_mp3d_train",)
  TEST: ("embodied_mp3d_val",)
DATALOADER:
  EPISODES_PER_BATCH: 2   # 2 episodes x 20 frames = 40 frames per iteration (Section V.A)
  FRAMES_PER_EPISODE: 20
# Fine-tuning from DETIC weights (MODEL.WEIGHTS path/to/detic.pth): SGD, lr 1e-5, 10000 iterations,
# a checkpoint and a validation AP50 every 1000 (tools/select_checkpoint.py applies the paper's rule).
SOLVER:
  IMS_PER_BATCH: 40
  BASE_LR: 0.00001
  STEPS: (100000,)
  MAX_ITER: 10000
  WARMUP_ITERS: 0
  CHECKPOINT_PERIOD: 1000
TEST:
  EVAL_PERIOD: 1000
  MEMORY_PROTOCOL: "scene"
OUTPUT_DIR: "output/mp3d/base"
