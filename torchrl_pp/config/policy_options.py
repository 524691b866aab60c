"""The inference's options as one checked object, in the policy's units (metres, radians, counts).

:class:`PolicyOptions` is what :class:`~torchrl_pp.policy.inference.PickPlacePolicy` takes (``options=``) for how
it chooses: the rotations, the proposals and the selection among them, the Window Match NN's re-ranking, the
place alignment, the avoided grasps and the goal prior. A :class:`~torchrl_pp.config.profile.Profile` (mm and
degrees, the user-facing object) builds one with :meth:`Profile.policy_options
<torchrl_pp.config.profile.Profile.policy_options>`; a recipe's ``policy`` section with :meth:`PolicyOptions.from_recipe`.
Built or copied (:meth:`PolicyOptions.replace`), the options are checked: a bad value is a one-line
:class:`~torchrl_pp.errors.UserError` that names the field and the fix. Free of torch, as the rest of
:mod:`torchrl_pp.config`.

Examples:
    >>> o = PolicyOptions(rotations=5, num_proposals=10, goal_prior=0.02)
    >>> o.num_proposals, o.replace(selection="sample").selection, o.goal_prior
    (10, 'sample', 0.02)
    >>> PolicyOptions(align_candidates=0)
    Traceback (most recent call last):
    ...
    torchrl_pp.errors.UserError: PolicyOptions.align_candidates=0 is below 1. Fix: write align_candidates=1 (the chosen grasp only) or more, e.g. 8
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from torchrl_pp.config.fields import doc_field as _f
from torchrl_pp.errors import UserError

__all__ = ["PolicyOptions", "SELECTIONS", "option_error"]

SELECTIONS = ("greedy", "sample", "random")  # torchrl_pp.policy.inference.SELECTIONS (no torch here)




def option_error(owner: str, name: str, value: object, what: str, fix: str) -> UserError:
    """The one-line error of a bad option: ``OWNER.NAME=VALUE WHAT. Fix: FIX``.

    Examples:
        >>> str(option_error("PolicyOptions", "alpha", float("nan"), "is not a number", "write alpha=6"))
        'PolicyOptions.alpha=nan is not a number. Fix: write alpha=6'
    """
    shown = f"{value:g}" if isinstance(value, float) else repr(value) if isinstance(value, str) else str(value)
    return UserError(f"{owner}.{name}={shown} {what}.", fix)


def _number(owner: str, name: str, value, kind: type, fix: str):
    """``value`` as ``kind`` (``int``/``float``/``bool``, as the policy's keywords used to coerce it); a one-line error
    where it is no number or, for a float, not finite."""
    try:
        out = kind(value)
    except (TypeError, ValueError):
        raise option_error(owner, name, value, f"is not {'an' if kind is int else 'a'} {kind.__name__}", fix) from None
    if kind is float and not math.isfinite(out):
        raise option_error(owner, name, out, "is not a finite number", fix)
    return out


def _angles(owner: str, name: str, value, low: int, fix: str):
    """A rotation count (an ``int`` >= ``low``) or the angles themselves (a sequence or 1-D tensor, kept as a tuple
    of floats, rad)."""
    if isinstance(value, int) and not isinstance(value, bool):
        if value < low:
            raise option_error(owner, name, value, f"is below {low}", fix)
        return value
    try:
        angles = tuple(float(a) for a in (value.reshape(-1).tolist() if hasattr(value, "reshape") else value))
    except (TypeError, ValueError):
        raise option_error(owner, name, value, "is neither a count nor a sequence of angles (rad)", fix) from None
    if not angles or not all(math.isfinite(a) for a in angles):
        raise option_error(owner, name, angles, "is not a non-empty sequence of finite angles (rad)", fix)
    return angles


@dataclass(frozen=True)
class PolicyOptions:
    """How :class:`~torchrl_pp.policy.inference.PickPlacePolicy` chooses an action, in metres, radians and counts.

    The defaults are the paper's inference (every addition of ours off). Frozen: copy with :meth:`replace`. The
    policy's ``selection`` attribute starts as this one's and stays a plain attribute (an exploration schedule
    switches it between calls); every other field is read-only on the policy (``policy.goal_prior`` reads
    ``policy.options.goal_prior``).

    Examples:
        >>> PolicyOptions().num_proposals, PolicyOptions(rotations=[0.0, 0.5]).rotations
        (200, (0.0, 0.5))
        >>> PolicyOptions(goal_prior=-0.01)
        Traceback (most recent call last):
        ...
        torchrl_pp.errors.UserError: PolicyOptions.goal_prior=-0.01 is not a distance >= 0 m. Fix: write goal_prior=0 (off) or e.g. 0.02
    """

    # -- the angles and the proposals (the paper's Fig. 4)
    rotations: int | tuple[float, ...] = _f(37, "Grasp angles: a count over the half turn (geometry.default_rotations) or the angles themselves, rad.")
    place_rotations: int | tuple[float, ...] | None = _f(None, "Place angles: a count over the full turn (geometry.full_turn_rotations) or the angles, rad; None or 0: the grasp's (the paper).")
    num_proposals: int = _f(200, "N grasp and N place proposals, a count (1 with greedy selection: the paper's separated system, top-1 each).")
    alpha: float = _f(6.0, "Proposal sharpness, p ∝ psi^alpha and xi_p^alpha (dimensionless; the paper: 6).")
    selection: str = _f("greedy", "Choice among the N x N pairs: greedy (argmax psi * xi), sample (∝ psi * xi) or random (uniform).")
    # -- the Window Match NN's re-ranking (ours)
    rerank_top: int = _f(0, "Greedy: the K best pairs by psi * xi re-scored by the nets' Window Match NN, a count (0: off, the paper).")
    rerank_merge_weight: float = _f(0.0, "Re-ranked pairs score log psi + w log xi + log xi_w: w, dimensionless (0: xi_w replaces xi).")
    # -- the place alignment (ours)
    align_place: bool = _f(False, "Greedy: refine the chosen place by laying the grasp image's heights onto the object the goal adds.")
    align_turn_deg: float = _f(180.0, "The alignment's search half width in turn about the nets' place, degrees in 0..180 (180: every turn).")
    align_candidates: int = _f(1, "With align_place, grasps tried in all where a fit fails its check, a count (1: the chosen pair only).")
    # -- the avoided grasps (ours)
    avoid_failed_grasp: float = _f(0.0, "After a failed or set-back grasp, no grasp within this distance of it, metres (0: off, the paper).")
    avoid_memory: int = _f(1, "With avoid_failed_grasp, the failed grasps since the last success kept away from, a count.")
    # -- the goal prior (ours)
    goal_prior: float = _f(0.0, "Keep the grasps within this distance of the goal's object's best match in the grasp image, metres (0: off).")
    goal_prior_matches: int = _f(3, "With goal_prior, the best matches tried in turn, a count.")

    def __post_init__(self):
        own = type(self).__name__

        def put(name, value):
            object.__setattr__(self, name, value)

        def number(name, kind, fix):
            put(name, _number(own, name, getattr(self, name), kind, fix))

        def at_least(name, low, what, fix):
            if getattr(self, name) < low:
                raise option_error(own, name, getattr(self, name), what or f"is below {low}", fix)

        put("rotations", _angles(own, "rotations", self.rotations, 1, "write rotations=37 (the paper) or a count >= 1"))
        if self.place_rotations is not None:
            put("place_rotations", _angles(own, "place_rotations", self.place_rotations, 0,
                                           "write place_rotations=None (the grasp's angles) or a count, e.g. 81"))
        number("num_proposals", int, "write num_proposals=200 (the paper) or 1 (separated)")
        at_least("num_proposals", 1, None, "write num_proposals=200 (the paper) or 1 (separated)")
        number("alpha", float, "write alpha=6 (the paper)")
        if self.selection not in SELECTIONS:
            raise option_error(own, "selection", self.selection, "is not a selection",
                               "write selection=" + ", ".join(SELECTIONS[:-1]) + " or " + SELECTIONS[-1])
        number("rerank_top", int, "write rerank_top=0 (off) or a count of pairs, e.g. 200")
        at_least("rerank_top", 0, None, "write rerank_top=0 (off) or a count of pairs, e.g. 200")
        number("rerank_merge_weight", float, "write rerank_merge_weight=1 (or 0)")
        put("align_place", bool(self.align_place))
        number("align_turn_deg", float, "write align_turn_deg=180 (every turn) or e.g. 30")
        if not 0.0 <= self.align_turn_deg <= 180.0:
            raise option_error(own, "align_turn_deg", self.align_turn_deg, "is not a half width in 0..180 degrees",
                               "write align_turn_deg=180 (every turn) or e.g. 30")
        number("align_candidates", int, "write align_candidates=1 (the chosen grasp only) or more, e.g. 8")
        at_least("align_candidates", 1, None, "write align_candidates=1 (the chosen grasp only) or more, e.g. 8")
        number("avoid_failed_grasp", float, "write avoid_failed_grasp=0 (off) or e.g. 0.015")
        at_least("avoid_failed_grasp", 0.0, "is not a distance >= 0 m", "write avoid_failed_grasp=0 (off) or e.g. 0.015")
        number("avoid_memory", int, "write avoid_memory=1 (the last failed grasp) or e.g. 4")
        at_least("avoid_memory", 1, "is below 1 (the failed grasps kept away from)", "write avoid_memory=1 (the last failed grasp) or e.g. 4")
        number("goal_prior", float, "write goal_prior=0 (off) or e.g. 0.02")
        at_least("goal_prior", 0.0, "is not a distance >= 0 m", "write goal_prior=0 (off) or e.g. 0.02")
        number("goal_prior_matches", int, "write goal_prior_matches=3")
        at_least("goal_prior_matches", 1, None, "write goal_prior_matches=3")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The fields' names, in order.

        Examples:
            >>> PolicyOptions.field_names()[:3]
            ('rotations', 'place_rotations', 'num_proposals')
        """
        return tuple(f.name for f in dataclasses.fields(cls))

    def replace(self, **changes: object) -> "PolicyOptions":
        """A checked copy with ``changes``; an unknown field is a one-line error listing the known ones.

        Examples:
            >>> PolicyOptions().replace(num_proposals=1, selection="greedy").num_proposals
            1
        """
        unknown = [k for k in changes if k not in self.field_names()]
        if unknown:
            raise UserError(f"unknown policy option '{unknown[0]}'.", "known options: " + ", ".join(self.field_names()))
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_recipe(cls, policy: object, **changes: object) -> "PolicyOptions":
        """The options a recipe's ``policy`` section trains and selects checkpoints with (a
        :class:`~torchrl_pp.config.recipe.PolicyConfig`, or any object with its fields; not imported here, the recipe
        module imports the profiles): its rotations, proposals, alpha, re-ranking and alignment
        (``place_rotations=0``: the grasp's angles), with ``changes`` over them (e.g. ``selection="sample"``).

        Examples:
            >>> from torchrl_pp.config.recipe import PolicyConfig
            >>> o = PolicyOptions.from_recipe(PolicyConfig(proposals=50, align_place=True), selection="sample")
            >>> o.num_proposals, o.align_place, o.selection, o.place_rotations
            (50, True, 'sample', 0)
        """
        return cls(rotations=policy.rotations, place_rotations=policy.place_rotations, num_proposals=policy.proposals,
                   alpha=policy.alpha, rerank_top=policy.rerank_top, rerank_merge_weight=policy.rerank_merge_weight,
                   align_place=policy.align_place, align_candidates=policy.align_candidates).replace(**changes)

    def help_lines(self) -> list[str]:
        """``  NAME (default D): doc`` for every field.

        Examples:
            >>> PolicyOptions().help_lines()[10].split(":")[0]
            '  avoid_failed_grasp (default 0.0)'
        """
        return [f"  {f.name} (default {f.default!r}): {f.metadata['help']}" for f in dataclasses.fields(self)]
