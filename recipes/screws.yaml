# screws: the paper's specialised model (RGBD, M10x60 screws in dense clutter), with a
# grasp-only bootstrap phase standing in for the 12,000 prior grasps the paper reused: the
# oracle's and random grasps of the bootstrap train the Grasp NN through the grasp_only samples.
# Sized to about 20 minutes on a 2-core CPU beside another job (half the paper's rotations and
# proposals, half-width nets); raise them and collect.total_actions on a bigger machine.
# purpose: the screws model (models/screws.pt): RGBD, M10x60 screws, 5 then a 40-screw pile, 1,500 actions;
#   its model acts with the aligned profile.
# time: about 19 min on a 2-core CPU without its evaluation (--no-eval).
run:
  name: screws
  threads: 1
env:
  object_set: screws
  rgb: true
curriculum:                 # a few screws first, then the dense pile
  - {until_actions: 300, num_objects: 5}
  - {until_actions: 0, num_objects: 40}
policy:
  rotations: 18             # paper: 37
  proposals: 100            # paper: 200
  width: 0.5
exploration:
  bootstrap_grasp: oracle
  bootstrap_actions: 500
  eps_start: 0.5
  eps_end: 0.1
  eps_decay_actions: 600
  greedy_after: 1300
collect:
  total_actions: 1500
  actions_per_batch: 25
train:
  batch_size: 64
  updates_per_batch: 25
  min_transitions: 100
eval:
  episodes: 10
checkpoint:
  every_actions: 100
profile: aligned          # the model acts with it by default: the place alignment, up to 8 grasps tried
