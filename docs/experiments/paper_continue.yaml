# paper_continue (an experiment, not a shipped recipe): the shipped paper model (models/paper.pt)
# trained on for 3,500 more actions with a fresh buffer and weight averaging. It walks the
# curriculum again briefly, then spends most actions in 6-object clutter.
# Run from the repository root: torchrl-pp train docs/experiments/paper_continue.yaml --no-eval
# Measured: worse than the model it starts from in isolation and in clutter
# (docs/experiments/2026-12-16-more-actions-from-paper-model.md).
run:
  name: paper_continue
  threads: 1                # learner; the collector process takes the other core
curriculum:
  - {until_actions: 500, num_objects: 1}
  - {until_actions: 1250, num_objects: 3}
  - {until_actions: 0, num_objects: 6}
policy:
  rotations: 37
  proposals: 200
  alpha: 6.0
  width: 1.0
exploration:
  bootstrap_actions: 0      # the model acts from the first action
  eps_start: 0.2
  eps_end: 0.1
  eps_decay_actions: 1000
  greedy_after: 1000
collect:
  total_actions: 3500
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
  confident_after_updates: 3000
eval:
  episodes: 50
checkpoint:
  every_actions: 250
  select_placements: 18
  select_after_actions: 1250
  keep_last: 4
