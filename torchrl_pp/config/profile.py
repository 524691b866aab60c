"""Inference and cell profiles: every option of how a trained model acts, in one checked object.

A :class:`Profile` holds what ``eval`` and ``infer`` used to take as a dozen flags and
:class:`~torchrl_pp.policy.inference.PickPlacePolicy` / :class:`~torchrl_pp.envs.PickPlaceEnv` as keywords: the
proposals and the selection, the Window Match NN's re-ranking, the place alignment and its candidates, the
goal prior, the avoided grasps, the look under the hand, the guarded place, the set-backs and the retries.
Each field has a one-line doc and the units a person uses (mm, degrees, percent); :meth:`Profile.check`
validates them all in one place, with one-line errors that name the field and the fix.

Named profiles ship in ``torchrl_pp/config/profiles/`` (``torchrl-pp eval --help`` lists them):

* ``paper``: the paper's cell: the nets alone choose one grasp and one place, one action per try;
* ``aligned``: ``paper`` plus our place alignment with up to 8 grasps tried (images only, no extra camera);
* ``full``: every addition of ours that helps: ``aligned`` plus the goal prior, the avoided grasps, the look
  under the hand, the guarded place, the set-backs and two retries.

A YAML file of fields is a profile too; ``base: NAME`` starts it from a named one. Fields left ``None``
(``proposals``, ``place_rotations``, ``rerank_top``, ``rerank_merge_weight``) take the model's recipe values
when the profile is resolved against a model (:meth:`Profile.resolve`). A model file carries its default
profile (:func:`model_profile`); ``eval`` and ``infer`` use it unless told ``--profile NAME|FILE``, with dotted
overrides such as ``profile.goal_prior_mm=25``.

Examples:
    >>> p = load_profile("full", ["profile.goal_prior_mm=25"])
    >>> p.name, p.goal_prior_mm, p.policy_options().goal_prior
    ('full', 25.0, 0.025)
    >>> p.env_kwargs()["place_search"], p.env_kwargs()["fine_images"]
    (0.0028, 3)
    >>> Profile(reject_height_mm=3.0)
    Traceback (most recent call last):
    ...
    torchrl_pp.errors.UserError: profile.reject_height_mm=3 needs profile.in_hand_look=true: only the look under the hand sees the held object. Fix: add profile.in_hand_look=true, or write profile.reject_height_mm=0
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import yaml

from torchrl_pp.config.policy_options import SELECTIONS, PolicyOptions
from torchrl_pp.config.fields import doc_field as _f
from torchrl_pp.errors import UserError

__all__ = ["Profile", "load_profile", "profile_names", "profile_summaries", "profile_fields_help", "model_profile",
           "recipe_profile", "from_tree",
           "PROFILE_DIR", "LEGACY_FLAGS", "legacy_flag_error", "SELECTIONS"]

PROFILE_DIR = Path(__file__).with_name("profiles")
SHIPPED = ("paper", "aligned", "full")
# fields that are the model's own (its recipe's) until a profile sets them
MODEL_FIELDS = ("proposals", "place_rotations", "rerank_top", "rerank_merge_weight")  # the shipped profiles, each the one before plus additions of ours




@dataclass
class Profile:
    """How a trained model acts: the inference's options and the cell's, in the units a person uses.

    The defaults are the paper's cell (every addition of ours off); ``None`` takes the model's recipe value
    when the profile is resolved against a model. Built, copied (:func:`dataclasses.replace`) or loaded, a
    profile is checked (:meth:`check`): a bad value is a one-line :class:`~torchrl_pp.errors.UserError`.

    Examples:
        >>> p = Profile(align_place=True, align_candidates=8)
        >>> p.policy_options().align_candidates, p.env_kwargs()["fine_images"]
        (8, 3)
        >>> Profile(goal_prior_mm=-1)
        Traceback (most recent call last):
        ...
        torchrl_pp.errors.UserError: profile.goal_prior_mm=-1 is not a distance in 0..100 mm. Fix: write profile.goal_prior_mm=0 (off) or e.g. 20
    """

    name: str = _f("custom", "What the profile is called; the reports say it.")
    # -- the nets' choice (the paper's inference)
    proposals: int | None = _f(None, "N grasp and N place proposals merged (1: the separated system; empty: the model's recipe, the paper 200).")
    selection: str = _f("greedy", "Selection among the N x N pairs: greedy (argmax psi * xi, the paper's for use), sample (∝ psi * xi) or random.")
    place_rotations: int | None = _f(None, "Place angles over the full turn, e.g. 81 (0: the grasp's half turn, the paper; empty: the model's recipe).")
    rerank_top: int | None = _f(None, "Greedy: re-rank this many best pairs with the model's Window Match NN (ours; 0: off; empty: the model's recipe).")
    rerank_merge_weight: float | None = _f(None, "Re-ranked pairs score log psi + w log xi + log xi_w (empty: the model's recipe).")
    # -- the place alignment (ours, images only)
    align_place: bool = _f(False, "Greedy: lay the grasp image's heights onto the object the goal adds and move the place to match, over every turn (ours).")
    align_fine: int = _f(3, "The cameras also render heights this many times finer (3: 1.04 mm pixels), read by the alignment, the goal prior and the look under the hand (1: the nets' 3.125 mm images).")
    align_candidates: int = _f(1, "With align_place, grasps tried in all: where the chosen grasp's fit fails, the next grasps of the ranking are aligned in turn (1: the chosen grasp only).")
    align_turn_deg: float = _f(180.0, "With align_place, the alignment's search half width in turn about the nets' place, degrees (180: every turn).")
    # -- which object and where to grasp (ours)
    goal_prior_mm: float = _f(0.0, "Keep the grasps within this distance (mm) of where the goal's object's heights match best in the grasp image (ours; 0: off, the paper; e.g. 20).")
    goal_prior_matches: int = _f(3, "With goal_prior_mm, the best matches tried in turn where a failed grasp was remembered near the first.")
    avoid_failed_grasp_mm: float = _f(0.0, "After a failed grasp, keep the next grasp this far (mm) from it (ours; 0: off, the paper; e.g. 15).")
    avoid_memory: int = _f(1, "With avoid_failed_grasp_mm, keep away from each of the last this many failed grasps since a successful one.")
    # -- the cell (ours; the paper's cell has none of these)
    in_hand_look: bool = _f(False, "After the lift, look at the held object from under the hand and move the place so its silhouette lands on the goal's (ours: a camera the paper's cell lacks).")
    place_search_mm: float = _f(0.0, "A guarded place: the last 3 cm slower and lighter, and where it stops above the height the aligned plan expects, a spiral search out to this radius, mm (ours; 0: off, the paper's place; e.g. 2.8; needs align_place).")
    reject_mismatch_pct: float = _f(0.0, "With in_hand_look, set the held object back where its silhouette still differs from the goal's object on more than this percentage of its pixels (ours; 0: off; e.g. 4).")
    reject_height_mm: float = _f(0.0, "With in_hand_look, also set back a held object whose height differs from the goal's object's by more than this, mm (ours; 0: off; e.g. 3).")
    # -- the protocol
    grasp_retries: int = _f(0, "Insertion: a try whose grasp closes on nothing or is set back acts again on the new images, up to this many times (ours; 0: one action per try, the paper).")

    def __post_init__(self):
        self.check()

    # -- checks ------------------------------------------------------------------------------------

    def check(self) -> "Profile":
        """Validate every field and their combinations; a one-line :class:`UserError` naming the field and the fix."""
        hints = typing.get_type_hints(Profile)
        for f in dataclasses.fields(self):
            setattr(self, f.name, _coerce(getattr(self, f.name), hints[f.name], f"profile.{f.name}"))

        def bad(name, what, fix):
            raise UserError(f"profile.{name}={_show(getattr(self, name))} {what}.", fix)

        def at_least(name, low, fix):
            v = getattr(self, name)
            if v is not None and v < low:
                bad(name, f"is below {low}", fix)

        def within(name, low, high, what, fix):
            v, unit = getattr(self, name), {"mm": " mm", "deg": "°"}.get(name.rsplit("_", 1)[-1], "")
            if not (math.isfinite(v) and low <= v <= high):
                bad(name, f"is not {what} in {low:g}..{high:g}{unit}", fix)

        at_least("proposals", 1, "write profile.proposals=200 (the paper), 1 (separated), or leave it out for the model's")
        if self.selection not in SELECTIONS:
            bad("selection", "is not a selection", "write profile.selection=greedy, sample or random")
        at_least("place_rotations", 0, "write profile.place_rotations=0 (the grasp's half turn) or a count, e.g. 81")
        at_least("rerank_top", 0, "write profile.rerank_top=0 (off) or a count of pairs, e.g. 200")
        if self.rerank_merge_weight is not None and not math.isfinite(self.rerank_merge_weight):
            bad("rerank_merge_weight", "is not a number", "write profile.rerank_merge_weight=1 (or 0)")
        if not 1 <= self.align_fine <= 8:
            bad("align_fine", "is not a factor in 1..8", "write profile.align_fine=3 (1.04 mm pixels) or 1 (the nets' images)")
        at_least("align_candidates", 1, "write profile.align_candidates=1 (the chosen grasp only) or more, e.g. 8")
        within("align_turn_deg", 0, 180, "a half width", "write profile.align_turn_deg=180 (every turn) or e.g. 30")
        within("goal_prior_mm", 0, 100, "a distance", "write profile.goal_prior_mm=0 (off) or e.g. 20")
        at_least("goal_prior_matches", 1, "write profile.goal_prior_matches=3")
        within("avoid_failed_grasp_mm", 0, 100, "a distance", "write profile.avoid_failed_grasp_mm=0 (off) or e.g. 15")
        at_least("avoid_memory", 1, "write profile.avoid_memory=1 (the last failed grasp) or e.g. 4")
        within("place_search_mm", 0, 10, "a radius", "write profile.place_search_mm=0 (off) or e.g. 2.8")
        if not (math.isfinite(self.reject_mismatch_pct) and 0 <= self.reject_mismatch_pct < 100):
            bad("reject_mismatch_pct", "is not a percentage in 0..100", "write profile.reject_mismatch_pct=0 (off) or e.g. 4")
        within("reject_height_mm", 0, 100, "a height", "write profile.reject_height_mm=0 (off) or e.g. 3")
        at_least("grasp_retries", 0, "write profile.grasp_retries=0 (one action per try) or a count, e.g. 2")
        if self.place_search_mm and not self.align_place:
            bad("place_search_mm", "needs profile.align_place=true: only the aligned plan says how high the object should rest",
                "add profile.align_place=true, or write profile.place_search_mm=0")
        for name, sees in (("reject_mismatch_pct", "tells which object is held"), ("reject_height_mm", "sees the held object")):
            if getattr(self, name) and not self.in_hand_look:
                bad(name, f"needs profile.in_hand_look=true: only the look under the hand {sees}",
                    f"add profile.in_hand_look=true, or write profile.{name}=0")
        return self

    # -- what it configures ------------------------------------------------------------------------

    @property
    def fine_images(self) -> int:
        """The env's ``fine_images``: :attr:`align_fine` where the alignment, the goal prior or the look reads
        the fine pictures, else 1 (none)."""
        return self.align_fine if (self.align_place or self.goal_prior_mm > 0 or self.in_hand_look) else 1

    def policy_options(self, **changes: object) -> PolicyOptions:
        """The inference's options (:class:`~torchrl_pp.config.policy_options.PolicyOptions`, metres) this profile sets,
        ``changes`` over them (``PolicyOptions`` fields, e.g. ``rotations=5``); ``None`` fields keep the options'
        defaults. :class:`~torchrl_pp.policy.inference.PickPlacePolicy` takes them (``options=``).

        Examples:
            >>> o = Profile(goal_prior_mm=20, avoid_failed_grasp_mm=15).policy_options(rotations=5)
            >>> o.goal_prior, o.avoid_failed_grasp, o.rotations, o.num_proposals
            (0.02, 0.015, 5, 200)
            >>> Profile().policy_options(proposals=3)
            Traceback (most recent call last):
            ...
            torchrl_pp.errors.UserError: unknown policy option 'proposals'. Fix: known options: rotations, place_rotations, num_proposals, alpha, selection, rerank_top, rerank_merge_weight, align_place, align_turn_deg, align_candidates, avoid_failed_grasp, avoid_memory, goal_prior, goal_prior_matches
        """
        return PolicyOptions(**self.policy_kwargs()).replace(**changes)

    def policy_kwargs(self) -> dict:
        """The :class:`~torchrl_pp.config.policy_options.PolicyOptions` fields this profile sets (metres; ``None``
        fields left out): :meth:`policy_options` as a dict, for merging with other options.

        Examples:
            >>> Profile(avoid_failed_grasp_mm=15, avoid_memory=4).policy_kwargs()["avoid_failed_grasp"]
            0.015
        """
        kw = dict(selection=self.selection, align_place=self.align_place, align_turn_deg=self.align_turn_deg,
                  align_candidates=self.align_candidates, avoid_failed_grasp=self.avoid_failed_grasp_mm / 1000,
                  avoid_memory=self.avoid_memory, goal_prior=self.goal_prior_mm / 1000,
                  goal_prior_matches=self.goal_prior_matches)
        for key, value in (("num_proposals", self.proposals), ("place_rotations", self.place_rotations),
                           ("rerank_top", self.rerank_top), ("rerank_merge_weight", self.rerank_merge_weight)):
            if value is not None:
                kw[key] = value
        return kw

    def env_kwargs(self) -> dict:
        """Keywords of :class:`~torchrl_pp.envs.PickPlaceEnv` for the cell's options (metres and shares).

        Examples:
            >>> Profile(in_hand_look=True, reject_mismatch_pct=4).env_kwargs()["reject_mismatch"]
            0.04
        """
        return dict(fine_images=self.fine_images, in_hand_look=self.in_hand_look,
                    place_search=self.place_search_mm / 1000, reject_mismatch=self.reject_mismatch_pct / 100,
                    reject_height=self.reject_height_mm / 1000)

    def resolve(self, recipe: dict | None = None, *, window_match: bool | None = None) -> "Profile":
        """The profile with every ``None`` field set from a model's recipe (its ``policy`` section); a one-line
        error where it re-ranks with a Window Match NN the model lacks (``window_match=False``).

        Examples:
            >>> p = load_profile("paper").resolve({"policy": {"proposals": 50, "rerank_top": 0}})
            >>> p.proposals, p.place_rotations, p.rerank_top
            (50, 0, 0)
        """
        policy = (recipe or {}).get("policy", {}) or {}
        out = dataclasses.replace(
            self,
            proposals=int(policy.get("proposals", 200)) if self.proposals is None else self.proposals,
            place_rotations=int(policy.get("place_rotations", 0)) if self.place_rotations is None else self.place_rotations,
            rerank_top=int(policy.get("rerank_top", 0)) if self.rerank_top is None else self.rerank_top,
            rerank_merge_weight=(float(policy.get("rerank_merge_weight", 0.0)) if self.rerank_merge_weight is None
                                 else self.rerank_merge_weight))
        if out.rerank_top and window_match is False:
            raise UserError(f"profile.rerank_top={out.rerank_top}: the model has no Window Match NN to re-rank with.",
                            "write profile.rerank_top=0, or use a model trained with policy.window_match=true")
        return out

    def to_dict(self) -> dict:
        """Every field, as a YAML profile file holds them."""
        return dataclasses.asdict(self)

    def changes(self, base: "Profile | None" = None) -> dict:
        """The fields (not the name) that differ from ``base`` (default: the paper's cell, :class:`Profile`'s defaults).

        Examples:
            >>> load_profile("aligned").changes()
            {'align_place': True, 'align_candidates': 8}
        """
        base = base or Profile()
        return {k: v for k, v in self.to_dict().items() if k != "name" and v != getattr(base, k)}

    def describe(self) -> str:
        """One line: the name and what differs from the paper's cell.

        Examples:
            >>> load_profile("aligned").describe()
            'aligned (align_place=true, align_candidates=8)'
        """
        changed = ", ".join(f"{k}={_show(v)}" for k, v in self.changes().items()
                            if not (k in MODEL_FIELDS and not v))  # a resolved 0 of the model's: nothing on
        return f"{self.name} ({changed})" if changed else f"{self.name} (the paper's cell)"


def _show(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _coerce(value: Any, tp, where: str):
    """``value`` as the field type ``tp`` (``int``, ``float``, ``bool``, ``str`` or one of them ``| None``; an int
    passes as a float, a number written as text as a number); a one-line error otherwise."""
    members = typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, types.UnionType) else (tp,)
    if value is None and type(None) in members:
        return None
    for t in members:
        if t is bool and isinstance(value, bool):
            return value
        if t is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if t is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if t is float and isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        if t is str and isinstance(value, str):
            return value
    names = " or ".join("empty" if t is type(None) else getattr(t, "__name__", str(t)) for t in members)
    raise UserError(f"'{where}' must be {names}, got {value!r}.", f"write {where}=<{names}>")


# -- loading -------------------------------------------------------------------------------------------


def profile_names() -> list[str]:
    """The shipped profiles' names (``torchrl_pp/config/profiles/*.yaml``).

    Examples:
        >>> {"paper", "aligned", "full"} <= set(profile_names())
        True
    """
    found = {p.stem for p in PROFILE_DIR.glob("*.yaml")}
    return [n for n in SHIPPED if n in found] + sorted(found - set(SHIPPED))


def _profile_file(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise UserError(f"profile file '{name_or_path}' does not exist.",
                            "give a YAML file of profile fields or one of: " + ", ".join(profile_names()))
        return p
    if name_or_path not in profile_names():
        raise UserError(f"unknown profile '{name_or_path}'.", "use one of: " + ", ".join(profile_names()) + ", or a YAML file")
    return PROFILE_DIR / f"{name_or_path}.yaml"


def _tree(name_or_path: str, seen=()) -> dict:
    """The fields of a profile file, its ``base`` profile's first."""
    path = _profile_file(name_or_path)
    try:
        tree = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise UserError(f"profile '{path}' is not valid YAML ({str(e).splitlines()[0]}).", "fix the file's syntax")
    if not isinstance(tree, dict):
        raise UserError(f"profile '{path}' must be a YAML mapping of fields.", "write e.g. `align_place: true`")
    base = tree.pop("base", None)
    name = tree.get("name", path.stem)
    if base is not None:
        if str(base) in seen:
            raise UserError(f"profile '{path}': its bases go round in a circle ({' -> '.join(seen)} -> {base}).",
                            "give one of them no base")
        tree = {**_tree(str(base), (*seen, str(base))), **tree}
    tree["name"] = name
    return tree


