# screws: the paper's specialised model (RGBD, M10x60 screws in dense clutter), with a
# grasp-only bootstrap phase standing in for the 12,000 prior grasps the paper reused.
run:
  name: screws
env:
  object_set: screws
  rgb: true
curriculum:
  - {until_actions: 500, num_objects: 5}
  - {until_actions: 0, num_objects: 40}
policy:
  rotations: 37
  proposals: 200
exploration:
  bootstrap_grasp: oracle
  bootstrap_actions: 800
  eps_decay_actions: 1500
  greedy_after: 2500
collect:
  total_actions: 3000
  actions_per_batch: 50
train:
  updates_per_batch: 40
  min_transitions: 200
