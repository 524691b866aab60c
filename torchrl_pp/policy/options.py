"""What :class:`~torchrl_pp.policy.inference.PickPlacePolicy` is built with besides its nets, as three frozen objects:

* :class:`~torchrl_pp.config.policy_options.PolicyOptions` (re-exported here): how it chooses (rotations,
  proposals, selection, re-ranking, alignment, avoided grasps, goal prior), in metres; a
  :class:`~torchrl_pp.config.profile.Profile` builds it (``profile.policy_options()``);
* :class:`GeometryOptions`: the cell it plans in (the gripper's openings and jaws, the bin, the images' pixel),
  which decides the safe cells;
* :class:`PolicyKeys`: the tensordict keys it reads and writes.

Each is checked where it is built: a bad value is a one-line :class:`~torchrl_pp.errors.UserError`.

Examples:
    >>> g = GeometryOptions(openings=(0.05,))
    >>> g.openings, g.release_opening, PolicyKeys().actions[0]
    ((0.05,), 0.05, ('action', 'grasp_pose'))
    >>> GeometryOptions(pixel_size=0)
    Traceback (most recent call last):
    ...
    torchrl_pp.errors.UserError: GeometryOptions.pixel_size=0 is not a length > 0 m. Fix: write pixel_size=0.003125 (the paper's 3.125 mm)
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Sequence

from torchrl_pp import geometry as geo
from torchrl_pp.config.policy_options import PolicyOptions, option_error
from torchrl_pp.errors import UserError
from torchrl_pp.keys import (FINE_GOAL_IMAGE, FINE_GRASP_IMAGE, FINE_PLACE_IMAGE, GOAL_IMAGE, GRASP_IMAGE,
                             GRASP_POSE, GRASP_PRIMITIVE, GRASP_REJECTED, GRASP_SUCCESS, PLACE_IMAGE, PLACE_POSE, PLACE_RISE)

__all__ = ["PolicyOptions", "GeometryOptions", "PolicyKeys", "JAW_THICKNESS", "JAW_LENGTH",
           "PSI", "XI_P", "XI", "PICK_PLACE_SCORE"]

JAW_THICKNESS = geo.FINGER_THICKNESS + 0.002  # m: the env's fingers plus a 2 mm margin
JAW_LENGTH = geo.FINGER_WIDTH          # m: finger extent across the closing direction

# Diagnostics the policy writes next to the action (root keys, shape (1,), float32).
PSI = "psi"                            # grasp reward sigmoid of the chosen grasp
XI_P = "xi_p"                          # Place-NN pre-estimate of the chosen place
XI = "xi"                              # Merge-NN place reward of the chosen pair
PICK_PLACE_SCORE = "pick_place_score"  # psi * xi of the chosen pair


def _f(default, help: str):
    return field(default=default, metadata={"help": help})


def _replace(obj, **changes):
    names = [f.name for f in dataclasses.fields(obj)]
    unknown = [k for k in changes if k not in names]
    if unknown:
        raise UserError(f"unknown {type(obj).__name__} field '{unknown[0]}'.", "known fields: " + ", ".join(names))
    return dataclasses.replace(obj, **changes)


@dataclass(frozen=True)
class GeometryOptions:
    """The cell the policy plans in: which cells are safe (the jaws stay in the bin) and how pixels map to metres.

    Examples:
        >>> GeometryOptions().release_opening, GeometryOptions(place_opening=0.06).release_opening
        (0.086, 0.06)
        >>> GeometryOptions(openings=())
        Traceback (most recent call last):
        ...
        torchrl_pp.errors.UserError: GeometryOptions.openings=() is not one opening > 0 m or more. Fix: write openings=(0.025, 0.05, 0.07, 0.086) (one per grasp primitive)
    """

    openings: Sequence[float] = _f(geo.OPENINGS, "Pre-shaped gripper openings, metres, one per grasp primitive.")
    place_opening: float | None = _f(None, "Opening of the place's safety check (the gripper opens to release), metres; None: the largest opening.")
    jaw_thickness: float = _f(JAW_THICKNESS, "Jaw extent outside the opening, along the closing direction, metres.")
    jaw_length: float = _f(JAW_LENGTH, "Jaw extent across the closing direction, metres.")
    bin_half_size: float = _f(geo.BIN_HALF_SIZE, "Half the bin's inner side, metres.")
    mask_unsafe: bool = _f(True, "Exclude the cells whose jaws would leave the bin (the fast path's first saving needs it).")
    pixel_size: float = _f(geo.PIXEL_SIZE, "Metres per pixel of the nets' images.")

    def __post_init__(self):
        own = type(self).__name__
        fix = f"write openings={tuple(geo.OPENINGS)} (one per grasp primitive)"
        try:
            openings = tuple(float(o) for o in self.openings)
        except (TypeError, ValueError):
            raise option_error(own, "openings", self.openings, "is not a sequence of openings (m)", fix) from None
        if not openings or not all(math.isfinite(o) and o > 0 for o in openings):
            raise option_error(own, "openings", openings, "is not one opening > 0 m or more", fix)
        object.__setattr__(self, "openings", openings)
        if self.place_opening is not None:
            self._length("place_opening", "write place_opening=None (the largest opening) or e.g. 0.086")
        self._length("jaw_thickness", f"write jaw_thickness={JAW_THICKNESS:g}", low_inclusive=True)
        self._length("jaw_length", f"write jaw_length={JAW_LENGTH:g}", low_inclusive=True)
        self._length("bin_half_size", f"write bin_half_size={geo.BIN_HALF_SIZE:g} (the 24 cm bin)")
        self._length("pixel_size", f"write pixel_size={geo.PIXEL_SIZE:g} (the paper's 3.125 mm)")
        object.__setattr__(self, "mask_unsafe", bool(self.mask_unsafe))

    def _length(self, name: str, fix: str, *, low_inclusive: bool = False):
        v = getattr(self, name)
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise option_error(type(self).__name__, name, v, "is not a length (m)", fix) from None
        if not (math.isfinite(v) and (v >= 0 if low_inclusive else v > 0)):
            raise option_error(type(self).__name__, name, v, f"is not a length {'>=' if low_inclusive else '>'} 0 m", fix)
        object.__setattr__(self, name, v)

    @property
    def release_opening(self) -> float:
        """The place's safety-check opening, metres: :attr:`place_opening`, else the largest opening."""
        return max(self.openings) if self.place_opening is None else self.place_opening

    @property
    def jaw_kwargs(self) -> dict:
        """The jaw and bin keywords of :func:`~torchrl_pp.geometry.jaws_inside_bin`."""
        return dict(jaw_thickness=self.jaw_thickness, jaw_length=self.jaw_length, bin_half_size=self.bin_half_size)

    def replace(self, **changes: object) -> "GeometryOptions":
        """A checked copy with ``changes`` (an unknown field is a one-line error)."""
        return _replace(self, **changes)


