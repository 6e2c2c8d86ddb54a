description: >
  The paper's main result in miniature: implicit object memory against a control (the same base detector fine-tuned
  as long, with the same optimiser and data, without memory), on new scenes of the training style (val, test) and of
  another style (ood), memory persisting over each scene's episodes; memory reset every episode for comparison.
input_size: [160, 120]
splits:
  train: {style: train, scenes: 128, episodes: 5, frames: 10, seed: 100}
  # the first 4 training scenes, exactly (a scene is drawn from its split seed and index): the fitted-scene effect
  train_probe: {style: train, scenes: 4, episodes: 5, frames: 10, seed: 100}
  val:   {style: val, scenes: 4, episodes: 5, frames: 10, seed: 5000}
  test:  {style: test, scenes: 4, episodes: 10, frames: 20, seed: 6000}
  ood:   {style: ood, scenes: 4, episodes: 10, frames: 20, seed: 7000}
base:
  config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
  split: train
  iterations: 4000
  steps: [3200]
  seed: 0
  eval_split: val
  eval_period: 500
finetune:
  split: train
  iterations: 300
  base_lr: 0.0001
# lever 3: the base trained on 1000 iterations with a class-agnostic mask head (as Detic's), from the base's weights,
# on the renderer's instance masks; its arms below write with the masks it predicts
bases:
  mask:
    start: base
    iterations: 1000
    steps: [800]
    opts: [MODEL.MASK_ON, true, MODEL.ROI_MASK_HEAD.NUM_CONV, 2, MODEL.ROI_MASK_HEAD.CONV_DIM, 128, MODEL.ROI_MASK_HEAD.NORM, GN,
           MODEL.ROI_MASK_HEAD.CLS_AGNOSTIC_MASK, true, MODEL.ROI_MASK_HEAD.POOLER_SAMPLING_RATIO, 1]
