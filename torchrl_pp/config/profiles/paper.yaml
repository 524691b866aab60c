# purpose: the paper's cell: the nets alone choose one grasp and one place, one action per try (with a
#   Window Match NN in the model, its re-ranking is one of the nets').
# suite: about 1.5 h with models/general.pt (45 min at the counts of docs/results.md: 2,719 s measured).
name: paper