def from_tree(tree: dict, where: str = "profile") -> Profile:
    """A :class:`Profile` from a mapping of fields; an unknown field is a one-line error listing the known ones."""
    if not isinstance(tree, dict):
        raise UserError(f"'{where}' must be a mapping of profile fields, got {tree!r}.", "see `torchrl-pp eval --help`")
    names = [f.name for f in dataclasses.fields(Profile)]
    for k in tree:
        if k not in names:
            raise UserError(f"unknown profile field '{where}.{k}'.", "known fields: " + ", ".join(names))
    return Profile(**tree)


def _override_items(overrides: Sequence[str]) -> dict:
    """``["profile.goal_prior_mm=25", ...]`` -> ``{"goal_prior_mm": 25}`` (values parsed as YAML; the prefix optional)."""
    out = {}
    for item in overrides or []:
        if "=" not in item or item.startswith("="):
            raise UserError(f"override '{item}' is not of the form profile.FIELD=VALUE.", "write e.g. profile.goal_prior_mm=25")
        key, text = (part.strip() for part in item.split("=", 1))
        try:
            value = yaml.safe_load(text) if text != "" else ""
        except yaml.YAMLError:
            value = text
        key = key[len("profile."):] if key.startswith("profile.") else key
        if "." in key:
            raise UserError(f"override '{key}' is not a profile field.", "write e.g. profile.goal_prior_mm=25")
        out[key] = None if value == "" else value
    return out


