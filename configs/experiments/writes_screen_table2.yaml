description: >
  The paper's Table 2 at writes_screen's size, with the implicit object memory written the way chosen on val
  (writes_screen, writes_screen_cross_fit, writes_screen_longer: x and z_o side by side, each L2-normalised): every
  memory against the control on new scenes of the training style (test) and of another style (ood), memory persisting
  over each scene's episodes, each fine-tuned 200 iterations from writes_screen's base as its control is, at the
  paper's settings (as table2); and the chosen write and the explicit memory over the long walks (test_long: two new
  test-style scenes of 50 episodes each, memory persisting over each scene's walk). The test scenes are touched
  once, here.
extends: writes_screen
splits:
  test_long: {style: test, scenes: 2, episodes: 50, frames: 20, seed: 6100}
arms:
  - model: explicit_object
    config: configs/synthetic/Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml
    precompute: true
  - model: implicit_pixel
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitPixelMemory.yaml
  - model: mamba
    config: configs/synthetic/Detic-C2_R18_Synthetic_Mamba.yaml
  - model: mamba_pixel
    config: configs/synthetic/Detic-C2_R18_Synthetic_MambaPixel.yaml
evaluations:
  - {splits: [test, ood], protocol: scene, models: [control, implicit_object, implicit_object_box_feature_and_embedding,
                                                    explicit_object, implicit_pixel, mamba, mamba_pixel]}
  - {splits: [test_long], protocol: scene, models: [control, implicit_object_box_feature_and_embedding,
                                                   explicit_object]}
