# paper_fullbin (an experiment, not a shipped recipe): the paper recipe from scratch with one
# change, its last curriculum stage: 6 to 25 objects in the grasp bin (a count drawn at each
# bin reset) instead of 6, so that training reaches the evaluation's 25-object clutter while
# the buffer keeps the earlier stages' data (one buffer throughout).
# Run from the repository root: torchrl-pp train docs/experiments/paper_fullbin.yaml --no-eval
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
eval:
  episodes: 50
checkpoint:
  every_actions: 250
  select_placements: 18
  select_after_actions: 3000
  keep_last: 7
