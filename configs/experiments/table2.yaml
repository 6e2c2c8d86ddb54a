description: >
  The paper's Table 2 in miniature: every memory against the control on new scenes of the training style (test) and
  of another style (ood), memory persisting over each scene's episodes. Each memory is the paper's, at the paper's
  settings (lambda 5, 100, 20; tau_s 0.3; tau_o 0.4), fine-tuned from the same base as long as the control; MAMBA
  (and its pixel-only variant) fills its banks online, in training and at test.
extends: main
arms:
  # the implicit pixel memory learns the features it writes, so it writes online in training (no precomputation)
  - model: implicit_pixel
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitPixelMemory.yaml
evaluations:
  - {splits: [test, ood], protocol: scene, models: [control, implicit_object, explicit_object, implicit_pixel, mamba,
                                                    mamba_pixel]}
