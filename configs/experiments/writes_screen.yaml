description: >
  A screen of what the text-embedding detector's implicit object memory writes, at a size one session of 2 CPU cores
  finishes (about 1.5 hours from nothing cached here; `writes` is the same question at main's size): z_o (the paper's
  method, the projection of the last box stage's feature into the text space) against the box feature x itself (the
  projection's input, raw or L2-normalised) and both side by side (writes_screen_cross_fit adds the cross-fitted
  training memory). Its own base (main's config, 1600 iterations on 48 training scenes instead of 4000 on 128) and
  its own control, every arm fine-tuned 200 iterations from that base, compared on val (main's val scenes).
input_size: [160, 120]
splits:
  train: {style: train, scenes: 48, episodes: 5, frames: 10, seed: 100}
  val:   {style: val, scenes: 4, episodes: 5, frames: 10, seed: 5000}
  test:  {style: test, scenes: 4, episodes: 10, frames: 20, seed: 6000}
  ood:   {style: ood, scenes: 4, episodes: 10, frames: 20, seed: 7000}
base:
  config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
  split: train
  iterations: 1600
  steps: [1280]
  seed: 0
  eval_split: val
  eval_period: 400
finetune:
  split: train
  iterations: 200
  base_lr: 0.0001
seeds: [0, 1, 2]
arms:
  - model: control
    config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
  # the paper's write, z_o = W x
  - model: implicit_object
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
  # the box feature x (the input of the classifier's projection, the box head's FC_DIM = 256 channels), raw
  - model: implicit_object_box_feature
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, box_feature]
  # and L2-normalised before it is written
  - model: implicit_object_box_feature_normalized
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, box_feature, MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES, true]
  # x and z_o, each L2-normalised, side by side
  - model: implicit_object_box_feature_and_embedding
    config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
    precompute: true
    opts: [MODEL.MEMORY.WRITTEN_FEATURE, box_feature_and_embedding]
evaluations:
  - {splits: [val], protocol: scene}
