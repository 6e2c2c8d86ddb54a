description: >
  The paper's Table 3 in miniature: at test time the classifier's class embeddings (and the explicit memory's) are
  replaced by the CLIP embeddings of a synonym of each class (bed -> cot, sofa -> couch, tv_monitor -> television, ...:
  datasets/metadata/classes.json, mp3d_clip_synonyms.npy), with no retraining; the base (the control) against the
  memories, each beside its own result with the original class names.
extends: main
evaluations:
  - {splits: [test, ood], protocol: scene, models: [control, implicit_object, explicit_object, implicit_pixel]}
  - {splits: [test, ood], protocol: scene, models: [control, implicit_object, explicit_object, implicit_pixel],
     name: synonyms,
     opts: [MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH, datasets/metadata/mp3d_clip_synonyms.npy]}