seeds: [0, 1, 2]
arms:
  - model: control
    config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
  - model: implicit_object
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
  # levers and bounds, measured on val only (choices are made there)
  # lever 4: a training frame reads its scene's memory as the scene's other episodes wrote it, never itself
  - model: implicit_object_other_episodes
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.PRECOMPUTED_EXCLUDE, episode]
  # lever 4, online: no precomputed memory; each training batch's detections, by the model as it trains, are written
  # to its scene's memory (an extra inference pass), and later batches of the scene read them
  - model: implicit_object_online
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    opts: [MODEL.MEMORY.WRITE_IN_TRAINING, true]
  # lever 6, the bound: ground-truth boxes written with their class's text embedding, in training and at test
  - model: oracle_text_embedding
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.ORACLE_WRITE, text_embedding]
  # lever 6 (a): the same ground-truth boxes written with the model's own z_o of them (normalised, as the text
  # embeddings of (b) are): what detection (which objects, where) limits, beside what the z_o content limits
  - model: oracle_model_embedding
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.ORACLE_WRITE, model_embedding, MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES, true]
  # lever 6, between the two: the text-embedding oracle's write, but only of the objects the detector found in that
  # frame (a detection of their class above tau_s, IoU >= 0.5): are the detector's finds enough, written cleanly?
  - model: oracle_matched_text_embedding
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.ORACLE_WRITE, matched_text_embedding]
  # and the detector's own true positives (its boxes, a ground-truth object of their class at IoU >= 0.5), with their
  # class's text embedding: the false positives left out of the class-embedding write
  - model: oracle_true_positive_text_embedding
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.ORACLE_WRITE, true_positive_text_embedding]
  # the true positives alone lift the class-embedding write from +0.2 to +4.2: the false positives are what limits it.
  # Without ground truth, fewer of them are written at a higher tau_s (the detector's own precision/recall trade)
  - model: implicit_object_class_embedding_tau07
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, class_embedding, MODEL.MEMORY.SCORE_THRESH, 0.7]
  # the paper's sweep of lambda (5 above)
  - model: implicit_object_lambda1
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WEIGHT, 1.0]
  - model: implicit_object_lambda20
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WEIGHT, 20.0]
  # lever 5: W_m learns alone for the first 100 of the 300 iterations (the base frozen)
  - model: implicit_object_frozen_base_100
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [SOLVER.MEMORY_ONLY_ITERS, 100]
  # z_o L2-normalised before it is written, as Detic's z_o are and as the oracle's text embeddings are
  - model: implicit_object_normalized
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES, true]
  # the paper's sweep of tau_s (0.3 above), at the normalised write
  - model: implicit_object_normalized_tau02
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES, true, MODEL.MEMORY.SCORE_THRESH, 0.2]
  - model: implicit_object_normalized_tau05
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES, true, MODEL.MEMORY.SCORE_THRESH, 0.5]
  # beyond the paper: each detection written as its predicted class's text embedding instead of its z_o (the
  # text-embedding oracle's write, from the detector's own boxes and classes), z_o being what limits the oracle (a)
  - model: implicit_object_class_embedding
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, class_embedding]
  # lever 5: fine-tuning 1000 iterations instead of 300, memory and its own control
  - model: control_1000
    config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
    iterations: 1000
  - model: implicit_object_normalized_1000
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES, true]
    iterations: 1000
  # the paper's explicit object memory (Eq. 10-12): the detections' class embeddings, read back only in cells that
  # held an object in at least tau_o = 40 % of their views (a multi-view filter of the false positives that limit
  # the class-embedding write), at the paper's lambda 100 and at the implicit memory's 5
  - model: explicit_object
    config: configs/synthetic/Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml
    precompute: true
  - model: explicit_object_lambda5
    config: configs/synthetic/Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WEIGHT, 5.0]
  # beyond the paper, the explicit memory's multi-view filter on the implicit read: a cell is read back (M / V, as
  # the plain read does) only if an object was written there in at least 40 % of its views
  # (MODEL.MEMORY.MIN_OCCUPANCY), with the class-embedding write and with the normalised z_o
  - model: implicit_object_class_embedding_occupancy04
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, class_embedding, MODEL.MEMORY.MIN_OCCUPANCY, 0.4]
  - model: implicit_object_normalized_occupancy04
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES, true, MODEL.MEMORY.MIN_OCCUPANCY, 0.4]
  # the explicit memory gains at its lambda 100, not at 5: the class-embedding writes (unit vectors, as the
  # explicit memory's) at lambda 100, without and with the gate (the same precomputed memories as at 5)
  - model: implicit_object_class_embedding_lambda100
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, class_embedding, MODEL.MEMORY.WEIGHT, 100.0]
  - model: implicit_object_class_embedding_occupancy04_lambda100
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, class_embedding, MODEL.MEMORY.MIN_OCCUPANCY, 0.4, MODEL.MEMORY.WEIGHT, 100.0]
  # the explicit memory (the best detection-written memory at 300 iterations on val: +1.5, every seed positive)
  # fine-tuned 1000 iterations, against control_1000
  - model: explicit_object_1000
    config: configs/synthetic/Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml
    precompute: true
    iterations: 1000
  # the paper's implicit pixel memory (Table 2's third row): it learns the features it writes, so it writes online
  # in training (no precomputation); evaluated by table2, synonyms and longterm
  - model: implicit_pixel
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitPixelMemory.yaml
  # the paper's video-detection baseline (Table 2), fine-tuned as long as the others, banks filled online
  - model: mamba
    config: configs/synthetic/Detic-C2_R18_Synthetic_Mamba.yaml
  - model: mamba_pixel
    config: configs/synthetic/Detic-C2_R18_Synthetic_MambaPixel.yaml
  # lever 3, the paper's mask write (Section IV.B): from the mask base, its control, the implicit object memory
  # writing each detection's predicted mask, and the same memory writing its box and depth band instead
  # (MODEL.MEMORY.WRITE_REGION box, the write of every arm above)
  - model: control_mask
    config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
    base: mask
    opts: [MODEL.MASK_ON, true, MODEL.ROI_MASK_HEAD.NUM_CONV, 2, MODEL.ROI_MASK_HEAD.CONV_DIM, 128, MODEL.ROI_MASK_HEAD.NORM, GN,
          MODEL.ROI_MASK_HEAD.CLS_AGNOSTIC_MASK, true, MODEL.ROI_MASK_HEAD.POOLER_SAMPLING_RATIO, 1]
  - model: implicit_object_mask
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    base: mask
    opts: [MODEL.MASK_ON, true, MODEL.ROI_MASK_HEAD.NUM_CONV, 2, MODEL.ROI_MASK_HEAD.CONV_DIM, 128, MODEL.ROI_MASK_HEAD.NORM, GN,
          MODEL.ROI_MASK_HEAD.CLS_AGNOSTIC_MASK, true, MODEL.ROI_MASK_HEAD.POOLER_SAMPLING_RATIO, 1]
  - model: implicit_object_mask_box_write
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    base: mask
    opts: [MODEL.MASK_ON, true, MODEL.ROI_MASK_HEAD.NUM_CONV, 2, MODEL.ROI_MASK_HEAD.CONV_DIM, 128, MODEL.ROI_MASK_HEAD.NORM, GN,
          MODEL.ROI_MASK_HEAD.CLS_AGNOSTIC_MASK, true, MODEL.ROI_MASK_HEAD.POOLER_SAMPLING_RATIO, 1,
           MODEL.MEMORY.WRITE_REGION, box]
# main runs the paper's result and the lambda and tau_s sweeps (about 2.5 hours from nothing cached); the other arms
# above are evaluated (and so trained) by the experiments that extend main: levers.yaml (the levers and bounds of the
# memory's gain), table2, synonyms, longterm, table1, noise
evaluations:
  # the sweeps on val: lambda (1, 5, 20) at the paper's write, tau_s (0.2, 0.3, 0.5) at the normalised write; the bound
  - {splits: [val], protocol: scene, models: [control, implicit_object, implicit_object_lambda1,
                                              implicit_object_lambda20, implicit_object_normalized,
                                              implicit_object_normalized_tau02, implicit_object_normalized_tau05,
                                              oracle_text_embedding]}
  - {splits: [test, ood, train_probe], protocol: scene, models: [control, implicit_object]}
  # the lever chosen on val (lambda 1: the best val median of the memories the detector writes), touched once
  - {splits: [test, ood], protocol: scene, models: [implicit_object_lambda1]}
  # z_o normalised, tau_s 0.5, touched once: chosen on an earlier machine's val (tau_s 0.5: 60.38, 0.2: 60.36,
  # 0.3: 59.92; control 59.29); on the machine of docs/results.md's run 0.2 is the best of the three (61.41)
  - {splits: [test, ood], protocol: scene, models: [implicit_object_normalized_tau05]}
  - {splits: [test, ood], protocol: episode, models: [implicit_object]}
  - {splits: [test], protocol: scene_x2, models: [control, implicit_object]}
