"""Multiple steps (§IV-E, Fig. 8): reach a goal with several objects, and follow a list of goals.

* **One goal, several objects** (:func:`multistep_experiment`): ``n_objects`` (6) objects lie
  in the grasp bin; one demonstrated goal image shows all of them at random non-overlapping
  poses of the place bin; the system acts again and again on the updated images (the goal
  image stays the same) until the grasp bin is empty or ``max_steps`` (``2 n``) actions.
* **A sequence of goals** (:func:`sequence_experiment`): an instruction list of goal images,
  goal ``k`` showing the first ``k`` objects of a small structure (:data:`STRUCTURE`); each
  goal gets up to ``attempts`` actions until one grasp succeeds, then the next goal is shown
  (``PickPlaceEnv.set_goal``).

Both report, for every goal object, the error of the nearest placed object of its type
(greedy matching, symmetry-aware), the completion (share of goal objects with an object of
their type within :data:`DONE_MM`) and the share of episodes completed in full.

Examples:
    >>> lay = random_layout(["cube", "cylinder"], {"cube": 0.03, "cylinder": 0.02}, np.random.default_rng(0))
    >>> len(lay), lay[0][0]
    (2, 'cube')
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from torchrl_pp import keys as K
from torchrl_pp.geometry import BIN_HALF_SIZE

from .common import act, advance, progress_note, scene_env, seed_scene, stats

if TYPE_CHECKING:
    import os
    from collections.abc import Callable, Sequence
    from typing import Any

    from tensordict import TensorDictBase
    from tqdm import tqdm

    from torchrl_pp.envs.camera import DepthNoise
    from torchrl_pp.envs.pick_place_env import PickPlaceEnv

    from .common import System

__all__ = ["multistep_experiment", "sequence_experiment", "random_layout", "final_errors", "STRUCTURE", "DONE_MM"]

DONE_MM = 10.0  # a goal object counts as reached with an object of its type this close (the env's "filled")
# a small flat structure built object by object: a beam on two pillars, a roof in front
STRUCTURE = [("cube", -0.030, -0.015, 0.0), ("cube", 0.030, -0.015, 0.0), ("cuboid", 0.0, 0.035, 0.0),
             ("triangular_prism", 0.0, -0.070, 0.0)]


def random_layout(names: Sequence[str], radii: dict, rng: np.random.Generator, *, margin: float = 0.035,
                  gap: float = 0.012, tries: int = 200) -> list:
    """Non-overlapping random poses ``[(name, x, y, theta)]`` in a bin for the named objects."""
    out, placed = [], []
    for name in names:
        r = radii[name]
        lim = BIN_HALF_SIZE - margin - r
        for _ in range(tries):
            x, y = rng.uniform(-lim, lim, 2)
            if all(math.hypot(x - px, y - py) > r + pr + gap for px, py, pr in placed):
                break
        placed.append((x, y, r))
        out.append((name, float(x), float(y), float(rng.uniform(-math.pi, math.pi))))
    return out


def final_errors(env: PickPlaceEnv, layout: Sequence[tuple[str, float, float, float]]) -> list:
    """Per goal object ``(name, mm, deg)`` against the nearest unused placed object of its type (nan: none),
    measured at the centres as the placement experiment measures (``Cell.slot_centre``)."""
    from torchrl_pp.envs.metrics import placement_error

    sym = {o.name: o.symmetry for o in env.catalogue}
    here = [(p[0], p[2], p[3], p[5]) for p in env.object_poses(1, centre=True)]
    used, out = set(), []
    for name, gx, gy, gth in layout:
        goal = env.cell.slot_centre(env.names[name], 1, gx, gy, gth)
        cands = [(placement_error((x, y, th), goal, symmetry=sym[name]), i)
                 for i, (n, x, y, th) in enumerate(here) if n == name and i not in used]
        if cands:
            (mm, deg), i = min(cands)
            used.add(i)
            out.append((name, mm, deg))
        else:
            out.append((name, math.nan, math.nan))
    return out


def _summary(errors: list, steps: list, step_errors: list) -> dict:
    mm = [e[1] for ep in errors for e in ep]
    deg = [e[2] for ep in errors for e in ep]
    done = [float(np.isfinite(e[1]) and e[1] <= DONE_MM) for ep in errors for e in ep]
    full = [float(all(np.isfinite(e[1]) and e[1] <= DONE_MM for e in ep)) for ep in errors]
    return {"translation_mm": stats(mm), "rotation_deg": stats(deg), "completion": stats(done),
            "full_completion": stats(full), "actions": stats(steps), "step_translation_mm": stats(step_errors),
            "episodes": len(errors)}


def multistep_experiment(systems: Sequence[System], *, object_set: str | os.PathLike, episodes: int, seed: int,
                         n_objects: int = 6, noise: bool | DepthNoise = True, rgb: bool = False,
                         max_steps: int | None = None, record: Callable[[str, Any, TensorDictBase], None] | None = None,
                         log: Callable[..., Any] | None = print, env: PickPlaceEnv | None = None,
                         progress: tqdm | None = None) -> dict:
    """One goal image with ``n_objects`` objects, reached action after action (module docstring).

    Args:
        systems: :class:`~torchrl_pp.eval.common.System` s.
        object_set: the objects (the trained set).
        episodes: scenes per system (each a new random goal of ``n_objects``).
        seed: base seed.
        max_steps: actions per episode (default ``2 * n_objects``).
        env: a shared env (:func:`~torchrl_pp.eval.common.scene_env`).
        progress: a progress bar (:func:`~torchrl_pp.eval.common.progress_bar`) advanced per system's episode:
            ``episodes * len(systems)`` in all.

    Returns:
        ``{system: {"completion", "full_completion", "translation_mm", "rotation_deg", "actions",
        "step_translation_mm": stats, "per_object": [[(name, mm, deg), ...], ...]}, "n_objects": n}``.
    """
    from torchrl_pp.envs.objects import make_object_set

    cat = make_object_set(object_set)
    names = [o.name for o in cat]
    radii = {o.name: o.radius for o in cat}
    max_steps = max_steps or 2 * n_objects
    scenes = []
    for e in range(episodes):
        rng = np.random.default_rng(seed + e)
        ids = rng.choice(len(cat), size=n_objects, replace=len(cat) < n_objects).tolist()
        scenes.append((ids, random_layout([names[i] for i in ids], radii, rng)))
    with scene_env(env, object_set=cat, goal_mode="layout", layouts=[scenes[0][1]], noise=noise, rgb=rgb,
                   seed=seed) as env:
        out = _multistep(env, systems, scenes, seed=seed, max_steps=max_steps, record=record, log=log, progress=progress)
    out["n_objects"] = n_objects
    return out


def _multistep(env, systems, scenes, *, seed, max_steps, record, log, progress=None) -> dict:
    out = {}
    for s in systems:
        progress_note(progress, s.name)
        errors, steps, step_err = [], [], []
        for e, (ids, layout) in enumerate(scenes):
            env.configure(spawn_ids=ids, layouts=[layout])
            seed_scene(env, s, seed + e)
            td = env.reset()
            n = 0
            while n < max_steps and env.cell.objects_in(env.grasp_bin) and env.place_bin == 1:
                td = act(env, s.policy, td)
                mm = float(td["next", K.PLACE_ERROR_MM].item())
                if np.isfinite(mm):
                    step_err.append(mm)
                if record is not None and s.name == "default":
                    record(f"multistep/{s.name}", s.policy, td)
                td = env.step_mdp(td)
                n += 1
            errors.append(final_errors(env, layout))
            steps.append(n)
            advance(progress)
        out[s.name] = _system_summary(errors, steps, step_err, log=log,
                                      label=f"multistep {s.name}", n=f"{len(scenes)} x {len(scenes[0][0])}")
    return out


def _system_summary(errors, steps, step_err, *, log, label: str, n: str) -> dict:
    """One system's summary with its per-object errors, logged in one line."""
    out = _summary(errors, steps, step_err)
    out["per_object"] = [[(nm, round(a, 2), round(b, 2)) for nm, a, b in ep] for ep in errors]
    log(f"  {label}: completion {100 * out['completion']['mean']:.0f} %, "
        f"{out['translation_mm']['mean']:.1f} mm (n={n})")
    return out


