# The paper's base detector fine-tuned end to end with the implicit pixel memory baseline (Eq. 13, Section V.A):
# lambda 20, GRU hidden 256 shared across cells, trained end to end: memory is written online during training.
#   python tools/train_net.py --config-file configs/Detic-C2_R50_FPN_MP3D15_ImplicitPixelMemory.yaml MODEL.WEIGHTS base.pth
_BASE_: "Detic-C2_R50_FPN_MP3D15.yaml"
MODEL:
  # Memory from the config alone: Detectron2's own build_model (DefaultTrainer, any train_net.py) builds
  # the base meta-architecture (MEMORY.BASE_META_ARCHITECTURE) made embodied.
  META_ARCHITECTURE: "EmbodiedDetector"
  MEMORY:
    BASE_META_ARCHITECTURE: "GeneralizedRCNN"
    TYPE: "implicit_pixel"
    WEIGHT: 20.0
    PIXEL_HIDDEN_DIM: 256
SOLVER:
  MEMORY_LR_FACTOR: 10.0
OUTPUT_DIR: "output/mp3d/implicit_pixel"
