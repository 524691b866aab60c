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
by :class:`~torchrl_pp.inference.PickPlacePolicy` with ``align_place=True``, which hands it a camera's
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
from torchrl_pp.placement_error import object_mask

__all__ = ["align_place_pose"]

# The search's stages, coarse to fine: (turn step in degrees, shift step in mm, shift steps either
# way); each later stage searches 3 steps of each either way around the best of the one before.
_STAGES = ((3.0, 2.5, 3), (0.75, 0.75, 3), (0.25, 0.25, 3))
# Height cost (m) added per radian of turn away from the plan's: of fits equal within depth noise
# (a symmetric object's equivalent turns) the one nearest the plan wins.
_TURN_PRIOR = 0.0001 / math.pi


def _valid(image: torch.Tensor) -> torch.Tensor:
    """Pixels with a depth reading: the noise model writes invalid ones as exactly 0, while its
    floor reads around 0 with noise; an image where a fifth or more is exactly 0 is noise-free (its
    floor is 0) and every pixel counts."""
    zero = image == 0
    return torch.ones_like(zero) if float(zero.float().mean()) >= 0.2 else ~zero


def _costs(grasp, points, heights, weights, origins, turns, shifts, pixel_size):
    """Mean clipped height difference of every (turn, shift) candidate, ``(A, S)``, and the
    grasp-bin points each sends the template to, ``(A, S, n, 2)``.

    A candidate ``(phi, d)`` is the motion that carries the grasp-bin point ``origins[a]`` (one
    per turn) to the template's centroid plus ``d``, turned by ``phi``; its inverse sends a
    template point ``q`` (given as its offset from the centroid) back to ``origin + R(-phi) (q - d)``.
    """
    c, s = torch.cos(turns)[:, None], torch.sin(turns)[:, None]

    def unturn(v):  # R(-phi) v for every turn: (A, m, 2)
        return torch.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], -1)

    back = origins[:, None, None] + unturn(points)[:, None] - unturn(shifts)[:, :, None]  # (A, S, n, 2)
    A, S, n = back.shape[:3]
    sampled = geo._sample(grasp, back.view(1, A, S * n, 2), pixel_size, "bilinear")[0].view(2, A, S, n)
    ok = sampled[1] * weights
    cost = ((sampled[0] - heights).abs().clamp(max=0.01) * ok).sum(-1) / ok.sum(-1).clamp_min(1e-6)
    return cost, back


def _goal_template(goal_image, place_image, place_xy, *, threshold, ring, max_gap, pixel_size):
    """The goal's object nearest the planned place point and a ring around it, or ``None`` when the
    goal adds nothing within ``max_gap`` of that point.

    Returns a dict with ``points`` ``(n, 2)`` (metres, place bin), ``heights`` (what the goal adds,
    0 in the ring), ``added`` (what it adds, the ring's too), ``goal`` (the goal's heights there), ``weights`` (1 where both images read a depth), ``inside`` (the object's points)
    and ``centroid`` (of those).
    """
    import cv2

    added = (goal_image[0] - place_image[0]).clamp_min(0).double().cpu().numpy()
    row, col = geo.metric_to_pixel(place_xy[0], place_xy[1], size=added.shape[-1], pixel_size=pixel_size)
    mask = object_mask(added, threshold, near=(row, col))
    rows, cols = np.nonzero(mask)
    if len(rows) < 4 or np.hypot(rows - row, cols - col).min() * pixel_size > max_gap:
        return None
    around = cv2.dilate(mask.astype(np.uint8), np.ones((2 * ring + 1, 2 * ring + 1), np.uint8)).astype(bool)
    rr, cc = np.nonzero(around)
    x, y = geo.pixel_to_metric(torch.from_numpy(rr).double(), torch.from_numpy(cc).double(),
                               size=added.shape[-1], pixel_size=pixel_size)
    points = torch.stack([x, y], -1)
    valid = _valid(goal_image[0]) & _valid(place_image[0])
    inside = torch.from_numpy(mask[rr, cc])
    return dict(points=points, heights=torch.from_numpy(np.where(mask, added, 0.0)[rr, cc]),
                added=torch.from_numpy(added[rr, cc]), goal=goal_image[0].double().cpu()[torch.from_numpy(rr), torch.from_numpy(cc)],
                weights=torch.from_numpy(valid.cpu().numpy()[rr, cc]).float(), inside=inside,
                centroid=points[inside].mean(0))


