"""Selection (§IV-D, Fig. 7): grasp the one object of five that the goal shows.

Five **distinct** object types drawn at random from a set lie in the grasp bin; the goal shows
one of them at a random free pose of the empty place bin; a trial succeeds when the system
grasps an object of that type (``next/object_id``). The same scene (same seed) is given to
every system:

* the model (``default``, and ``separated`` N = 1), the ground-truth ``oracle`` (upper bound)
  and ``random`` actions (the paper quotes chance, 20 %: also reported);
* **template matching**, the paper's baseline: the goal minus the place-bin image before the
  action gives the target's template (:func:`goal_template`), matched in the grasp image over
  rotations with ``cv2.matchTemplate`` (:func:`match_template`); the grasp goes to the
  grasp-bin object nearest the best match (ground truth picks the object; the grasp itself
  is assumed to succeed, so this is the baseline's selection rate, an upper bound on its
  success).

Examples:
    >>> import numpy as np
    >>> before = np.zeros((110, 110), np.float32)
    >>> goal = before.copy(); goal[50:60, 50:70] = 0.03
    >>> tmpl = goal_template(before, goal)
    >>> grasp = np.zeros((110, 110), np.float32); grasp[20:30, 70:90] = 0.03
    >>> r, c, _, _ = match_template(grasp, tmpl)
    >>> abs(r - 24.5) <= 1 and abs(c - 79.5) <= 1
    True
"""
from __future__ import annotations

import math

import numpy as np

from torchrl_pp import geometry as geo
from torchrl_pp import keys as K

from .common import act, scene_env, seed_scene, stats

__all__ = ["goal_template", "match_template", "template_choice", "selection_experiment", "selection_success",
           "SELECTION_OBJECTS"]

SELECTION_OBJECTS = 5


def _height(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    return a[0] if a.ndim == 3 else a


def goal_template(before, goal, *, threshold: float = 0.003, pad: int = 2) -> np.ndarray | None:
    """The target's template: the goal's heights where the goal adds an object to ``before``.

    Args:
        before: place-bin heightmap before the action, ``(H, W)`` or ``(C, H, W)``.
        goal: the goal heightmap.
        threshold: height (m) an object must add.
        pad: pixels of background kept around the object.

    Returns:
        a square ``float32`` template (side = the object's diagonal + padding, so that every
        rotation fits) with the object centred and zero around it, or ``None`` when the goal
        adds nothing.
    """
    from torchrl_pp.placement_error import object_mask

    before, goal = _height(before), _height(goal)
    mask = object_mask(np.clip(goal - before, 0, None), threshold)
    if mask.sum() < 4:
        return None
    rows, cols = np.nonzero(mask)
    cr, cc = (rows.min() + rows.max()) / 2, (cols.min() + cols.max()) / 2
    half = int(math.ceil(math.hypot(rows.max() - rows.min() + 1, cols.max() - cols.min() + 1) / 2)) + pad
    obj = np.where(mask, goal, 0).astype(np.float32)
    size = 2 * half + 1
    M = np.float32([[1, 0, half - cc], [0, 1, half - cr]])
    import cv2

    return cv2.warpAffine(obj, M, (size, size), flags=cv2.INTER_NEAREST, borderValue=0)


def match_template(image, template, *, angles: int = 36) -> tuple[float, float, float, float]:
    """Best match of ``template`` in a heightmap over ``angles`` rotations (``cv2.matchTemplate``, squared difference).

    Args:
        image: grasp-bin heightmap ``(H, W)`` or ``(C, H, W)``.
        template: from :func:`goal_template`.
        angles: rotations tried over 360 degrees.

    Returns:
        ``(row, col, angle_rad, score)``: the template centre's pixel in ``image``, its rotation,
        and the mean squared height difference there (lower is better).
    """
    import cv2

    img = _height(image)
    t = np.asarray(template, np.float32)
    h = t.shape[0]
    c = (h - 1) / 2
    best = (np.inf, 0, 0, 0.0)
    for k in range(angles):
        a = 360.0 * k / angles
        M = cv2.getRotationMatrix2D((c, c), a, 1.0)
        rt = cv2.warpAffine(t, M, (h, h), flags=cv2.INTER_LINEAR, borderValue=0)
        res = cv2.matchTemplate(img, rt, cv2.TM_SQDIFF)
        mn, _, loc, _ = cv2.minMaxLoc(res)
        if mn < best[0]:
            best = (mn, loc[1], loc[0], a)
    score, r0, c0, a = best
    return float(r0 + c), float(c0 + c), math.radians(a), float(score / t.size)


def template_choice(grasp_image, place_image, goal_image, grasp_objects, *, angles: int = 36):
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
    x, y = geo.pixel_to_metric(r, c, size=_height(grasp_image).shape[-1])
    d = [math.hypot(float(x) - ox, float(y) - oy) for _, ox, oy in grasp_objects]
    return int(grasp_objects[int(np.argmin(d))][0])


def selection_success(target: int, grasped: int, grasp_success: bool) -> bool:
    """A trial succeeds when the grasp succeeded and the grasped object is of the goal's type.

    Examples:
        >>> selection_success(3, 3, True), selection_success(3, 2, True), selection_success(3, 3, False)
        (True, False, False)
    """
    return bool(grasp_success) and int(grasped) == int(target) and int(target) >= 0


def selection_experiment(systems, *, object_set, trials: int, seed: int, noise=True, rgb: bool = False,
                         n_objects: int = SELECTION_OBJECTS, record=None, log=print, env=None) -> dict:
    """Run the selection trials (module docstring) for every system and the template baseline.

    Returns:
        ``{"systems": {name: {"success": stats, "grasp_rate": stats, "correct_given_grasp": stats}},
        "template": {"success": stats}, "chance": 1 / n, "n_objects": n}``.
    """
    with scene_env(env, object_set=object_set, num_objects=n_objects, goal_mode="random", noise=noise, rgb=rgb,
                   seed=seed) as e:
        return _selection(e, systems, object_set=object_set, trials=trials, seed=seed, n_objects=n_objects,
                          record=record, log=log)


def _selection(env, systems, *, object_set, trials, seed, n_objects, record, log) -> dict:
    n_types = len(env.catalogue)
    per = {s.name: {"success": [], "grasp": [], "correct": []} for s in systems}
    template = []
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
    out = {"systems": {n: {"success": stats(v["success"]), "grasp_rate": stats(v["grasp"]),
                           "correct_given_grasp": stats(v["correct"])} for n, v in per.items()},
           "template": {"success": stats(template)}, "chance": 1.0 / n_objects, "n_objects": n_objects,
           "object_set": str(object_set)}
    msg = ", ".join(f"{n} {100 * r['success']['mean']:.0f} %" for n, r in out["systems"].items())
    log(f"  selection {object_set}: {msg}, template {100 * out['template']['success']['mean']:.0f} % (n={trials})")
    return out
