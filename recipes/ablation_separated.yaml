# ablation_separated: the paper's "separated" baseline as its own training run: N = 1, so the
# best grasp and the best place are chosen independently and the Merge NN is never consulted.
# purpose: the separated system trained end to end (N = 1), at the quickstart's sizes.
# time: not measured alone; the quickstart's sizes take about 4 to 8 min on a 2-core CPU.
run:
  name: ablation-separated
curriculum:
  - {until_actions: 0, num_objects: 1}
policy:
  rotations: 9
  proposals: 1
  width: 0.5
exploration:
  bootstrap_actions: 400
  eps_decay_actions: 200
  greedy_after: 550
collect:
  total_actions: 600
  actions_per_batch: 25
train:
  updates_per_batch: 25
  min_transitions: 100
