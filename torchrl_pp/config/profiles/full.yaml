# purpose: every addition of ours that helps: the aligned profile plus the goal prior, grasps kept away from
#   failed ones, the look under the hand with its set-backs, the guarded place and up to two retries per
#   insertion try (a camera under the hand the paper's cell lacks).
# suite: about 2.4 h of one core with models/general.pt at the default counts (docs/results/general-full: 8,585 s
#   over its six parts).
name: full
base: aligned
goal_prior_mm: 20
avoid_failed_grasp_mm: 15
avoid_memory: 4
in_hand_look: true
place_search_mm: 2.8
reject_mismatch_pct: 4
reject_height_mm: 3
grasp_retries: 2
