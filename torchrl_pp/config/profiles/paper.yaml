# purpose: the paper's cell: the paper's nets alone (Grasp, Place and Merge NN) choose one grasp and one
#   place, one action per try; a model's Window Match NN (ours) is not used.
# suite: about 1.5 h with models/general.pt (45 min at the counts of docs/experiments/2026-12-18-model-reports/results.md: 2,719 s measured).
name: paper
# the paper's system: a Window Match NN is an addition of ours, off here (aligned and full use the model's)
rerank_top: 0
