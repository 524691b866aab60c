"""Placement error (§IV-B, Fig. 5).

A demonstrated goal shows one object of the grasp bin's types at a random free pose of the
place bin (``PickPlaceEnv(goal_mode="random")``); the system makes one pick-and-place action;
the error is measured two ways: from the simulator's ground-truth poses (symmetry-aware,
:mod:`torchrl_pp.envs.metrics`; at the object's centre, so an object that lands on a side is measured
where it lies, not at the face it stood on) and from the images as the paper did
(:func:`torchrl_pp.placement_error.image_placement_error`). Isolation: one object in the
grasp bin; clutter: :data:`CLUTTER_OBJECTS` of the set, and only places of the goal's object
type count (the env scores nothing else). In clutter the place bin is emptied into the grasp bin
after every action (``PickPlaceEnv(clear_place_bin=True)``), so every goal is shown, and every
object placed, in an empty place bin beside a full grasp bin, as in the paper. The grasp rate of
every action is kept too (the clutter runs give the paper's "grasp rate in clutter").

Examples:
    >>> env = PickPlaceEnv(num_objects=1, goal_mode="random", seed=10_000)  # doctest: +SKIP
    >>> placement_experiment(env, OraclePolicy(), episodes=3)["translation_mm"]["n"]  # doctest: +SKIP
    3
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from torchrl_pp import keys as K
from torchrl_pp.geometry import chance_rotation_error

from .common import act, advance, progress_note, reseed_policy, scene_env, stats

if TYPE_CHECKING:
    import os
    from collections.abc import Callable, Sequence
    from typing import Any

    from tensordict import TensorDictBase
    from tqdm import tqdm

    from torchrl_pp.envs.camera import DepthNoise
    from torchrl_pp.envs.pick_place_env import PickPlaceEnv

    from .common import System

__all__ = ["placement_experiment", "run_placement", "CLUTTER_OBJECTS", "agreement", "goal_symmetry"]

CLUTTER_OBJECTS = {"primitives": 25, "screws": 80, "unknown": 10}


def agreement(truth: Sequence[float], image: Sequence[float]) -> dict:
    """How far the image measure agrees with the ground truth, over placements both measured.

    Returns ``n``, the median and mean absolute difference, and the Pearson correlation.

    Examples:
        >>> agreement([1.0, 2.0, 3.0], [1.5, 2.0, float("nan")])["median_abs"]
        0.25
    """
    pairs = np.array([(g, i) for g, i in zip(truth, image) if np.isfinite(g) and np.isfinite(i)], dtype=np.float64)
    if len(pairs) == 0:
        return {"n": 0, "median_abs": float("nan"), "mean_abs": float("nan"), "corr": float("nan")}
    d = np.abs(pairs[:, 0] - pairs[:, 1])
    corr = float(np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1]) if len(pairs) > 2 and pairs.std(0).min() > 0 else float("nan")
    return {"n": int(len(pairs)), "median_abs": float(np.median(d)), "mean_abs": float(d.mean()), "corr": corr}


def goal_symmetry(env: PickPlaceEnv) -> int | None:
    """Rotational symmetry order of the object a one-object goal shows (``None`` otherwise).

    The image measure uses it as the ground truth does: the paper's authors, aligning by hand,
    knew a cube's quarter turn is no error.
    """
    objs = getattr(getattr(env, "goal", None), "objects", ())
    if len(objs) != 1:
        return None
    return int(env.catalogue[int(objs[0][0])].symmetry)


def placement_experiment(env: PickPlaceEnv, policy: Callable[[TensorDictBase], TensorDictBase], *, episodes: int,
                         max_steps: int | None = None, record: Callable[[str, Any, TensorDictBase], None] | None = None,
                         tag: str = "placement", types: Sequence[int] | None = None, seed: int = 0, tries: int = 4,
                         scene_seeded: bool = False, progress: tqdm | None = None) -> dict:
    """Run ``policy`` until ``episodes`` placements against a goal were scored (or ``max_steps``).

    Args:
        env: a :class:`~torchrl_pp.envs.PickPlaceEnv` with ``goal_mode="random"``, already seeded.
        policy: a TorchRL policy writing the env's action keys.
        episodes: scored placements wanted.
        max_steps: action budget (default ``4 * episodes``).
        record: optional :class:`~torchrl_pp.eval.common.PictureRecorder`.
        tag: picture tag.
        types: isolation with every object of a set: catalogue indices, one per episode in turn.
            Each episode resets the env (seed ``seed + k``) with one object of the next type and
            gets up to ``tries`` actions to score. Without it, one scene runs on: in isolation
            that is one object carried back and forth, so every placement is of the same type.
        seed: first seed of the ``types`` episodes.
        tries: actions per ``types`` episode.
        scene_seeded: reseed ``policy.generator`` (its proposal draws) from each episode's seed (``seed``
            for the one scene without ``types``), as the env is, so that the result depends on the seeds
            alone (:func:`~torchrl_pp.eval.common.seed_scene`). Off by default: the checkpoint selection
            of training keeps the one stream its shipped runs used.
        progress: a progress bar (:func:`~torchrl_pp.eval.common.progress_bar`), advanced by one per scored
            placement and, where the action budget runs out first, by the placements left unscored: ``episodes``
            in all.

    Returns:
        stats of ``translation_mm``, ``rotation_deg`` (truth), ``image_translation_mm``,
        ``image_rotation_deg``, the truth/image ``agreement_mm`` / ``agreement_deg``,
        ``grasp_rate``, ``toppled`` count (placed objects whose z axis tilts beyond 25 deg),
        ``grasped_on_side`` (placed objects that tilted beyond 25 deg before their grasp: lying on a
        side in the pile, they cannot land on the goal's pose), ``upright_translation_mm`` /
        ``upright_rotation_deg`` (the placements that did not topple), ``steps``, ``per_type_mm`` /
        ``per_type_deg`` (translation / rotation stats per object type), ``per_type_chance_deg`` (the
        mean rotation error of a random orientation, given each type's symmetry), ``placements`` (one
        record per scored placement: type, truth and image errors, toppled, tilt before the grasp; to
        pool runs or look at the spread), and the error's two parts: ``plan_translation_mm`` /
        ``plan_rotation_deg``, where the chosen grasp and place put the object if it were released
        rigidly from its measured in-hand pose, and
        ``release_mm``, how far it then moved on release (ground truth of the simulator); with the
        env's ``in_hand_look``, ``looks_aligned`` (placements whose place the look moved) and
        ``look_shift_mm`` / ``look_turn_deg`` (how far it moved them; each placement's record has
        its ``look_moved``, ``look_shift_mm``, ``look_turn_deg`` and ``look_tilt_deg``).

    Examples:
        >>> from torchrl_pp.envs import PickPlaceEnv, OraclePolicy  # doctest: +SKIP
        >>> env = PickPlaceEnv(num_objects=1, goal_mode="random", seed=10_000)  # doctest: +SKIP
        >>> r = placement_experiment(env, OraclePolicy(), episodes=4, types=[0, 1, 2, 3], seed=10_000)  # doctest: +SKIP
        >>> r["translation_mm"]["n"], sorted(r["per_type_mm"])[:1]  # doctest: +SKIP
        (4, ['cube'])
    """
    tally = _Placements()
    max_steps = max_steps or episodes * 4
    td = env.reset()
    episode, tried, scored, steps = 0, 0, 0, 0
    spawn_before = tuple(getattr(env, "spawn_ids", ()))
    if scene_seeded and types is None:
        reseed_policy(policy, seed)
    while tally.scored < episodes and steps < max_steps:
        if types is not None and (tried == 0 or tried >= tries):  # the next episode: a fresh object
            td = _fresh_object(env, policy, int(types[episode % len(types)]), seed + episode, scene_seeded)
            episode, tried, scored = episode + 1, 0, tally.scored
        td = _place_once(env, policy, td, tally, record=record, tag=tag, progress=progress)
        steps += 1
        tried += 1
        if types is not None and tally.scored > scored:
            tried = tries
    if types is not None:
        env.configure(spawn_ids=spawn_before)
    advance(progress, episodes - tally.scored)  # the budget ran out: the placements not scored are done too
    return tally.summary(steps)


def _fresh_object(env, policy, type_id: int, seed: int, scene_seeded: bool):
    """Reset ``env`` with one object of catalogue type ``type_id`` at ``seed`` (the policy's draws too, if
    ``scene_seeded``); the first observation."""
    env.configure(spawn_ids=(type_id,))
    env.set_seed(seed)
    if scene_seeded:
        reseed_policy(policy, seed)
    return env.reset()


def _place_once(env, policy, td, tally: _Placements, *, record, tag: str, progress):
    """One action of ``policy`` in ``env``: recorded, counted into ``tally`` where it scored a placement (and the
    bar advanced); the next step's observation."""
    symmetry = goal_symmetry(env)  # of the goal shown now: stepping demonstrates the next one
    td = act(env, policy, td)
    nxt = td["next"]
    tally.grasps.append(bool(nxt[K.GRASP_SUCCESS].item()))
    if record is not None:
        record(tag, policy, td)
    if np.isfinite(float(nxt[K.PLACE_ERROR_MM].item())):
        advance(progress)
        tally.add(env, td, symmetry)
    return env.step_mdp(td)


@dataclass
class _Placements:
    """What one :func:`placement_experiment` measured: every action's grasp, every scored placement's errors."""

    grasps: list = field(default_factory=list)  # every action's grasp success
    gt_mm: list = field(default_factory=list)  # ground truth, per scored placement
    gt_deg: list = field(default_factory=list)
    im_mm: list = field(default_factory=list)  # from the images
    im_deg: list = field(default_factory=list)
    toppled: list = field(default_factory=list)
    kinds: list = field(default_factory=list)  # object type of each scored placement
    plan_mm: list = field(default_factory=list)  # the plan's own error, and the release's drift
    plan_deg: list = field(default_factory=list)
    release_mm: list = field(default_factory=list)
    grasp_tilt: list = field(default_factory=list)  # tilt before its grasp (deg): > 25 it lay on its side in the pile
    looks: list = field(default_factory=list)  # with in_hand_look: (moved, shift mm, turn deg, tilt deg)
    chance_deg: dict = field(default_factory=dict)  # per type: the mean rotation error of a blind choice

    @property
    def scored(self) -> int:
        return len(self.gt_mm)

    def add(self, env, td, symmetry) -> None:
        """A scored placement: the truth from ``td["next"]`` and the env's diagnostics, the image measure."""
        from torchrl_pp.placement_error import image_placement_error

        nxt = td["next"]
        self.gt_mm.append(float(nxt[K.PLACE_ERROR_MM].item()))
        self.gt_deg.append(float(nxt[K.PLACE_ERROR_DEG].item()))
        self.toppled.append(bool(nxt[K.TOPPLED].item()))
        obj = env.catalogue[int(nxt[K.OBJECT_ID].item())]
        self.kinds.append(obj.name)
        self.chance_deg[obj.name] = math.degrees(chance_rotation_error(obj.symmetry))
        d = getattr(env, "last_diag", None) or {}
        self.plan_mm.append(d.get("plan_mm", math.nan))
        self.plan_deg.append(d.get("plan_deg", math.nan))
        self.release_mm.append(d.get("release_mm", math.nan))
        self.grasp_tilt.append(d.get("grasp_tilt_deg", math.nan))
        if "look_aligned" in d:
            self.looks.append((d["look_aligned"], d["look_shift_mm"], d["look_turn_deg"], d["look_tilt_deg"]))
        a, b = image_placement_error(td[K.PLACE_IMAGE].numpy(), td[K.GOAL_IMAGE].numpy(), nxt[K.RESULT_IMAGE].numpy(),
                                     symmetry=symmetry)
        self.im_mm.append(a)
        self.im_deg.append(b)

    def records(self) -> list:
        """One dict per scored placement (with the look's figures where it looked)."""
        placements = [{"type": n, "translation_mm": m, "rotation_deg": d, "image_translation_mm": a,
                       "image_rotation_deg": b, "toppled": t, "grasp_tilt_deg": g}
                      for n, m, d, a, b, t, g in zip(self.kinds, self.gt_mm, self.gt_deg, self.im_mm, self.im_deg,
                                                     self.toppled, self.grasp_tilt)]
        for record, (moved, shift, turn, tilt) in zip(placements, self.looks):
            record.update(look_moved=moved, look_shift_mm=shift, look_turn_deg=turn, look_tilt_deg=tilt)
        return placements

    def per_type(self, values) -> dict:
        return {k: stats([v for v, n in zip(values, self.kinds) if n == k]) for k in sorted(set(self.kinds))}

    def summary(self, steps: int) -> dict:
        """:func:`placement_experiment`'s result (its Returns say what each key is)."""
        from torchrl_pp.envs.metrics import TOPPLE_TILT

        gt_mm, gt_deg, looks = self.gt_mm, self.gt_deg, self.looks
        upright = [not t for t in self.toppled]
        return {
            "translation_mm": stats(gt_mm), "rotation_deg": stats(gt_deg),
            "image_translation_mm": stats(self.im_mm), "image_rotation_deg": stats(self.im_deg),
            "agreement_mm": agreement(gt_mm, self.im_mm), "agreement_deg": agreement(gt_deg, self.im_deg),
            "grasp_rate": stats([float(g) for g in self.grasps]),
            "toppled": int(sum(self.toppled)), "steps": steps,
            "grasped_on_side": int(sum(g > math.degrees(TOPPLE_TILT) for g in self.grasp_tilt)),
            "upright_translation_mm": stats([m for m, u in zip(gt_mm, upright) if u]),
            "upright_rotation_deg": stats([d for d, u in zip(gt_deg, upright) if u]),
            "per_type_mm": self.per_type(gt_mm), "per_type_deg": self.per_type(gt_deg),
            "per_type_chance_deg": dict(sorted(self.chance_deg.items())), "placements": self.records(),
            "plan_translation_mm": stats(self.plan_mm), "plan_rotation_deg": stats(self.plan_deg),
            "release_mm": stats(self.release_mm),
            **({} if not looks else {
                "looks_aligned": int(sum(a for a, *_ in looks)),
                "look_shift_mm": stats([m for a, m, *_ in looks if a]),
                "look_turn_deg": stats([abs(t) for a, _, t, _ in looks if a])}),
        }


def run_placement(systems: Sequence[System], *, object_sets: Sequence[str | os.PathLike],
                  settings: Sequence[str] = ("isolation", "clutter"), episodes: int, seed: int,
                  noise: bool | DepthNoise = True, rgb: bool = False,
                  record: Callable[[str, Any, TensorDictBase], None] | None = None,
                  log: Callable[..., Any] | None = print, budget: float = 3.0, clutter_cap: int | None = None,
                  env: PickPlaceEnv | None = None, progress: tqdm | None = None) -> dict:
    """Placement error of every system on every object set and setting.

    Args:
        systems: :class:`~torchrl_pp.eval.common.System` s.
        object_sets: set names or mesh folders.
        settings: ``"isolation"`` and/or ``"clutter"``.
        episodes: scored placements wanted per system, set and setting.
        seed: env seed (every system sees the same first scene).
        budget: at most ``budget * episodes`` actions per run (random actions: ``budget * episodes / 2``:
            they rarely score).
        clutter_cap: cap on the clutter object counts (``--quick``).
        env: a shared env (see :func:`~torchrl_pp.eval.common.scene_env`); ``None``: a private one.
        progress: a progress bar (:func:`~torchrl_pp.eval.common.progress_bar`) advanced per placement:
            ``len(systems) * len(object_sets) * len(settings) * episodes`` in all.

    Returns:
        ``{set: {"system/setting": placement_experiment(...)}}``.
    """
    out = {}
    for obj in object_sets:
        out[str(obj)] = {}
        for setting in settings:
            n_obj = 1 if setting == "isolation" else CLUTTER_OBJECTS.get(str(obj), 25)
            if clutter_cap and setting == "clutter":
                n_obj = min(n_obj, clutter_cap)
            # clutter is the grasp bin's (the paper's); the place bin is emptied before every action,
            # or the objects placed earlier would crowd the goal's slot and move the object on release
            with scene_env(env, object_set=obj, num_objects=n_obj, goal_mode="random", noise=noise, rgb=rgb,
                           seed=seed, clear_place_bin=setting == "clutter") as e:
                _run_systems(e, systems, out[str(obj)], obj=obj, setting=setting, episodes=episodes, seed=seed,
                             budget=budget, record=record, log=log, objects=n_obj, progress=progress)
    return out


def _run_systems(env, systems, out, *, obj, setting, episodes, seed, budget, record, log, objects, progress=None):
    for s in systems:
        progress_note(progress, f"{Path(str(obj)).name} {s.name}/{setting}")
        env.set_seed(seed)
        steps = max(1, int(round(budget * episodes / (2 if s.name == "random" else 1))))
        # isolation cycles through the set's types in a seeded order; clutter draws them per scene
        types = (np.random.default_rng(seed).permutation(len(env.catalogue)) if setting == "isolation" else None)
        r = placement_experiment(env, s.policy, episodes=episodes, max_steps=steps, record=record,
                                 tag=f"placement/{obj}/{s.name}/{setting}" if s.name in ("default", "separated") else "",
                                 types=types, seed=seed, scene_seeded=s.scene_seeded, progress=progress)
        out[f"{s.name}/{setting}"] = {**r, "objects": objects}  # objects in the grasp bin
        log(f"  placement {obj} {s.name}/{setting}: {r['translation_mm']['mean']:.1f} mm, "
            f"{r['rotation_deg']['mean']:.1f} deg (n={r['translation_mm']['n']}, {r['steps']} actions)")
