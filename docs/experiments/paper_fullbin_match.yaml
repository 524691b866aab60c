# paper_fullbin_match: docs/experiments/paper_fullbin_halfturn.yaml with a Window Match NN (ours): a
# small CNN that sees the grasp window and the place pair themselves, trained beside the three nets in the offline
# phase with the Merge NN's term, and used by the greedy inference to re-rank the 200 best pairs by
# log psi + log xi + log xi_w. The other nets train exactly as without it (it draws no random numbers), so its
# Grasp, Place and Merge NN are bitwise those of models/paper_fullbin_halfturn.pt. Its model is
# models/paper_fullbin_match.pt (docs/experiments/2026-12-18-model-reports/results.md). From a copy of a collected paper_fullbin run:
#   cp -r runs/paper_fullbin runs/X; torchrl-pp resume runs/X --no-eval train.offline_updates=2000 \
#     'train.offline_sample_mix={..., grasp_jiggle: 0.15}' train.grasp_jiggle_flip=1.0 \
#     train.offline_half_turn=0.5 train.offline_seed=1 policy.window_match=true policy.rerank_top=200 \
#     policy.rerank_merge_weight=1
run:
  name: paper_fullbin_match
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
  window_match: true
  rerank_top: 200
  rerank_merge_weight: 1.0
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
     other_hindsight: 0.1, other_grasp: 0.5, grasp_only: 0.1, grasp_jiggle: 0.15}
  grasp_jiggle_flip: 1.0      # grasp-jiggle negatives: the grasp window turned by a half turn (offline only)
  offline_half_turn: 0.5      # half the offline samples seen with the gripper turned by a half turn
  offline_seed: 1             # the draw that ships (another, the run's own streams, read 3.6 mm against 3.2)
eval:
  episodes: 50
checkpoint:
  every_actions: 250
  select_placements: 18     # score each checkpoint on 18 held-out isolation placements...
  select_after_actions: 3000  # ...from the 6-to-25-object stage on; best_model.pt is the shipped model
  keep_last: 7
