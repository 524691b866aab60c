"""Selection (§IV-D, Fig. 7): grasp the one object of five that the goal shows.

Five **distinct** object types drawn at random from a set lie in the grasp bin; the goal shows
one of them at a random free pose of the empty place bin; a trial succeeds when the system
grasps an object of that type (``next/object_id``). The same scene (same seed) is given to
every system:

* the model (``default``, and ``separated`` N = 1), the ground-truth ``oracle`` (upper bound)
  and ``random`` actions (the paper quotes chance, 20 %: also reported);
* **template matching**, the paper's baseline: the goal minus the place-bin image before the
  action gives the target's template (:func:`~torchrl_pp.policy.goal_match.goal_template`), matched in the
  grasp image over rotations with ``cv2.matchTemplate`` (:func:`~torchrl_pp.policy.goal_match.match_template`);
  the grasp goes to the grasp-bin object nearest the best match (ground truth picks the object; the
  grasp itself is assumed to succeed, so this is the baseline's selection rate, an upper bound on its
  success).

Examples:
    >>> import numpy as np
    >>> before = np.zeros((110, 110), np.float32)
    >>> goal = before.copy(); goal[50:60, 50:70] = 0.03
    >>> grasp = np.zeros((110, 110), np.float32); grasp[20:30, 70:90] = 0.03; grasp[80:95, 20:35] = 0.02
    >>> template_choice(grasp, before, goal, [(4, 0.078, 0.094), (7, -0.078, -0.08)])  # catalogue ids, bin x, y
    4
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from torchrl_pp import geometry as geo
from torchrl_pp import keys as K
from torchrl_pp.policy.goal_match import goal_template, match_template

from .common import act, advance, progress_note, scene_env, seed_scene, stats

if TYPE_CHECKING:
    import os
    from collections.abc import Callable, Sequence
    from typing import Any

    from tensordict import TensorDictBase
    from tqdm import tqdm

    from torchrl_pp.envs.camera import DepthNoise
    from torchrl_pp.envs.pick_place_env import PickPlaceEnv

    import torch

    from .common import System

__all__ = ["goal_template", "match_template", "template_choice", "selection_experiment", "selection_success",
           "SELECTION_OBJECTS"]

SELECTION_OBJECTS = 5


def template_choice(grasp_image: np.ndarray | torch.Tensor, place_image: np.ndarray | torch.Tensor,
                    goal_image: np.ndarray | torch.Tensor, grasp_objects: Sequence[Sequence[float]], *,
                    angles: int = 36) -> int:
    """The template-matching baseline's chosen object: the grasp-bin object nearest the best match.

    Args:
        grasp_image, place_image, goal_image: the observation's images.
        grasp_objects: ground truth ``[(catalogue_id, x, y), ...]`` of the grasp bin (bin frame).

    Returns:
        the chosen object's catalogue id (``-1`` when the goal adds nothing or the bin is empty).
    """
    tmpl = goal_template(place_image, goal_image)
    if tmpl is None or not grasp_objects:
        return -1
    r, c, _, _ = match_template(grasp_image, tmpl, angles=angles)
    x, y = geo.pixel_to_metric(r, c, size=np.shape(grasp_image)[-1])
    d = [math.hypot(float(x) - ox, float(y) - oy) for _, ox, oy in grasp_objects]
    return int(grasp_objects[int(np.argmin(d))][0])


def selection_success(target: int, grasped: int, grasp_success: bool) -> bool:
    """A trial succeeds when the grasp succeeded and the grasped object is of the goal's type.

    Examples:
        >>> selection_success(3, 3, True), selection_success(3, 2, True), selection_success(3, 3, False)
        (True, False, False)
    """
    return bool(grasp_success) and int(grasped) == int(target) and int(target) >= 0


def selection_experiment(systems: Sequence[System], *, object_set: str | os.PathLike, trials: int, seed: int,
                         noise: bool | DepthNoise = True, rgb: bool = False, n_objects: int = SELECTION_OBJECTS,
                         record: Callable[[str, Any, TensorDictBase], None] | None = None,
                         log: Callable[..., Any] | None = print, env: PickPlaceEnv | None = None,
                         progress: tqdm | None = None) -> dict:
    """Run the selection trials (module docstring) for every system and the template baseline.

    ``progress``: a progress bar (:func:`~torchrl_pp.eval.common.progress_bar`) advanced per system's trial:
    ``trials * len(systems)`` in all.

    Returns:
        ``{"systems": {name: {"success": stats, "grasp_rate": stats, "correct_given_grasp": stats}},
        "template": {"success": stats}, "chance": 1 / n, "n_objects": n}``.
    """
    with scene_env(env, object_set=object_set, num_objects=n_objects, goal_mode="random", noise=noise, rgb=rgb,
                   seed=seed) as e:
        return _selection(e, systems, object_set=object_set, trials=trials, seed=seed, n_objects=n_objects,
                          record=record, log=log, progress=progress)


def _selection(env, systems, *, object_set, trials, seed, n_objects, record, log, progress=None) -> dict:
    n_types = len(env.catalogue)
    per = {s.name: {"success": [], "grasp": [], "correct": []} for s in systems}
    template = []
    progress_note(progress, Path(str(object_set)).name)
    for t in range(trials):
        s_seed = seed + t
        rng = np.random.default_rng(s_seed)
        ids = rng.choice(n_types, size=n_objects, replace=n_types < n_objects).tolist()
        env.configure(spawn_ids=ids)
        for i, s in enumerate(systems):
            seed_scene(env, s, s_seed)
            td = env.reset()
            target = int(env.goal.objects[0][0]) if env.goal.objects else -1
            if i == 0:
                objs = [(env.names[name], x, y) for name, _b, x, y, *_ in env.object_poses(env.grasp_bin)]
                choice = template_choice(td[K.GRASP_IMAGE].numpy(), td[K.PLACE_IMAGE].numpy(), td[K.GOAL_IMAGE].numpy(), objs)
                template.append(float(choice == target))
            td = act(env, s.policy, td)
            nxt = td["next"]
            ok_grasp = bool(nxt[K.GRASP_SUCCESS].item())
            grasped = int(nxt[K.OBJECT_ID].item())
            per[s.name]["success"].append(float(selection_success(target, grasped, ok_grasp)))
            per[s.name]["grasp"].append(float(ok_grasp))
            if ok_grasp:
                per[s.name]["correct"].append(float(grasped == target))
            if record is not None and s.name == "default":
                record(f"selection/{object_set}", s.policy, td)
            advance(progress)
    out = {"systems": {n: {"success": stats(v["success"]), "grasp_rate": stats(v["grasp"]),
                           "correct_given_grasp": stats(v["correct"])} for n, v in per.items()},
           "template": {"success": stats(template)}, "chance": 1.0 / n_objects, "n_objects": n_objects,
           "object_set": str(object_set)}
    msg = ", ".join(f"{n} {100 * r['success']['mean']:.0f} %" for n, r in out["systems"].items())
    log(f"  selection {object_set}: {msg}, template {100 * out['template']['success']['mean']:.0f} % (n={trials})")
    return out