@dataclass(frozen=True)
class PolicyKeys:
    """The tensordict keys the policy reads (the images, the last grasp's outcome) and writes (the action, the scores).

    Examples:
        >>> PolicyKeys(psi="grasp_psi").infos
        ('grasp_psi', 'xi_p', 'xi', 'pick_place_score')
    """

    grasp_image: object = _f(GRASP_IMAGE, "The grasp bin's image (C, H, W), read.")
    place_image: object = _f(PLACE_IMAGE, "The place bin's image before the place, read.")
    goal_image: object = _f(GOAL_IMAGE, "The goal image of the place bin, read.")
    fine_grasp_image: object = _f(FINE_GRASP_IMAGE, "The grasp image's finer picture, read where present (alignment, goal prior).")
    fine_place_image: object = _f(FINE_PLACE_IMAGE, "The place image's finer picture, read where present.")
    fine_goal_image: object = _f(FINE_GOAL_IMAGE, "The goal image's finer picture, read where present.")
    grasp_success: object = _f(GRASP_SUCCESS, "Whether the last grasp held its object, read (avoided grasps).")
    grasp_rejected: object = _f(GRASP_REJECTED, "Whether the cell set the last grasp's object back, read where present.")
    grasp_pose: object = _f(GRASP_POSE, "The grasp pose (4,) x, y, z (m), theta (rad), written.")
    grasp_primitive: object = _f(GRASP_PRIMITIVE, "The grasp primitive () int64, written.")
    place_pose: object = _f(PLACE_POSE, "The place pose (4,), written.")
    place_rise: object = _f(PLACE_RISE, "How much higher the goal shows the object than the grasp image (1,), m, written with align_place.")
    psi: object = _f(PSI, "The chosen grasp's reward psi (1,), written.")
    xi_p: object = _f(XI_P, "The Place NN's pre-estimate of the chosen place (1,), written.")
    xi: object = _f(XI, "The Merge NN's reward of the chosen pair (1,), written.")
    score: object = _f(PICK_PLACE_SCORE, "psi * xi of the chosen pair (1,), written.")

    @property
    def images(self) -> tuple:
        """``(grasp, place, goal)`` image keys."""
        return (self.grasp_image, self.place_image, self.goal_image)

    @property
    def fine_images(self) -> tuple:
        """``(grasp, place, goal)`` fine-picture keys."""
        return (self.fine_grasp_image, self.fine_place_image, self.fine_goal_image)

    @property
    def actions(self) -> tuple:
        """``(grasp_pose, grasp_primitive, place_pose)`` keys."""
        return (self.grasp_pose, self.grasp_primitive, self.place_pose)

    @property
    def infos(self) -> tuple:
        """``(psi, xi_p, xi, score)`` keys."""
        return (self.psi, self.xi_p, self.xi, self.score)

    def replace(self, **changes: object) -> "PolicyKeys":
        """A copy with ``changes`` (an unknown field is a one-line error)."""
        return _replace(self, **changes)
