# quickstart: the README's main job. From an empty folder to a trained model and an evaluation
# table against the random and separated baselines and the oracle, then the Merge NN's gain of this
# model beside the shipped general model's, in the same profile and scenes. Small on purpose: fewer
# rotations and proposals than the paper, one object. It ends with the shipped model and profile to use next.
# purpose: the first run: 600 actions, 9 rotations, N = 50, half-width nets, one object at a time; ends with
#   a placement table of the model against the separated system, random actions and the oracle, and the
#   Merge NN's gain beside the general model's.
# time: about 6 to 9 min on a 2-core CPU, its evaluation included.
run:
  name: quickstart
  threads: 1            # torch threads of the learner and the in-process collector: more oversubscribe 2 cores once anything runs beside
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
  # 30 placements per system (each type of the set three or four times): with 10, one or two gross misses of
  # a 600-action model decide which system reads better
  episodes: 30
  # the shipped general model in the same profile and scenes: a 600-action model does not show the Merge NN's
  # gain yet (docs/results/data-curve), the general model shows it; the run ends with both side by side
  reference_model: models/general.pt
profile: paper            # the final table: the paper's cell, the nets alone, as the paper compares them
logger:
  backend: wandb
  mode: offline
  picture_every: 100
checkpoint:
  every_actions: 100
