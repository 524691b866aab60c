"""``CellOptions``: the cell's options of ours, those a :class:`~torchrl_pp.envs.PickPlaceEnv` fixes when it is built.

The paper's cell has none of them; each is off by default. They are the simulator's side of a
:class:`~torchrl_pp.config.profile.Profile`, which holds them in mm and percent and gives them in metres and
shares (:meth:`Profile.env_kwargs <torchrl_pp.config.profile.Profile.env_kwargs>`): ``CellOptions(**profile.env_kwargs())``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

__all__ = ["CellOptions", "CELL_OPTION_NAMES"]


@dataclass(frozen=True)
class CellOptions:
    """What the cell does besides the paper's pick-and-place, fixed for an env's lifetime (checked when made).

    Attributes:
        fine_images: also observe every image's height channel this many times finer (3: 1.04 mm
            pixels), as ``fine_grasp_image``, ``fine_place_image`` and ``fine_goal_image``, for the
            place alignment (:mod:`torchrl_pp.policy.place_alignment`); 1 (default): not. The other
            observations are the same with or without them.
        in_hand_look: after the lift, raise the hand to :data:`~torchrl_pp.envs.pick_place_env.IN_HAND_LOOK_Z`
            and take a picture of the held object from under it (:class:`~torchrl_pp.envs.camera.InHandCamera`),
            and move the place by laying its silhouette onto the goal's object
            (:func:`~torchrl_pp.envs.in_hand_alignment.refine_place_in_hand`: images only, no ground truth;
            ours, the paper's cell has no such camera). The refinement reads the fine pictures where
            there are some (``fine_images``). The look's noise has a stream of its own: the env's draws are the
            same with or without (the place, and so what follows, may differ); the action's
            diagnostic (``last_diag``) gains ``look_aligned``, ``look_shift_mm``, ``look_turn_deg``,
            ``look_mismatch``, ``look_tilt_deg``, ``look_height_mm`` and ``goal_height_mm`` (the held
            object's height and the goal's object's, for ``reject_height``), and the env's
            ``last_in_hand_picture`` keeps the picture.
        place_search: a guarded place out to this radius (m, at most 0.01; 0, the default: the paper's place).
            Ours, for tight fits such as the peg board's holes: the place's last 3 cm are slower and stop at
            a lighter touch, and where the action says how much higher the object should rest than it
            lay (``action.place_rise``, :class:`~torchrl_pp.policy.inference.PickPlacePolicy` with
            ``align_place``; images only) and the descent stops more than
            :data:`~torchrl_pp.envs.pick_place_env.PLACE_SEARCH_MARGIN` above that (or above where the place
            image puts the jaws' pads, :func:`~torchrl_pp.geometry.pad_floor_height`, if that is higher), the
            hand searches a spiral around the place for a point where it goes deeper
            (:meth:`~torchrl_pp.envs.gripper.ParallelGripper.place`). ``last_diag`` gains
            ``search_probes``, ``search_found`` and ``contact_above_mm`` (the first stop above the
            expected height).
        reject_mismatch: with ``in_hand_look``, where the look's best fit still differs from the goal's
            object on more than this share of the pixels (in [0, 1); another object than the goal's: measured
            on the shipped model's clutter insertion, the goal's objects 0.003-0.035, 14 of 19 others above
            0.05), the hand sets the object back down where it took it and does not place
            (``next.grasp_rejected`` true, an observation only with the option on; ``last_diag["rejected"]``;
            0, the default: never; ours, for evaluation: the grasp's reward stays the grasp's). A look that
            cannot tell (no fit, a hanging object) rejects nothing.
        reject_height: with ``in_hand_look``, also set back an object whose height differs from the
            goal's object's by more than this (m, at most 0.1; 0, the default: not): the look's silhouette does
            not tell undersides alike (a triangular prism on its side and a cube, a hexagon and a cylinder),
            their heights do (:func:`~torchrl_pp.envs.in_hand_alignment.held_height`, images and the TCP's
            height only; measured on the shipped model's clutter insertion, the goal's objects within
            1.8 mm, 4 of the 5 others the silhouette passes 4.8 mm or more off); ours, for evaluation,
            as ``reject_mismatch``.

    Raises:
        ValueError: a value out of its range, or a set-back without ``in_hand_look``.

    Examples:
        >>> CellOptions(in_hand_look=True, reject_mismatch=0.04, fine_images=3).reject_mismatch
        0.04
        >>> CellOptions(reject_height=0.003)
        Traceback (most recent call last):
        ...
        ValueError: reject_height needs in_hand_look=True: only the look under the hand sees the held object's underside
    """

    fine_images: int = 1
    in_hand_look: bool = False
    place_search: float = 0.0
    reject_mismatch: float = 0.0
    reject_height: float = 0.0

    def __post_init__(self):
        reject_mismatch, reject_height = self.reject_mismatch, self.reject_height
        if not 0.0 <= float(reject_mismatch) < 1.0:
            raise ValueError(f"reject_mismatch must be a share in [0, 1) (0: off), got {reject_mismatch!r}")
        if reject_mismatch and not self.in_hand_look:
            raise ValueError("reject_mismatch needs in_hand_look=True: only the look under the hand tells the held object")
        if not 0.0 <= float(reject_height) <= 0.1:
            raise ValueError(f"reject_height must be a height in [0, 0.1] m (0: off), got {reject_height!r}")
        if reject_height and not self.in_hand_look:
            raise ValueError("reject_height needs in_hand_look=True: only the look under the hand sees the held object's underside")
        if not 0.0 <= float(self.place_search) <= 0.01:
            raise ValueError(f"place_search must be a radius in [0, 0.01] m (0: off), got {self.place_search!r}")
        if int(self.fine_images) < 1:
            raise ValueError(f"fine_images must be a factor >= 1 (1: none, 3: 1.04 mm pixels), got {self.fine_images!r}")
        for name, kind in (("fine_images", int), ("in_hand_look", bool), ("place_search", float),
                           ("reject_mismatch", float), ("reject_height", float)):
            object.__setattr__(self, name, kind(getattr(self, name)))


# the keywords of PickPlaceEnv that are CellOptions fields (PickPlaceEnv(in_hand_look=True) still works)
CELL_OPTION_NAMES = tuple(f.name for f in dataclasses.fields(CellOptions))
