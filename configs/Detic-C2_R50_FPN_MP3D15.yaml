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
    ZEROSHOT_WEIGHT_PATH: "../shared/data/clip/mp3d_clip.npy"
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
