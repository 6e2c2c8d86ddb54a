description: >
  What the text-embedding detector's implicit object memory writes: z_o (the paper's method, the projection of the
  last box stage's feature into the text space) against the box feature x itself (the projection's input, raw or
  L2-normalised) and both side by side; and the training memory cross-fitted (each half of the training scenes
  written by a base trained on the other half, so that training reads memory as wrong as test memory is). Each arm
  fine-tuned from main's base as long as its control, compared on val.
extends: main
evaluations:
  - {splits: [val], protocol: scene, models: [control, implicit_object, implicit_object_box_feature,
                                            implicit_object_box_feature_normalized,
                                            implicit_object_box_feature_and_embedding,
                                            implicit_object_cross_fitted]}
# the cross-fitting's bases: main's base (its config, iterations, steps and seed) trained on half the training scenes
bases:
  fold0: {hold_out: [0, 2]}
  fold1: {hold_out: [1, 2]}
arms:
  # the box feature x (the input of the classifier's projection z_o = W x, the box head's FC_DIM = 256 channels), raw
  - model: implicit_object_box_feature
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, box_feature]
  # and L2-normalised before it is written
  - model: implicit_object_box_feature_normalized
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, box_feature, MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES, true]
  # x and z_o, each L2-normalised, side by side: the class's direction and the appearance
  - model: implicit_object_box_feature_and_embedding
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, box_feature_and_embedding]
  # the paper's write (z_o), its training memory cross-fitted: the fine-tuning starts from main's base as every arm
  # does, and reads, for each training scene, the memory of the base that never trained on that scene
  - model: implicit_object_cross_fitted
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    cross_fit: [fold0, fold1]
# lever 4 (1000 iterations against main's control_1000) is added for the write chosen here on val
