"""Synthetic transitions for the tests and the training bench: boxes drawn into heightmaps, no simulator.

The tests import it as ``from synthetic import make_synthetic_transitions`` (pytest puts tests/ on the path);
``bench/bench_train.py`` puts tests/ on ``sys.path`` first.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from torchrl_pp import geometry
from torchrl_pp import keys as K
from torchrl_pp.data.samples import make_generator

__all__ = ["make_synthetic_transitions"]


def _draw_box(img: torch.Tensor, x, y, theta, *, length: float, width: float, height: float) -> torch.Tensor:
    """Add a box (top at ``height``) footprint to a ``(1, H, W)`` heightmap, max-composited."""
    H, W = img.shape[-2:]
    rows = torch.arange(H, dtype=torch.float32).view(H, 1).expand(H, W)
    cols = torch.arange(W, dtype=torch.float32).view(1, W).expand(H, W)
    px, py = geometry.pixel_to_metric(rows, cols, size=W)
    dx, dy = px - float(x), py - float(y)
    c, s = math.cos(float(theta)), math.sin(float(theta))
    u, v = c * dx + s * dy, -s * dx + c * dy
    inside = (u.abs() <= length / 2) & (v.abs() <= width / 2)
    # a tapered top makes the box's orientation and centre visible in the window
    h = height * (1.0 - 0.3 * (u / (length / 2)).clamp(-1, 1) * (u > 0))
    return torch.maximum(img, torch.where(inside, h, torch.zeros_like(h)).unsqueeze(0))


def make_synthetic_transitions(
    n: int,
    *,
    steps_per_episode: int = 1,
    success_rate: float = 1.0,
    clutter: int = 0,
    size: int = geometry.CANVAS,
    seed: int | None = None,
) -> TensorDict:
    """Transitions with the :mod:`torchrl_pp.keys` layout, from boxes drawn into heightmaps.

    Each action grasps a box (drawn in the grasp image at the grasp pose, aligned with the
    gripper) and places it: the result image is the place image plus the same box at the place
    pose. Consecutive actions of a bin episode stack up (each result is the next place image),
    so further hindsight has real later states. The goal image is the episode's final result.

    Args:
        n: number of transitions.
        steps_per_episode: actions per place-bin episode.
        success_rate: share of successful grasps (failed ones leave the place bin unchanged).
        clutter: extra random boxes in each episode's initial place bin.
        size: image side.
        seed: random seed.

    Examples:
        >>> td = make_synthetic_transitions(4, steps_per_episode=2, seed=0)
        >>> td["next", "bin_step"].tolist()
        [0, 1, 0, 1]
    """
    g = make_generator(0 if seed is None else seed)
    rnd = lambda *s: torch.rand(*s, generator=g)  # noqa: E731
    lim = 0.07
    grasp_imgs, place_imgs, result_imgs, goal_imgs = [], [], [], []
    gposes, pposes, prims, succ, eps, steps = [], [], [], [], [], []
    ep = -1
    place = None
    goal_slots = []
    for i in range(n):
        k = i % steps_per_episode
        if k == 0:
            ep += 1
            place = torch.zeros(1, size, size)
            for _ in range(clutter):
                x, y = (rnd(2) * 2 - 1) * lim
                place = _draw_box(place, x, y, float(rnd(1)) * math.pi, length=0.02, width=0.015, height=0.015)
            goal_slots.append([])
        length = 0.02 + 0.03 * float(rnd(1))
        width = 0.012 + 0.01 * float(rnd(1))
        height = 0.01 + 0.03 * float(rnd(1))
        gx, gy = ((rnd(2) * 2 - 1) * lim).tolist()
        gth = float((rnd(1) * 2 - 1) * (math.pi / 2 - 0.1))
        grasp = _draw_box(torch.zeros(1, size, size), gx, gy, gth, length=width, width=length, height=height)
        px, py = ((rnd(2) * 2 - 1) * lim).tolist()
        pth = float((rnd(1) * 2 - 1) * (math.pi / 2 - 0.1))
        ok = bool(rnd(1) < success_rate)
        result = _draw_box(place, px, py, pth, length=length, width=width, height=height) if ok else place.clone()
        grasp_imgs.append(grasp)
        place_imgs.append(place)
        result_imgs.append(result)
        goal_slots[-1].append(i)
        gposes.append([gx, gy, height, gth])
        pposes.append([px, py, height, pth])
        prims.append(int(torch.randint(0, 4, (1,), generator=g)))
        succ.append(ok)
        eps.append(ep)
        steps.append(k)
        place = result
    for slot in goal_slots:  # the demonstrated goal: the episode's final state
        for i in slot:
            goal_imgs.append(result_imgs[slot[-1]])
    return TensorDict(
        {
            K.GRASP_IMAGE: torch.stack(grasp_imgs),
            K.PLACE_IMAGE: torch.stack(place_imgs),
            K.GOAL_IMAGE: torch.stack(goal_imgs),
            K.ACTION: {
                "grasp_pose": torch.tensor(gposes, dtype=torch.float32),
                "grasp_primitive": torch.tensor(prims, dtype=torch.long),
                "place_pose": torch.tensor(pposes, dtype=torch.float32),
            },
            "next": {
                K.RESULT_IMAGE: torch.stack(result_imgs),
                K.GRASP_SUCCESS: torch.tensor(succ).unsqueeze(-1),
                K.REWARD: torch.tensor(succ, dtype=torch.float32).unsqueeze(-1),
                K.BIN_EPISODE: torch.tensor(eps, dtype=torch.long),
                K.BIN_STEP: torch.tensor(steps, dtype=torch.long),
            },
        },
        batch_size=[n],
    )
