# paper: the paper's system at the paper's scale. Its schedule (§III-E) at its inference size (37 rotations,
# N = 200, full-width nets) over 25,000 actions, the paper's count for the general model (§IV): single objects
# first, then 3, then piles of 6 to 25 (a count drawn at each bin reset, up to the evaluation's clutter);
# the bootstrap's grasps from a given grasping policy, epsilon-sample with a decaying epsilon, epsilon-greedy at
# the end. The model files at 2,500, 5,000, 10,000, 15,000, 20,000 and 25,000 actions stay in the run folder
# (milestones/) for the curve of the figures against actions (scripts/data_curve.py).
# What the simulation gives this loop that a real cell would not have: the bootstrap's "given grasping policy" is
# the simulator's oracle (exploration.bootstrap_grasp); a person's work is done by the cell (stray objects put
# back, the curriculum's object counts). Everything the nets learn from and checkpoint selection scores are the
# cameras' heightmaps (README, differences from the paper).
# purpose: the paper's system at the paper's scale: 25,000 actions, 1 then 3 then 6-25 objects, milestone models.
# time: about 10 hours on a 2-core CPU (two collector processes); run it in parts with `torchrl-pp resume`.
run:
  name: paper
  threads: 1                # learner; the collector processes share the cores with it
curriculum:
  - {until_actions: 2500, num_objects: 1}
  - {until_actions: 5000, num_objects: 3}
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
  eps_decay_actions: 15000
  greedy_after: 22500
collect:
  total_actions: 25000
  actions_per_batch: 50
  workers: 2                # two collector processes: the loop's inference bounds it (bench/bench_paper_loop.py)
  backend: multi_async
train:
  batch_size: 64
  lr: 2.0e-4
  updates_per_batch: 25     # 0.5 gradient steps of 64 per action
  min_transitions: 200
  confident_after_updates: 3000
eval:
  episodes: 50
checkpoint:
  every_actions: 500
  keep_last: 3
  keep_models_at: [2500, 5000, 10000, 15000, 20000, 25000]
  select_placements: 18     # score each checkpoint on 18 held-out isolation placements...
  select_after_actions: 5000  # ...from the piles' stage on; best_model.pt is the run's model
