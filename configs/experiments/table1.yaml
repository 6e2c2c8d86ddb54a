description: >
  The paper's Table 1 in miniature: a base detector with a plain linear classifier (CenterNet2's own cascade heads,
  the paper's "vanilla" rows) against the text-embedding classifier (DETIC-style, the project's base), each without
  memory (its control) and with implicit object memory (which writes the linear base's box features as z_o). Here
  neither base is pre-trained on language-image data (nothing can be downloaded): both are trained from scratch on
  the same scenes for as long, so this compares the classifiers, not what the paper's pre-training adds.
extends: main
bases:
  linear: {opts: [MODEL.ROI_HEADS.NAME, CustomCascadeROIHeads]}
arms:
  - model: control_linear
    config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
    opts: [MODEL.ROI_HEADS.NAME, CustomCascadeROIHeads]
    base: linear
  - model: implicit_object_linear
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.ROI_HEADS.NAME, CustomCascadeROIHeads]
    base: linear
evaluations:
  - {splits: [test, ood], protocol: scene, models: [control_linear, implicit_object_linear, control, implicit_object]}