def sequence_experiment(systems: Sequence[System], *, object_set: str | os.PathLike, episodes: int, seed: int,
                        structure: Sequence[tuple[str, float, float, float]] | None = None, attempts: int = 2,
                        noise: bool | DepthNoise = True, rgb: bool = False,
                        record: Callable[[str, Any, TensorDictBase], None] | None = None,
                        log: Callable[..., Any] | None = print, env: PickPlaceEnv | None = None,
                        progress: tqdm | None = None) -> dict:
    """A list of goal images (goal ``k`` = the first ``k`` objects of ``structure``), one at a time.

    ``progress``: a progress bar (:func:`~torchrl_pp.eval.common.progress_bar`) advanced per system's episode:
    ``episodes * len(systems)`` in all.

    Returns the same entries as :func:`multistep_experiment`, and ``"structure"``.
    """
    from torchrl_pp.envs.objects import make_object_set

    cat = make_object_set(object_set)
    names = [o.name for o in cat]
    structure = list(structure or STRUCTURE)
    # other object sets: the structure's poses with the set's objects in turn
    structure = [(n if n in names else names[i % len(names)], x, y, th) for i, (n, x, y, th) in enumerate(structure)]
    with scene_env(env, object_set=cat, goal_mode="layout", layouts=[structure], noise=noise, rgb=rgb, seed=seed,
                   spawn_ids=[n for n, *_ in structure]) as env:
        out = _sequence(env, systems, structure, episodes=episodes, seed=seed, attempts=attempts, record=record, log=log,
                        progress=progress)
    out["structure"] = [list(o) for o in structure]
    return out


def _sequence(env, systems, structure, *, episodes, seed, attempts, record, log, progress=None) -> dict:
    out = {}
    for s in systems:
        progress_note(progress, s.name)
        errors, steps, step_err = [], [], []
        for e in range(episodes):
            seed_scene(env, s, seed + e)
            td = env.reset()
            n = 0
            for k in range(1, len(structure) + 1):  # goal k: the first k objects
                if env.place_bin != 1:
                    break
                for _ in range(attempts):
                    td.update(env.set_goal(structure[:k]))
                    td = act(env, s.policy, td)
                    n += 1
                    nxt = td["next"]
                    mm = float(nxt[K.PLACE_ERROR_MM].item())
                    if np.isfinite(mm):
                        step_err.append(mm)
                    if record is not None and s.name == "default":
                        record(f"sequence/{s.name}", s.policy, td)
                    ok = bool(nxt[K.GRASP_SUCCESS].item())
                    td = env.step_mdp(td)
                    if ok or env.place_bin != 1:
                        break
            errors.append(final_errors(env, structure))
            steps.append(n)
            advance(progress)
        out[s.name] = _system_summary(errors, steps, step_err, log=log,
                                      label=f"sequence {s.name}", n=f"{episodes} x {len(structure)}")
    return out
