"""How a model acts: the fully-convolutional planner that turns the nets' dense maps into a grasp and a place
(:class:`PickPlacePolicy`, the paper's Fig. 4; built with a :class:`PolicyOptions`, a :class:`GeometryOptions` and
:class:`PolicyKeys`, :mod:`.options`), the exploration schedule around it during collection
(:mod:`.exploration`), and the image-based additions of ours it may use: the goal prior's template matching
(:mod:`.goal_match`) and the place alignment from the heightmaps (:mod:`.place_alignment`).
"""
from torchrl_pp.policy.exploration import PickPlaceExploration, RandomPickPlacePolicy
from torchrl_pp.policy.goal_match import goal_matches, goal_template, match_map, match_template
from torchrl_pp.policy.inference import (
    DEFAULT_OPENINGS,
    EXPLORATIONS,
    PICK_PLACE_SCORE,
    PSI,
    SELECTIONS,
    XI,
    XI_P,
    PickPlacePolicy,
    gumbel_topk,
    jaws_inside_bin,
    safe_grasp_mask,
    safe_place_mask,
)
from torchrl_pp.policy.options import GeometryOptions, PolicyKeys, PolicyOptions
from torchrl_pp.policy.place_alignment import align_place_pose

__all__ = [
    "PickPlacePolicy", "PolicyOptions", "GeometryOptions", "PolicyKeys", "DEFAULT_OPENINGS", "PSI", "XI_P", "XI", "PICK_PLACE_SCORE", "jaws_inside_bin",
    "safe_grasp_mask", "safe_place_mask", "gumbel_topk", "SELECTIONS", "EXPLORATIONS",
    "RandomPickPlacePolicy", "PickPlaceExploration",
    "goal_template", "match_map", "match_template", "goal_matches",
    "align_place_pose",
]
