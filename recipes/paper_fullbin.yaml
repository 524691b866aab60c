# paper_fullbin: the paper recipe with two changes. Its last curriculum stage holds 6 to 25 objects in the
# grasp bin (a count drawn at each bin reset) instead of 6, so that training reaches the evaluation's 25-object
# clutter while the buffer keeps the earlier stages' data; and an offline phase ends it: 2,000 gradient steps on
# the whole buffer from the selected checkpoint, with other-grasp negatives a third of each batch. About 2 hours
# plus 35 minutes offline on a 2-core CPU. The bootstrap's grasps are the simulator's oracle (the paper's "given
# grasping policy"); all else the loop reads is what a real cell's cameras and gripper report.
# purpose: the paper recipe up to 25-object piles, with checkpoint selection and an offline phase.
# time: about 2 hours of collection and 35 min of offline phase on a 2-core CPU.
run:
  name: paper_fullbin
  threads: 1
curriculum:
  - {until_actions: 1500, num_objects: 1}
  - {until_actions: 3000, num_objects: 3}
  - {until_actions: 0, num_objects: [6, 25]}
policy:
  rotations: 37
  proposals: 200
  alpha: 6.0
  width: 1.0
exploration:
  bootstrap_grasp: oracle
  bootstrap_actions: 1000
  eps_start: 0.8
  eps_end: 0.1
  eps_decay_actions: 2500
  greedy_after: 4000
collect:
  total_actions: 4500
  actions_per_batch: 50
  workers: 1
  backend: multi_async
train:
  batch_size: 64
  lr: 2.0e-4
  updates_per_batch: 25
  min_transitions: 200
  confident_after_updates: 3000
  offline_updates: 2000       # after collection, 2,000 gradient steps on the whole buffer, from best_model.pt,
  offline_sample_mix:         # with other-grasp negatives a third of each batch (1 in 11 while collecting)
    {hindsight: 0.25, further_hindsight: 0.1, negative_foresight: 0.1, augmented_hindsight: 0.25, goal: 0.1,
     other_hindsight: 0.1, other_grasp: 0.5, grasp_only: 0.1}
eval:
  episodes: 50
checkpoint:
  every_actions: 250
  select_placements: 18     # score each checkpoint on 18 held-out isolation placements...
  select_after_actions: 3000  # ...from the 6-to-25-object stage on; best_model.pt is the shipped model
  keep_last: 7
