description: >
  The paper's long-term experiment in miniature: each test scene walked for 20 episodes (its 10 episodes twice,
  scene_x2), memory persisting, AP50 by stage of the memory's life (episodes 1-10, 11-25; the paper's 26-50 and 51-100
  need longer walks than the split has), and with memory reset before every episode (episode), for each memory.
extends: main
evaluations:
  - {splits: [test], protocol: scene_x2, models: [control, implicit_object, explicit_object, implicit_pixel, mamba,
                                                 mamba_pixel]}
  - {splits: [test], protocol: episode, models: [implicit_object, explicit_object, implicit_pixel, mamba,
                                                mamba_pixel]}