def load_profile(profile: "str | Profile | dict | None" = None, overrides: Sequence[str] = (), *,
                 default: "Profile | None" = None) -> Profile:
    """A profile from a shipped name, a YAML file, a mapping or a :class:`Profile`, with dotted overrides.

    Args:
        profile: ``"paper"``, ``"aligned"``, ``"full"`` (:func:`profile_names`), a path to a YAML file of fields
            (``base: NAME`` starts it from a named profile), a dict of fields, a :class:`Profile`, or ``None``:
            ``default``.
        overrides: ``key=value`` strings, ``profile.goal_prior_mm=25`` or ``goal_prior_mm=25``; values parsed as YAML.
        default: the profile ``None`` stands for (e.g. a model's own, :func:`model_profile`; default: ``paper``).

    Raises:
        UserError: unknown name, missing file, unknown field, or a value out of range.

    Examples:
        >>> load_profile("paper", ["align_place=true"]).align_place
        True
    """
    if profile is None:
        base = default if default is not None else load_profile("paper")
    elif isinstance(profile, Profile):
        base = profile
    elif isinstance(profile, dict):
        base = from_tree(dict(profile))
    else:
        base = from_tree(_tree(str(profile)), "profile")
    items = _override_items(overrides)
    if not items:
        return base
    tree = {**base.to_dict(), **items}
    return from_tree(tree, "profile")


