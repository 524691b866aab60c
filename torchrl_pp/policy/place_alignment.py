"""Place-pose alignment (ours): refine a planned place pose by matching heights, no object model.

The nets choose a place among 37 angles and on a 3.125 mm grid, and rank turns of a few degrees
poorly (the Merge NN compares two embeddings; the Window Match NN, 32-pixel windows). Once the
grasp and the place are chosen, the images say more: the goal shows what the place bin should
gain (``goal - place``), and the grasp image shows the object the planned grasp will take. This
module finds the rigid planar motion ``M`` (grasp bin -> place bin) that lays the grasp image's
heights best onto the object the goal adds, searched near the plan's own motion, and returns the
place pose ``M G`` (``G`` the grasp pose) that carries the grasped object there:

1. **Template**: the pixels the goal adds (``goal - place`` above ``threshold``), the connected
   part nearest the planned place, plus a ring of ``ring`` pixels around it (which must stay
   empty). Invalid depth pixels (0) of either image carry no weight.
2. **Search**: turns ``phi`` within ``turn_deg`` of the plan's turn and shifts within 7.5 mm, on
   a coarse grid (3 deg, 2.5 mm), then on finer ones around the best (0.75 deg and mm, then
   0.25); of fits within 0.1 mm, the one turned least from the plan wins. The cost is the mean
   absolute height difference (clipped at 1 cm, so a neighbour in clutter costs no more than a
   missing pixel) between the template and the grasp image sampled (bilinear) where ``M`` sends
   it back.
3. **Check**: a best fit that still differs by more than ``max_cost`` (2.5 mm) on average keeps
   the plan: the grasped object does not look from above as the goal's does (it leans on others
   in clutter, or it is another object), and its alignment would mislead.
4. **Jaws**: a parallel gripper centres what it closes on along its closing axis (measured in the
   simulator: 2.3 mm mean motion along that axis, 0.5 mm across it and 1.2 deg of turn in the
   hand); the place pose is moved by the object's offset from the jaws' centre so the centred
   object still lands on the goal (``centre_in_jaws``), the offset of the part the fingers meet
   (within their width across the axis, above their tips).

It works on any heightmaps (simulated or recorded) at any resolution (``pixel_size``), and is used
by :class:`~torchrl_pp.policy.inference.PickPlacePolicy` with ``align_place=True``, which hands it a camera's
finer pictures where the tensordict has them (``PickPlaceEnv(fine_images=3)``: 1.04 mm pixels; a
rendered pixel is a point sample, so on the nets' 3.125 mm an edge is known to 3 mm). Measured on the
shipped model, 162 isolation placements: 1.50 mm / 2.8 deg on the fine pictures, 2.26 mm / 4.5 deg on
the nets' images (without the fingers' band), 2.34 mm / 10.3 deg without the alignment.

Examples:
    >>> import math, torch
    >>> grasp = torch.zeros(1, 110, 110); grasp[0, 50:58, 45:65] = 0.02       # a 25 x 62 mm bar
    >>> place = torch.zeros(1, 110, 110)
    >>> goal = torch.zeros(1, 110, 110); goal[0, 52:60, 40:60] = 0.02         # the same bar, 15.6 mm left, 6 mm down
    >>> gpose = torch.tensor([0.0, 0.0, 0.01, math.pi / 2])                   # jaws close across the bar
    >>> ppose = torch.tensor([-0.015, -0.004, 0.01, math.pi / 2 + 0.1])       # the plan: 5.7 deg off
    >>> aligned, info = align_place_pose(grasp, place, goal, gpose, ppose)
    >>> [round(1000 * float(v), 1) for v in aligned[:2]], round(math.degrees(float(aligned[3] - ppose[3])), 2)
    ([-15.7, -3.1], -5.75)
    >>> round(info["plan_cost_mm"], 1), round(info["cost_mm"], 1)
    (1.6, 0.0)

    The bar lands 15.6 mm left and 6.25 mm below where it lay, unturned (to the 0.25 mm grid); the
    jaws will centre it (it lies 3.1 mm off their centre along their closing axis, the bin's y), so
    the place is 3.1 mm higher than that.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from torchrl_pp import geometry as geo
from torchrl_pp.silhouette import carried_pose, goal_template, search_fit, valid_pixels

__all__ = ["align_place_pose"]

def align_place_pose(grasp_image: torch.Tensor, place_image: torch.Tensor, goal_image: torch.Tensor,
                     grasp_pose: torch.Tensor, place_pose: torch.Tensor, *, turn_deg: float = 180.0,
                     threshold: float = 0.003, ring: int = 2, max_gap: float = 0.015, max_cost: float = 0.0025,
                     centre_in_jaws: bool = True, pixel_size: float = geo.PIXEL_SIZE) -> tuple[torch.Tensor, dict]:
    """The place pose that lays the grasped object onto the goal's, searched near ``place_pose``.

    Args:
        grasp_image, place_image, goal_image: ``(C, H, W)`` heightmaps (channel 0, metres).
        grasp_pose: the planned grasp ``(x, y, z, theta)`` in the grasp bin's frame.
        place_pose: the planned place ``(x, y, z, theta)`` in the place bin's frame.
        turn_deg: the search's half width in turn about the plan's (180, the default: every turn).
        threshold: height (m) the goal must add to a pixel for it to be the object's.
        ring: pixels around the goal's object that must match the grasp bin's (empty) floor.
        max_gap: the plan is kept when the goal adds nothing within this distance (m) of its place
            point: the nets did not aim at an object of the goal.
        max_cost: the plan is kept when the best fit's mean height difference exceeds this (m): the
            grasped object does not look as the goal's does from above (it leans on others in clutter,
            or is another object). Measured on the shipped model: good fits 1.1-1.7 mm, those of objects
            grasped tilted or of another type 3-7 mm.
        centre_in_jaws: move the place by the object's offset from the jaws' centre along their
            closing axis (the jaws centre it as they close).
        pixel_size: metres per pixel.

    Returns:
        ``(pose, info)``: the aligned place pose ``(4,)`` (its ``z`` is the plan's) and a dict with
        ``aligned`` (False when the goal adds nothing within ``max_gap`` of the place, or the best fit
        costs more than ``max_cost``: the plan is returned),
        ``cost_mm`` (mean height difference after, in mm), ``plan_cost_mm`` (at the plan),
        ``turn_deg`` and ``shift_mm`` (how far the place moved) and, aligned, ``rise`` (m: how much
        higher the goal shows the object than the grasp image, :func:`_rise`).
    """
    plan = place_pose.detach().double().cpu()
    g = [float(v) for v in grasp_pose.detach().double().cpu()]
    xp, yp = float(plan[0]), float(plan[1])
    unchanged = dict(aligned=False, cost_mm=math.nan, plan_cost_mm=math.nan, turn_deg=0.0, shift_mm=0.0, rise=math.nan)
    template = goal_template(goal_image, place_image, (xp, yp), threshold=threshold, ring=ring, max_gap=max_gap,
                              pixel_size=pixel_size)
    if template is None:
        return place_pose.clone(), unchanged
    grasp = grasp_image[:1].float().cpu()
    grasp = torch.cat([grasp, valid_pixels(grasp).float()])[None]  # heights and where they are valid
    cost, plan_cost, back, phi, shift, pivot = search_fit(grasp, template, g, plan, turn_deg=turn_deg,
                                                       pixel_size=pixel_size)
    if cost > max_cost:
        return place_pose.clone(), dict(unchanged, cost_mm=1000 * cost, plan_cost_mm=1000 * plan_cost)
    tx, ty, theta = carried_pose(g, template, phi, shift, pivot)
    phi0 = float(plan[3]) - g[3]
    inside, heights = template["inside"], template["heights"]
    rise = _rise(grasp, template, back, pixel_size)
    if centre_in_jaws:
        # the object's extent along the closing axis (hand x) where the fingers meet it: within their
        # width across that axis and above their tips, seen where M sends the goal's object back
        bx, by = back[inside, 0] - g[0], back[inside, 1] - g[1]
        along = math.cos(g[3]) * bx + math.sin(g[3]) * by
        across = -math.sin(g[3]) * bx + math.cos(g[3]) * by
        touched = (across.abs() <= geo.FINGER_WIDTH / 2) & (heights[inside] > g[2])
        if bool(touched.any()):
            along = along[touched]
        offset = float(along.min() + along.max()) / 2
        tx, ty = tx + math.cos(theta) * offset, ty + math.sin(theta) * offset
    pose = place_pose.clone()
    pose[0], pose[1], pose[3] = tx, ty, float(geo.wrap_angle(theta))
    return pose, dict(aligned=True, cost_mm=1000 * cost, plan_cost_mm=1000 * plan_cost,
                      turn_deg=math.degrees(phi - phi0), shift_mm=1000 * math.hypot(tx - xp, ty - yp), rise=rise)


def _rise(grasp, template, back, pixel_size) -> float:
    """How much higher the goal shows the object than the grasp image does (m): the median, over the
    goal's object pixels read in both images, of the goal's height there minus the grasp image's
    where the fit sends it back. The held object's TCP goes that much higher (or lower) from its
    grasp to where it rests in the goal: what a guarded place expects (``PickPlaceEnv(place_search=)``)."""
    use = template["inside"] & (template["weights"] > 0)
    if not bool(use.any()):
        return math.nan
    sampled = geo.sample_points(grasp, back[use].view(1, 1, -1, 2).float(), pixel_size, "bilinear")[0, :, 0]  # (2, n)
    read = sampled[1] > 0.5
    if not bool(read.any()):
        return math.nan
    return float((template["goal"][use][read] - sampled[0][read].double()).median())
