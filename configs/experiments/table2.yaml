description: >
  The paper's Table 2 in miniature: every memory against the control on new scenes of the training style (test) and
  of another style (ood), memory persisting over each scene's episodes. Each memory is the paper's, at the paper's
  settings (lambda 5, 100, 20; tau_s 0.3; tau_o 0.4), fine-tuned from the same base as long as the control; MAMBA
  (and its pixel-only variant) fills its banks online, in training and at test, and the implicit pixel memory, whose
  GRU learns what it writes, writes online in training too.
extends: main
evaluations:
  - {splits: [test, ood], protocol: scene, models: [control, implicit_object, explicit_object, implicit_pixel, mamba,
                                                    mamba_pixel]}