def profile_fields_help() -> list[str]:
    """``  profile.FIELD (type, default D): doc`` lines for every field, for ``--help``.

    Examples:
        >>> [l for l in profile_fields_help() if "goal_prior_mm (" in l][0].split(":")[0]
        '  profile.goal_prior_mm (float, default 0.0)'
    """
    hints = typing.get_type_hints(Profile)
    lines = []
    for f in dataclasses.fields(Profile):
        tp = hints[f.name]
        members = typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, types.UnionType) else (tp,)
        kind = " or ".join("empty" if t is type(None) else t.__name__ for t in members)
        default = "empty" if f.default is None else repr(f.default)
        lines.append(f"  profile.{f.name} ({kind}, default {default}): {f.metadata['help']}")
    return lines


def profile_summaries() -> list[dict]:
    """Each shipped profile's name, fields, one-line purpose and its whole suite's time, from the file's header
    comment lines ``# purpose: ...`` and ``# suite: ...``.

    Examples:
        >>> [s["name"] for s in profile_summaries()][:3], bool(profile_summaries()[0]["purpose"])
        (['paper', 'aligned', 'full'], True)
    """
    out = []
    for name in profile_names():
        header = _header(PROFILE_DIR / f"{name}.yaml")
        out.append({"name": name, "purpose": header.get("purpose", ""), "suite": header.get("suite", ""),
                    "profile": load_profile(name)})
    return out


