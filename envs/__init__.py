"""The simulator side of torchrl-pp: a SAPIEN two-bin cell as a TorchRL environment.

Importing this package imports SAPIEN; ``import torchrl_pp`` alone never does.

Examples:
    >>> from torchrl_pp.envs import PickPlaceEnv, OraclePolicy
    >>> env = PickPlaceEnv(num_objects=2, noise=False, seed=0)
    >>> env.rollout(1, OraclePolicy())["next", "grasp_success"].shape
    torch.Size([1, 1])
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from .camera import DepthNoise, TopDownCamera
from .cell import BIN_CENTERS, Cell
from .cell_options import CellOptions
from .goals import Goal, GoalDatabase, GoalObject, format_layout, load_layout, parse_layout
from .gripper import OPENINGS, ParallelGripper
from .metrics import is_toppled, placement_error, rotation_error
from .objects import OBJECT_SETS, ObjectSpec, load_mesh_folder, make_object_set
from .oracle import OraclePolicy, PerturbedOraclePolicy, oracle_action
from .pick_place_env import GOAL_MODES, PickPlaceEnv

if TYPE_CHECKING:
    from pathlib import Path
    from typing import Any

__all__ = [
    "PickPlaceEnv", "CellOptions", "OraclePolicy", "PerturbedOraclePolicy", "oracle_action", "Cell", "BIN_CENTERS", "ParallelGripper", "OPENINGS",
    "TopDownCamera", "DepthNoise", "Goal", "GoalObject", "GoalDatabase", "parse_layout", "load_layout",
    "format_layout", "placement_error", "rotation_error", "is_toppled", "ObjectSpec", "make_object_set",
    "load_mesh_folder", "OBJECT_SETS", "GOAL_MODES", "render_demo",
]


def render_demo(*args: Any, **kwargs: Any) -> Path:
    """See :func:`torchrl_pp.envs.demo.render_demo`."""
    from .demo import render_demo as _r

    return _r(*args, **kwargs)
