description: >
  The paper's long-term experiment in miniature: AP50 by stage of the memory's life (episodes 1-10, 11-25, 26-50,
  51-100), memory persisting. Each scene of a long test split (2 new scenes of the test style, 50 episodes of 20 frames
  each) is walked twice (scene_x2: 100 episodes), for the control and the two object memories; each test scene is
  walked for 20 episodes (its 10 episodes twice) for every memory, and with memory reset before every episode
  (episode).
extends: main
splits:
  test_long: {style: test, scenes: 2, episodes: 50, frames: 20, seed: 6100}
evaluations:
  - {splits: [test_long], protocol: scene_x2, models: [control, implicit_object, explicit_object]}
  - {splits: [test], protocol: scene_x2, models: [control, implicit_object, explicit_object, implicit_pixel, mamba,
                                                 mamba_pixel]}
  - {splits: [test], protocol: episode, models: [implicit_object, explicit_object, implicit_pixel, mamba,
                                                mamba_pixel]}