def _search(grasp, template, g, place_pose, *, turn_deg, pixel_size, pivot=None, turn_prior=_TURN_PRIOR):
    """The motion (grasp bin -> place bin) that lays ``grasp`` (``(1, 2, H, W)``: heights and where
    they are valid) best onto ``template`` (:func:`_goal_template`), searched coarse to fine
    (:data:`_STAGES`) within ``turn_deg`` of the plan's turn, ``place_pose`` carrying the grasp ``g``.
    ``pivot``: the grasp-bin point every turn is about (default: the two of the plan, below);
    ``turn_prior``: cost (m) per radian of turn away from the plan's.

    Returns ``(cost, plan_cost, back, turn, shift, pivot)``: the best fit's mean clipped height
    difference and the plan's (m), the grasp-bin points it sends the template to, and the motion:
    it carries the grasp-bin point ``pivot`` to the template's centroid plus ``shift``, turned by ``turn``.
    """
    centroid = template["centroid"]
    xp, yp, tp = float(place_pose[0]), float(place_pose[1]), float(place_pose[3])
    # The hand-frame point the plan carries to the centroid (P^-1 centroid), and the grasp-bin
    # point it is (G P^-1 centroid): the pivot of the search's turns. Nets that misjudge a turn
    # place either the object's centre right (the pivot stays) or the gripper's (the pivot turns
    # about the grasp with the turn): the first stage searches both.
    dx, dy = float(centroid[0]) - xp, float(centroid[1]) - yp
    in_hand = (math.cos(tp) * dx + math.sin(tp) * dy, -math.sin(tp) * dx + math.cos(tp) * dy)
    phi0 = tp - g[3]

    def pivots(turns, turn_with_grasp):
        delta = turns - phi0 if turn_with_grasp else torch.zeros_like(turns)
        hx = torch.cos(delta) * in_hand[0] + torch.sin(delta) * in_hand[1]  # R(-delta) in_hand
        hy = -torch.sin(delta) * in_hand[0] + torch.cos(delta) * in_hand[1]
        return torch.stack([g[0] + math.cos(g[3]) * hx - math.sin(g[3]) * hy,
                            g[1] + math.sin(g[3]) * hx + math.cos(g[3]) * hy], -1).float()

    args = (grasp, (template["points"] - centroid).float(), template["heights"].float(), template["weights"])
    start = torch.tensor([phi0], dtype=torch.float64)
    plan_cost, _ = _costs(*args, pivots(start, False), start.float(), torch.zeros(1, 2), pixel_size)
    best_turn, best_shift, best_pivot = phi0, torch.zeros(2), None
    for i, (turn_step, shift_step, shifts) in enumerate(_STAGES):
        steps = int(turn_deg / turn_step) if i == 0 else 3
        turns = best_turn + torch.arange(-steps, steps + 1, dtype=torch.float64) * math.radians(turn_step)
        if i == 0 and pivot is None:
            origins = torch.cat([pivots(turns, False), pivots(turns, True)])
            turns = torch.cat([turns, turns])
        elif i == 0:
            origins = torch.as_tensor(pivot, dtype=torch.float32).expand(len(turns), 2)
        else:
            origins = best_pivot.expand(len(turns), 2)
        b = torch.arange(-shifts, shifts + 1, dtype=torch.float32) * shift_step / 1000
        grid = best_shift + torch.stack(torch.meshgrid(b, b, indexing="ij"), -1).view(-1, 2)
        cost, back = _costs(*args, origins, turns.float(), grid, pixel_size)
        prior = turn_prior * (turns.float() - phi0).abs()[:, None]
        a, k = divmod(int(torch.argmin(cost + prior)), cost.shape[1])
        best_turn, best_shift, best_pivot = float(turns[a]), grid[k], origins[a]
    return float(cost[a, k]), float(plan_cost[0, 0]), back[a, k], best_turn, best_shift, best_pivot.double()


def _carried(g, template, turn, shift, pivot) -> tuple[float, float, float]:
    """Where the motion of :func:`_search` carries the grasp pose ``g``: ``(x, y, theta)``."""
    ex, ey = g[0] - float(pivot[0]), g[1] - float(pivot[1])
    c = template["centroid"]
    return (float(c[0] + shift[0]) + math.cos(turn) * ex - math.sin(turn) * ey,
            float(c[1] + shift[1]) + math.sin(turn) * ex + math.cos(turn) * ey, turn + g[3])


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
    template = _goal_template(goal_image, place_image, (xp, yp), threshold=threshold, ring=ring, max_gap=max_gap,
                              pixel_size=pixel_size)
    if template is None:
        return place_pose.clone(), unchanged
    grasp = grasp_image[:1].float().cpu()
    grasp = torch.cat([grasp, _valid(grasp).float()])[None]  # heights and where they are valid
    cost, plan_cost, back, phi, shift, pivot = _search(grasp, template, g, plan, turn_deg=turn_deg,
                                                       pixel_size=pixel_size)
    if cost > max_cost:
        return place_pose.clone(), dict(unchanged, cost_mm=1000 * cost, plan_cost_mm=1000 * plan_cost)
    tx, ty, theta = _carried(g, template, phi, shift, pivot)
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
    sampled = geo._sample(grasp, back[use].view(1, 1, -1, 2).float(), pixel_size, "bilinear")[0, :, 0]  # (2, n)
    read = sampled[1] > 0.5
    if not bool(read.any()):
        return math.nan
    return float((template["goal"][use][read] - sampled[0][read].double()).median())
