# quickstart: the README's main job. From an empty folder to a trained model and an evaluation
# table against the random and separated baselines and the oracle, in about 15 minutes on a
# 2-core CPU. Small on purpose: fewer rotations and proposals than the paper, one object.
run:
  name: quickstart
curriculum:
  - {until_actions: 0, num_objects: 1}
policy:
  rotations: 9          # paper: 37
  proposals: 50         # paper: 200
  width: 0.5            # half the paper's channels
exploration:
  bootstrap_grasp: oracle
  bootstrap_actions: 400
  eps_start: 0.5
  eps_end: 0.1
  eps_decay_actions: 200
  greedy_after: 550
collect:
  total_actions: 600
  actions_per_batch: 25
train:
  batch_size: 64
  updates_per_batch: 25
  min_transitions: 100
eval:
  episodes: 10
logger:
  backend: wandb
  mode: offline
  picture_every: 100
checkpoint:
  every_actions: 100