def _header(path: Path) -> dict:
    """``# key: text`` lines of a YAML file's leading comment (a line without a key continues the last)."""
    out, last = {}, None
    for line in path.read_text().splitlines():
        if not line.startswith("#"):
            break
        text = line[1:].strip()
        key, sep, rest = text.partition(":")
        if sep and key.isidentifier() and key in ("purpose", "suite", "time"):
            out[key], last = rest.strip(), key
        elif last and text:
            out[last] += " " + text
    return out


# -- the model's own ----------------------------------------------------------------------------------


def recipe_profile(recipe: dict | None) -> Profile:
    """The profile a model without one acts with: the paper's cell with its recipe's ``policy`` inference
    fields (``align_place``, ``align_candidates``, ``align_fine``; the rest from the recipe at :meth:`Profile.resolve`).

    Examples:
        >>> recipe_profile({"policy": {"align_place": True}}).describe()
        'recipe (align_place=true)'
    """
    policy = (recipe or {}).get("policy", {}) or {}
    return Profile(name="recipe", align_place=bool(policy.get("align_place", False)),
                   align_candidates=int(policy.get("align_candidates", 1)), align_fine=int(policy.get("align_fine", 3)))


def model_profile(loaded: object) -> Profile:
    """A loaded model's default profile (:class:`~torchrl_pp.nets.model_io.LoadedModel`): the one its file carries,
    else the one its recipe names (the recipe field ``profile``, a training run's model), else
    :func:`recipe_profile` of its recipe (model files written before profiles)."""
    recipe = getattr(loaded, "recipe", None) or {}
    stored = getattr(loaded, "profile", None)
    if not stored and recipe.get("profile"):
        return load_profile(str(recipe["profile"]))
    if stored:
        try:
            return from_tree(dict(stored), "model profile")
        except UserError as e:
            raise UserError(f"the model '{getattr(loaded, 'path', '?')}' carries a profile this version does not read "
                            f"({e.problem})", "give --profile paper (or another) explicitly") from None
    return recipe_profile(getattr(loaded, "recipe", None))


