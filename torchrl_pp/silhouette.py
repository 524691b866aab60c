"""Laying an object's silhouette onto a goal's: the image matching the place alignments share.

Both alignments of ours fit what the grasp (or a look at the held object) shows onto the goal's
object near the planned place: :mod:`torchrl_pp.policy.place_alignment` on the policy side, and the cell's
look under the hand (:mod:`torchrl_pp.envs.in_hand_alignment`). Only heightmaps are read, as a real
cell's cameras give them; this module imports neither side.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

from torchrl_pp import geometry as geo
from torchrl_pp.placement_error import object_mask

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["STAGES", "TURN_PRIOR", "valid_pixels", "fit_costs", "goal_template", "search_fit", "carried_pose"]

# The search's stages, coarse to fine: (turn step in degrees, shift step in mm, shift steps either
# way); each later stage searches 3 steps of each either way around the best of the one before.
STAGES = ((3.0, 2.5, 3), (0.75, 0.75, 3), (0.25, 0.25, 3))
# Height cost (m) added per radian of turn away from the plan's: of fits equal within depth noise
# (a symmetric object's equivalent turns) the one nearest the plan wins.
TURN_PRIOR = 0.0001 / math.pi


def valid_pixels(image: torch.Tensor) -> torch.Tensor:
    """Pixels with a depth reading: the noise model writes invalid ones as exactly 0, while its
    floor reads around 0 with noise; an image where a fifth or more is exactly 0 is noise-free (its
    floor is 0) and every pixel counts."""
    zero = image == 0
    return torch.ones_like(zero) if float(zero.float().mean()) >= 0.2 else ~zero


def fit_costs(grasp: torch.Tensor, points: torch.Tensor, heights: torch.Tensor, weights: torch.Tensor,
              origins: torch.Tensor, turns: torch.Tensor, shifts: torch.Tensor,
              pixel_size: float) -> tuple[torch.Tensor, torch.Tensor]:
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
    sampled = geo.sample_points(grasp, back.view(1, A, S * n, 2), pixel_size, "bilinear")[0].view(2, A, S, n)
    ok = sampled[1] * weights
    cost = ((sampled[0] - heights).abs().clamp(max=0.01) * ok).sum(-1) / ok.sum(-1).clamp_min(1e-6)
    return cost, back


def goal_template(goal_image: torch.Tensor, place_image: torch.Tensor, place_xy: Sequence[float], *, threshold: float,
                  ring: int, max_gap: float, pixel_size: float) -> dict[str, torch.Tensor] | None:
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
    valid = valid_pixels(goal_image[0]) & valid_pixels(place_image[0])
    inside = torch.from_numpy(mask[rr, cc])
    return dict(points=points, heights=torch.from_numpy(np.where(mask, added, 0.0)[rr, cc]),
                added=torch.from_numpy(added[rr, cc]), goal=goal_image[0].double().cpu()[torch.from_numpy(rr), torch.from_numpy(cc)],
                weights=torch.from_numpy(valid.cpu().numpy()[rr, cc]).float(), inside=inside,
                centroid=points[inside].mean(0))


def search_fit(grasp: torch.Tensor, template: dict[str, torch.Tensor], g: Sequence[float],
               place_pose: Sequence[float] | torch.Tensor, *, turn_deg: float, pixel_size: float,
               pivot: Sequence[float] | torch.Tensor | None = None,
               turn_prior: float = TURN_PRIOR) -> tuple[float, float, torch.Tensor, float, torch.Tensor, torch.Tensor]:
    """The motion (grasp bin -> place bin) that lays ``grasp`` (``(1, 2, H, W)``: heights and where
    they are valid) best onto ``template`` (:func:`goal_template`), searched coarse to fine
    (:data:`STAGES`) within ``turn_deg`` of the plan's turn, ``place_pose`` carrying the grasp ``g``.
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
    plan_cost, _ = fit_costs(*args, pivots(start, False), start.float(), torch.zeros(1, 2), pixel_size)
    best_turn, best_shift, best_pivot = phi0, torch.zeros(2), None
    for i, (turn_step, shift_step, shifts) in enumerate(STAGES):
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
        cost, back = fit_costs(*args, origins, turns.float(), grid, pixel_size)
        prior = turn_prior * (turns.float() - phi0).abs()[:, None]
        a, k = divmod(int(torch.argmin(cost + prior)), cost.shape[1])
        best_turn, best_shift, best_pivot = float(turns[a]), grid[k], origins[a]
    return float(cost[a, k]), float(plan_cost[0, 0]), back[a, k], best_turn, best_shift, best_pivot.double()


def carried_pose(g: Sequence[float], template: dict[str, torch.Tensor], turn: float,
                 shift: Sequence[float] | torch.Tensor,
                 pivot: Sequence[float] | torch.Tensor) -> tuple[float, float, float]:
    """Where the motion of :func:`search_fit` carries the grasp pose ``g``: ``(x, y, theta)``."""
    ex, ey = g[0] - float(pivot[0]), g[1] - float(pivot[1])
    c = template["centroid"]
    return (float(c[0] + shift[0]) + math.cos(turn) * ex - math.sin(turn) * ey,
            float(c[1] + shift[1]) + math.sin(turn) * ex + math.cos(turn) * ey, turn + g[3])
