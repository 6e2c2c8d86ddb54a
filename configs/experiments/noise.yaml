description: >
  The paper's robustness experiment in miniature: Gaussian noise on the depth and on the position and heading used
  for the geometric projection, at 1, 2, 5 and 10 times the paper's sigma (0.1 m depth, 0.1 m position, 0.01 rad
  heading), implicit object memory against the control (which projects nothing, so noise does not touch it). As the
  paper, each memory model is trained with its noise: the training scenes' memory is precomputed with it and every
  training frame reads with it (MODEL.MEMORY.NOISE, noise seed 0).
extends: main
arms:
  - model: implicit_object_noise1
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NOISE.DEPTH_STD, 0.1, MODEL.MEMORY.NOISE.POSITION_STD, 0.1, MODEL.MEMORY.NOISE.HEADING_STD, 0.01]
  - model: implicit_object_noise2
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NOISE.DEPTH_STD, 0.2, MODEL.MEMORY.NOISE.POSITION_STD, 0.2, MODEL.MEMORY.NOISE.HEADING_STD, 0.02]
  - model: implicit_object_noise5
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NOISE.DEPTH_STD, 0.5, MODEL.MEMORY.NOISE.POSITION_STD, 0.5, MODEL.MEMORY.NOISE.HEADING_STD, 0.05]
  - model: implicit_object_noise10
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NOISE.DEPTH_STD, 1.0, MODEL.MEMORY.NOISE.POSITION_STD, 1.0, MODEL.MEMORY.NOISE.HEADING_STD, 0.1]
evaluations:
  - {splits: [test, ood], protocol: scene, models: [control, implicit_object, implicit_object_noise1,
                                                    implicit_object_noise2, implicit_object_noise5,
                                                    implicit_object_noise10]}
