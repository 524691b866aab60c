# paper: the paper's schedule (§III-E) at the paper's inference size (37 rotations, N = 200,
# full-width nets), scaled in actions to fit about 2 hours on a 2-core CPU. The real robot
# collected 25,000 actions in 120 h; raise collect.total_actions on a bigger machine.
# What the simulation gives this loop that a real cell would not have: the paper starts from "a given
# grasping policy", here the simulator's oracle grasps for the bootstrap actions (exploration.bootstrap_grasp);
# a person's work is done by the cell (stray objects put back, the curriculum's object counts). Everything the
# nets learn from and checkpoint selection scores are the cameras' heightmaps (README, differences from the paper).
# purpose: the paper's schedule at the paper's inference size (37 rotations, N = 200, full-width nets):
#   4,500 actions, 1 then 3 then 6 objects.
# time: about 80 min on a 2-core CPU without its evaluation.
run:
  name: paper
  threads: 1                # learner; the collector process takes the other core
curriculum:                 # single objects first, then growing clutter of all primitives
  - {until_actions: 1500, num_objects: 1}
  - {until_actions: 3000, num_objects: 3}
  - {until_actions: 0, num_objects: 6}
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
eval:
  episodes: 50
checkpoint:
  every_actions: 250
  select_placements: 18     # score each checkpoint on 18 held-out isolation placements...
  select_after_actions: 3000  # ...from the 6-object stage on; best_model.pt is the shipped model
  keep_last: 4
