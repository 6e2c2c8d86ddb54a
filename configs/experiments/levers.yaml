description: >
  What limits the memory's gain, lever by lever (the levers and bounds of the gain issue), on main's base and splits:
  each arm fine-tuned from the same base as long as its control, compared on val, where choices are made; the choices
  then touched once on test and OOD. The bounds write ground truth: with the model's own z_o or its class's text
  embedding, all of it, only what the detector found, or only the detector's true positives.
extends: main
evaluations:
  - {splits: [val], protocol: scene, models: [control,
                                              # lever 4: training memory as test memory (other episodes)
                                              implicit_object_other_episodes, implicit_object_online,
                                              # lever 6: the bounds
                                              oracle_text_embedding, oracle_model_embedding,
                                              oracle_matched_text_embedding, oracle_true_positive_text_embedding,
                                              # lever 5: learning W_m (a frozen-base warm-up; 1000 iterations)
                                              implicit_object_frozen_base_100, control_1000,
                                              implicit_object_normalized_1000,
                                              # what is written: class embeddings, a higher tau_s, the
                                              # occupancy gate, lambda 100
                                              implicit_object_normalized, implicit_object_class_embedding,
                                              implicit_object_class_embedding_tau07,
                                              implicit_object_class_embedding_occupancy04,
                                              implicit_object_normalized_occupancy04,
                                              implicit_object_class_embedding_lambda100,
                                              implicit_object_class_embedding_occupancy04_lambda100,
                                              # the paper's explicit memory and MAMBA
                                              explicit_object, explicit_object_lambda5, explicit_object_1000,
                                              mamba, mamba_pixel]}
  # lever 3: the paper's mask write, from a base with a mask head (its own control)
  - {splits: [val], protocol: scene, models: [control_mask, implicit_object_mask, implicit_object_mask_box_write]}
  # fine-tuned 1000 iterations, the normalised memory against its own control (+1.75, +1.69, +0.61 on the val seeds)
  - {splits: [test, ood], protocol: scene, models: [control_1000, implicit_object_normalized_1000]}
  # the explicit memory fine-tuned 1000 iterations, the best val median of the detection-written memories (66.31 and
  # 67.11 on the first two val seeds against control_1000's 62.06 and 63.74), touched once
  - {splits: [test, ood], protocol: scene, models: [explicit_object_1000]}
