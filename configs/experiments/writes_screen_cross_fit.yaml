description: >
  writes_screen's lever 3: the paper's write (z_o) with its training memory cross-fitted. Each half of the training
  scenes is written by a base trained on the other half only (writes_screen's base config, iterations, steps and
  seed), so that training reads a memory as wrong as a new scene's; the fine-tuning starts from writes_screen's base
  as every arm does. Compared on val with writes_screen's control and implicit object memory (about an hour here
  beyond writes_screen's cache).
extends: writes_screen
bases:
  fold0: {hold_out: [0, 2]}
  fold1: {hold_out: [1, 2]}
arms:
  - model: implicit_object_cross_fitted
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    cross_fit: [fold0, fold1]
evaluations:
  - {splits: [val], protocol: scene, models: [control, implicit_object, implicit_object_cross_fitted]}
