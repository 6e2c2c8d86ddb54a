# The paper's base detector fine-tuned with the MAMBA baseline (Section V.A, Table 2; Sun et al. 2021): pixel banks
# per FPN level and an instance bank, 16-head attention over 2 000 sampled entries of at most 20 000, pixels written
# for detections scoring >= 0.2 (100 per box and level), the box-head features of the top 75 proposals.
#   python tools/train_net.py --config-file configs/Detic-C2_R50_FPN_MP3D15_Mamba.yaml MODEL.WEIGHTS base.pth
_BASE_: "Detic-C2_R50_FPN_MP3D15.yaml"
MODEL:
  META_ARCHITECTURE: "EmbodiedDetector"
  MEMORY:
    BASE_META_ARCHITECTURE: "GeneralizedRCNN"
    TYPE: "mamba"
    WEIGHT: 1.0
SOLVER:
  MEMORY_LR_FACTOR: 10.0
OUTPUT_DIR: "output/mp3d/mamba"
