# paper_clutter25 (an experiment, not a shipped recipe): the shipped paper model (models/paper.pt)
# trained on for 1,000 actions with 25 objects in the grasp bin, the evaluation's clutter, which
# the paper recipe never trains on (at most six). Fresh buffer, weight averaging.
# Run from the repository root: torchrl-pp train docs/experiments/paper_clutter25.yaml --no-eval
# Measured: more grasps in 25-object clutter, but not more on the goal's object, and worse
# isolation (docs/experiments/2026-12-16-clutter-fullness.md).
run:
  name: paper_clutter25
  threads: 1
curriculum:
  - {until_actions: 0, num_objects: 25}
policy:
  rotations: 37
  proposals: 200
  alpha: 6.0
  width: 1.0
exploration:
  bootstrap_actions: 0      # the model acts from the first action
  eps_start: 0.1
  eps_end: 0.1
  eps_decay_actions: 1
  greedy_after: 1
collect:
  total_actions: 1000
  actions_per_batch: 50
  workers: 1
  backend: multi_async
train:
  init_model: models/paper.pt   # relative to the folder you launch from (the repository root)
  ema_decay: 0.995
  batch_size: 64
  lr: 2.0e-4
  updates_per_batch: 25
  min_transitions: 200
eval:
  episodes: 50
checkpoint:
  every_actions: 250
  keep_last: 4
