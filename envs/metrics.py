"""Ground-truth placement metrics: symmetry-aware translation/rotation error and the toppled flag.

Poses are ``(x, y, theta)`` in one bin's frame (metres, radians, :mod:`torchrl_pp.geometry`);
the errors are reported in millimetres and degrees. The rotation error is taken modulo the
object's rotational symmetry ``2 pi / order`` (order 0: rotationally symmetric, error 0).

Examples:
    >>> import math
    >>> placement_error((0.01, 0.02, 0.3), (0.01, 0.02, 0.3), symmetry=1)
    (0.0, 0.0)
    >>> placement_error((0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0), symmetry=4)[1] < 1e-9
    True
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

from torchrl_pp.geometry import rotation_error

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["placement_error", "rotation_error", "is_toppled", "TOPPLE_TILT"]

TOPPLE_TILT = math.radians(25.0)  # tilt of the object's z axis beyond which it counts as toppled


def placement_error(pose: Sequence[float], goal_pose: Sequence[float], *, symmetry: int = 1) -> tuple[float, float]:
    """``(mm, deg)`` error of an object pose ``(x, y, theta)`` against its goal pose."""
    mm = 1000.0 * math.hypot(pose[0] - goal_pose[0], pose[1] - goal_pose[1])
    deg = math.degrees(rotation_error(pose[2], goal_pose[2], symmetry=symmetry))
    return mm, deg


def is_toppled(tilt: float, *, threshold: float = TOPPLE_TILT) -> bool:
    """Whether an object whose z axis is ``tilt`` radians off vertical no longer rests flat."""
    return bool(tilt > threshold)
