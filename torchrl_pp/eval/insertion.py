"""Peg insertion (§IV-C, Table I): put a shape into its hole of a peg board.

The place bin holds a :class:`~torchrl_pp.envs.peg_board.PegBoard` (holes for circle,
triangle, square, oval and cross at ``clearance`` per side, 1 mm by default). The goal is
demonstrated by setting the object in its hole (the env renders it and restores the bin);
a try succeeds when, after one action, an object of that type rests inside that hole
(:meth:`PegBoard.in_hole`: down on the bin floor, upright, centred within clearance + 2 mm).
With ``grasp_retries`` (ours; 0 by default, one action per try) a grasp that closes on nothing
is followed by another action on the new images, up to that many times, as a cell that sees
its empty jaws would do, and so is one the cell set back (``PickPlaceEnv(reject_mismatch=..., reject_height=...)``:
the look under the hand saw another object than the goal's); a wrong object placed stays a
failure (the paper's rule).
Isolation: only that object in the grasp bin; clutter: it among
``CLUTTER_OBJECTS["primitives"] - 1`` others drawn at random. Each try is a fresh scene
(seeded); every system sees the same scenes. The objects are always the ``primitives``.

:func:`insertion_tolerance` measures what the holes ask of a system: the oracle's exact place moved
by a distance (in a random direction) or turned by an angle, on the same isolation scenes.

Examples:
    >>> insertion_experiment([System("oracle", OraclePolicy())], tries=2, seed=10_000)["oracle/isolation"]["success"]["mean"]  # doctest: +SKIP
    1.0
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from torchrl_pp import keys as K

from .common import System, act, advance, progress_note, scene_env, seed_scene, stats
from .placement import CLUTTER_OBJECTS

if TYPE_CHECKING:
    import os
    from collections.abc import Callable, Sequence
    from typing import Any

    from tensordict import TensorDictBase
    from tqdm import tqdm

    from torchrl_pp.envs.camera import DepthNoise
    from torchrl_pp.envs.pick_place_env import PickPlaceEnv

__all__ = ["insertion_experiment", "insertion_tolerance", "insertion_count", "tolerance_count", "TOLERANCE_SHIFTS_MM",
           "TOLERANCE_TURNS_DEG", "SETTINGS", "OUTCOMES"]

TOLERANCE_SHIFTS_MM = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)  # the oracle's place moved by these ...
TOLERANCE_TURNS_DEG = (1.0, 2.0, 4.0, 8.0)            # ... or turned by these (about the TCP)
SETTINGS = ("isolation", "clutter")  # each seeds its tries apart, so one alone sees the suite's scenes
# What each action of a try did, counted per cell (``outcomes``): where clutter insertion fails.
OUTCOMES = ("empty", "other_set_back", "other_placed", "goal_set_back", "goal_placed")


def insertion_experiment(systems: Sequence[System], *, tries: int, seed: int, settings: Sequence[str] = SETTINGS,
                         noise: bool | DepthNoise = True, rgb: bool = False, clearance: float = 0.001,
                         record: Callable[[str, Any, TensorDictBase], None] | None = None,
                         log: Callable[..., Any] | None = print, clutter_cap: int | None = None, grasp_retries: int = 0,
                         env: PickPlaceEnv | None = None, progress: tqdm | None = None) -> dict:
    """Insertion success per system, setting and shape.

    Args:
        systems: :class:`~torchrl_pp.eval.common.System` s.
        tries: tries per shape (the paper: 10).
        seed: base seed (try ``k`` of shape ``j`` in setting ``s`` uses its own seed, the same
            whichever other settings run).
        settings: ``"isolation"`` and/or ``"clutter"``.
        noise, rgb: camera options.
        clearance: hole clearance per side (m).
        clutter_cap: cap on the clutter's object count (``--quick``).
        grasp_retries: after a failed grasp (the step's ``grasp_success`` false) or one set back (its
            ``grasp_rejected`` true), act again on the new images, at most this many times per try
            (0: one action per try, the paper's count).
        progress: a progress bar (:func:`~torchrl_pp.eval.common.progress_bar`) advanced per system's try:
            ``len(systems) * len(settings) * len(HOLE_OBJECTS) * tries`` in all (:func:`insertion_count`).

    Returns:
        ``{"system/setting": {"success": stats, "grasp_rate": stats (per action), "actions": stats (per try),
        "rejected": n (actions set back), "outcomes": {outcome: actions} (:data:`OUTCOMES`),
        "success_no_other": stats (inserted, and no action of the try grasped another object than the
        goal's type: the paper's count of a try with retries, which classifies a wrong object as a failure),
        "per_shape": {shape: stats},
        "searched": n, "search_found": n, "searched_inserted": n}}`` (the last three count the tries whose
        guarded place searched, ``PickPlaceEnv(place_search=...)``: all, those that found a point where it
        went deeper, those inserted) plus ``"clearance_mm"``.
    """
    from torchrl_pp.envs.objects import make_object_set
    from torchrl_pp.envs.peg_board import PegBoard

    log = log or (lambda *a, **k: None)
    if int(grasp_retries) < 0:
        raise ValueError(f"grasp_retries must be >= 0 (0: one action per try), got {grasp_retries}")
    if not settings or not set(settings) <= set(SETTINGS):
        raise ValueError(f"settings must be some of {SETTINGS}, got {settings!r}")
    cat = make_object_set("primitives")
    board = PegBoard(cat, clearance=clearance)
    with scene_env(env, object_set=cat, goal_mode="layout", layouts=[board.goal_layout(board.holes[0].shape)],
                   noise=noise, rgb=rgb, seed=seed, fixtures=[board]) as e:
        return _insertion(e, systems, board, cat, tries=tries, seed=seed, settings=settings, clearance=clearance,
                          record=record, log=log, clutter_cap=clutter_cap, grasp_retries=int(grasp_retries),
                          progress=progress)


def insertion_count(systems: int, *, tries: int, settings: Sequence[str] = SETTINGS) -> int:
    """The tries :func:`insertion_experiment` makes (its progress bar's total): every system, setting and hole.

    Examples:
        >>> insertion_count(3, tries=1, settings=("isolation", "clutter"))  # five holes
        30
    """
    from torchrl_pp.envs.peg_board import HOLE_OBJECTS

    return int(systems) * len(settings) * len(HOLE_OBJECTS) * int(tries)


def tolerance_count(*, tries: int, shifts_mm: Sequence[float] = TOLERANCE_SHIFTS_MM,
                    turns_deg: Sequence[float] = TOLERANCE_TURNS_DEG) -> int:
    """The tries :func:`insertion_tolerance` makes: one isolation insertion per perturbation.

    Examples:
        >>> tolerance_count(tries=1, shifts_mm=(0.0, 3.0), turns_deg=())
        10
    """
    return insertion_count(len(shifts_mm) + len(turns_deg), tries=tries, settings=("isolation",))


def insertion_tolerance(*, tries: int, seed: int, shifts_mm: Sequence[float] = TOLERANCE_SHIFTS_MM,
                        turns_deg: Sequence[float] = TOLERANCE_TURNS_DEG, noise: bool | DepthNoise = True,
                        clearance: float = 0.001, log: Callable[..., Any] | None = print,
                        env: PickPlaceEnv | None = None, progress: tqdm | None = None) -> dict:
    """The cell's insertion tolerance: success of the oracle's place moved by each of ``shifts_mm``
    (in a direction drawn per try) or turned by each of ``turns_deg`` (about the TCP, either way),
    on :func:`insertion_experiment`'s isolation scenes.

    Args:
        tries: tries per shape and perturbation.
        seed: the insertion experiment's base seed (the same scenes).
        shifts_mm, turns_deg: the perturbations.
        noise, clearance, env, progress: as :func:`insertion_experiment` (the bar counts every
            perturbation's tries: :func:`tolerance_count`).

    Returns:
        :func:`insertion_experiment`'s dict for the systems ``"oracle moved D mm"`` and ``"oracle turned T deg"``,
        plus ``"perturbations"``: ``[(system name, shift mm, turn deg), ...]``.

    Examples:
        >>> insertion_tolerance(tries=1, seed=10_000, shifts_mm=(0.0, 3.0), turns_deg=())  # doctest: +SKIP
    """
    from torchrl_pp.envs.oracle import PerturbedOraclePolicy

    grid = [(f"oracle moved {d:g} mm", d, 0.0) for d in shifts_mm] + [(f"oracle turned {t:g} deg", 0.0, t) for t in turns_deg]
    systems = [System(name, PerturbedOraclePolicy(shift=d / 1000, turn=math.radians(t), seed=seed)) for name, d, t in grid]
    out = insertion_experiment(systems, tries=tries, seed=seed, settings=("isolation",), noise=noise,
                               clearance=clearance, log=log, env=env, progress=progress)
    out["perturbations"] = grid
    return out


def _grasped(td) -> bool:
    return bool(td["next", K.GRASP_SUCCESS].item())


def _rejected(td) -> bool:  # the key is there only where the env sets objects back (reject_mismatch, reject_height)
    return K.GRASP_REJECTED in td["next"].keys() and bool(td["next", K.GRASP_REJECTED].item())


def _outcome(td, goal_id: int) -> str:
    """What an action did (:data:`OUTCOMES`): its grasp closed on nothing, or took the goal's type or
    another, which the cell then set back or placed."""
    if not _grasped(td):
        return "empty"
    whose = "goal" if int(td["next", K.OBJECT_ID]) == goal_id else "other"
    return f"{whose}_set_back" if _rejected(td) else f"{whose}_placed"


def _count(r: dict, td, goal_id: int) -> bool:
    """Count one action; whether it grasped another object than the goal's type."""
    r["grasp"].append(float(_grasped(td)))
    r["rejected"] += _rejected(td)
    outcome = _outcome(td, goal_id)
    r["outcomes"][outcome] += 1
    return outcome.startswith("other")


def insertion_scene(names, hole, hole_index: int, k: int, *, seed: int, setting: str,
                    clutter_cap: int | None = None) -> tuple[int, list]:
    """Try ``k`` at hole ``hole_index`` of a setting: its seed and the grasp bin's catalogue ids (the
    hole's object first; in clutter, random primitives to the paper's count or ``clutter_cap``).
    ``names``: the catalogue's object names. The insertion experiment and
    ``scripts/diagnostics/goal_match_accuracy.py`` build their scenes with it."""
    t_seed = seed + 100_000 * SETTINGS.index(setting) + 1000 * hole_index + k
    ids = [names.index(hole.object_name)]
    if setting == "clutter":
        n = CLUTTER_OBJECTS["primitives"] if not clutter_cap else min(clutter_cap, CLUTTER_OBJECTS["primitives"])
        ids += np.random.default_rng(t_seed).integers(0, len(names), n - 1).tolist()
    return t_seed, ids


def _insertion(env, systems, board, cat, *, tries, seed, settings, clearance, record, log, clutter_cap,
               grasp_retries, progress=None) -> dict:
    names = [o.name for o in cat]
    out = {"clearance_mm": 1000 * clearance, "shapes": [h.shape for h in board.holes]}
    for setting in settings:
        res = {s.name: {"all": [], "grasp": [], "shape": {h.shape: [] for h in board.holes}, "search": [],
                       "actions": [], "rejected": 0, "outcomes": dict.fromkeys(OUTCOMES, 0), "no_other": []}
               for s in systems}
        for hj, hole in enumerate(board.holes):
            for k in range(tries):
                t_seed, ids = insertion_scene(names, hole, hj, k, seed=seed, setting=setting, clutter_cap=clutter_cap)
                env.configure(spawn_ids=ids, layouts=[board.goal_layout(hole.shape)])
                for s in systems:
                    progress_note(progress, f"{s.name}/{setting} {hole.shape}")
                    seed_scene(env, s, t_seed)
                    td = env.reset()
                    td, actions = act(env, s.policy, td), 1
                    other = _count(res[s.name], td, ids[0])
                    # empty jaws, or another object set back: look again, act again
                    while (not _grasped(td) or _rejected(td)) and actions <= grasp_retries:
                        td = act(env, s.policy, env.step_mdp(td))
                        other |= _count(res[s.name], td, ids[0])
                        actions += 1
                    res[s.name]["actions"].append(float(actions))
                    poses = [p for p in env.object_poses(board.bin_index) if p[0] == hole.object_name]
                    ok = any(board.in_hole(hole, p[2:]) for p in poses)
                    res[s.name]["all"].append(float(ok))
                    res[s.name]["shape"][hole.shape].append(float(ok))
                    res[s.name]["no_other"].append(float(ok and not other))  # the paper: another object is a failure
                    found = (env.last_diag or {}).get("search_found")  # a guarded place's search (place_search)
                    if found is not None:
                        res[s.name]["search"].append((found, ok))
                    if record is not None and s.name in ("default", "separated"):
                        record(f"insertion/{s.name}/{setting}", s.policy, td)
                    advance(progress)
        for s in systems:
            r = res[s.name]
            out[f"{s.name}/{setting}"] = {"success": stats(r["all"]), "grasp_rate": stats(r["grasp"]),
                                          "actions": stats(r["actions"]), "rejected": r["rejected"],
                                          "outcomes": r["outcomes"], "success_no_other": stats(r["no_other"]),
                                          "per_shape": {sh: stats(v) for sh, v in r["shape"].items()},
                                          # tries whose guarded place searched; of them, found a deeper point; inserted
                                          "searched": len(r["search"]), "search_found": sum(f for f, _ in r["search"]),
                                          "searched_inserted": sum(ok for _, ok in r["search"])}
            log(f"  insertion {s.name}/{setting}: {100 * stats(r['all'])['mean']:.0f} % (n={len(r['all'])})")
    return out
