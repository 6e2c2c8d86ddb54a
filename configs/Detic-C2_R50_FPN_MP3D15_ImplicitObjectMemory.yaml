# The paper's base detector fine-tuned end to end with the paper's method, Eq. 4-9 (Section V.A): lambda 5, tau_s 0.3,
# base layers lr 1e-5, memory layers 1e-4, memory of the training scenes precomputed with the base detector:
#   python tools/precompute_memory.py --config-file configs/Detic-C2_R50_FPN_MP3D15_ImplicitObjectMemory.yaml MODEL.WEIGHTS base.pth
#   python tools/train_net.py --config-file configs/Detic-C2_R50_FPN_MP3D15_ImplicitObjectMemory.yaml MODEL.WEIGHTS base.pth
_BASE_: "Detic-C2_R50_FPN_MP3D15.yaml"
MODEL:
  # Memory from the config alone: Detectron2's own build_model (DefaultTrainer, any train_net.py) builds
  # the base meta-architecture (MEMORY.BASE_META_ARCHITECTURE) made embodied.
  META_ARCHITECTURE: "EmbodiedDetector"
  MEMORY:
    BASE_META_ARCHITECTURE: "GeneralizedRCNN"
    TYPE: "implicit_object"
    WEIGHT: 5.0
    SCORE_THRESH: 0.3
    PRECOMPUTED_PATH: "output/mp3d/implicit_object/precomputed_memory.pth"
SOLVER:
  MEMORY_LR_FACTOR: 10.0
OUTPUT_DIR: "output/mp3d/implicit_object"
