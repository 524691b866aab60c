# purpose: the paper's cell plus the model's Window Match NN re-ranking the best pairs and our place alignment
#   from the heightmaps, up to 8 grasps tried until one fits; no camera the paper's cell lacks, one action per try.
# suite: about 3 h with models/general.pt (1.7 h at the counts of docs/experiments/2026-12-18-model-reports/results.md: 5,984 s measured).
name: aligned
base: paper
align_place: true
align_candidates: 8
rerank_top: null  # the model's own re-ranking (its Window Match NN, ours)