# -- the flags that became fields ------------------------------------------------------------------------

LEGACY_FLAGS = {
    "--place-rotations": "profile.place_rotations=N", "--rerank-top": "profile.rerank_top=K",
    "--rerank-merge-weight": "profile.rerank_merge_weight=W", "--align-place": "profile.align_place=true",
    "--no-align-place": "profile.align_place=false", "--align-fine": "profile.align_fine=F",
    "--align-candidates": "profile.align_candidates=K", "--avoid-failed-grasp": "profile.avoid_failed_grasp_mm=MM",
    "--avoid-memory": "profile.avoid_memory=N", "--goal-prior": "profile.goal_prior_mm=MM",
    "--in-hand-look": "profile.in_hand_look=true", "--place-search": "profile.place_search_mm=MM",
    "--grasp-retries": "profile.grasp_retries=N", "--reject-mismatch": "profile.reject_mismatch_pct=PERCENT",
    "--reject-height": "profile.reject_height_mm=MM", "--selection": "profile.selection=NAME",
    "--proposals": "profile.proposals=N",
}


def legacy_flag_error(words: Sequence[str]) -> UserError | None:
    """A one-line error for the first option of ``words`` that is a profile field now, else ``None``.

    Examples:
        >>> str(legacy_flag_error(["--goal-prior", "20"]))
        '--goal-prior is a profile field now. Fix: write profile.goal_prior_mm=MM (or --profile full)'
    """
    for word in words:
        flag = word.split("=", 1)[0]
        if flag in LEGACY_FLAGS:
            return UserError(f"{flag} is a profile field now.", f"write {LEGACY_FLAGS[flag]} (or --profile full)")
    return None
