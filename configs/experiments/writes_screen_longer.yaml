description: >
  writes_screen's lever 4: the write chosen on val among writes_screen's and writes_screen_cross_fit's (x and z_o
  side by side, each L2-normalised: z_o's median gain with every seed positive) fine-tuned 600 iterations instead of
  200 (3 times as long, as main's 1000 are to its 300), against the control fine-tuned as long, on val; beside them
  the same write and the control at 200 iterations, trained as writes_screen_table2 trains them.
extends: writes_screen
arms:
  - model: control_600
    config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
    iterations: 600
  - model: implicit_object_box_feature_and_embedding_600
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, box_feature_and_embedding]
    iterations: 600
evaluations:
  # and at 200 iterations on the same machine, as writes_screen_table2 trains them
  - {splits: [val], protocol: scene, models: [control, implicit_object_box_feature_and_embedding, control_600,
                                              implicit_object_box_feature_and_embedding_600]}
