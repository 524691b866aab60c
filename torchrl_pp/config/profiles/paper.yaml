# purpose: the paper's cell: the paper's nets alone (Grasp, Place and Merge NN) choose one grasp and one
#   place, one action per try; a model's Window Match NN (ours) is not used.
# suite: about 52 min of one core with models/general.pt at the default counts (docs/results/general-paper: 3,119 s over its six parts).
name: paper
# the paper's system: a Window Match NN is an addition of ours, off here (aligned and full use the model's)
rerank_top: 0
