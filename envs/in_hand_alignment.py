"""The place refined from a look at the held object (ours: the paper's cell has no such camera).

Whatever the plan assumed about where the object sits between the jaws, the object moves as they
close: measured on the shipped model, a T-block turns 16 deg in the hand on average (up to 63), a
semicircle slides up to 6 mm along the jaws, and the place alignment
(:mod:`torchrl_pp.policy.place_alignment`), which reads the heights before the grasp, cannot know. Once
the object is lifted, a depth camera under the hand (``PickPlaceEnv(in_hand_look=True)``: the
picture of :data:`~torchrl_pp.geometry.IN_HAND_PLANE`, in the hand frame) sees it alone, as it
is held. This module lays that silhouette onto the object the goal adds (``goal - place``, the
part nearest the planned place, and a ring around it that must stay empty), over every turn about
the held object's centre and within 7.5 mm of where that centre would go, coarse to fine as the
place alignment's search (the same code), and returns the TCP pose that carries the held
silhouette there. Pixels the fingers hide (known from the jaws' width) carry no weight, nor does the
goal's rim where it adds less than a third of the threshold's height (a wedge's thin end: the
outline the look sees, too low for the goal's mask).

The silhouette is all the picture tells (a look from below sees the underside): it fixes where the
object is in the hand, not which way up. Of fits a noise apart (a wedge's two ends look alike from
below, a cylinder's every turn) the one nearest the plan's turn wins: the search adds 2 % of the
pixels per radian away from it, while an object turned in the jaws (a T-block's 60 deg) differs on
a fifth of its pixels and more. A fit whose silhouettes still differ on more than ``max_mismatch``
of the template's pixels keeps the plan (another type, or an object lying on a side), as does an
underside that tilts more than ``max_tilt_deg`` (an object hanging in the jaws turns back flat as
it is set down, where the plan expects it).

Undersides alike (a triangular prism lying on its side has a cube's square underside; a hexagon's is
nearly a cylinder's disc) are told apart by height: :func:`held_height` reads the held object's top
from the grasp image, over the silhouette carried back to where the jaws closed, above the
underside the look sees, for a cell that sets back another object than the goal's
(``PickPlaceEnv(reject_height=...)``).

Measured on the shipped model with the place alignment and its grasp verification:
trained clutter 2.38 mm / 4.0 deg over 79 placements against 3.07 mm / 6.7 deg without the look,
unknown objects in isolation 3.63 mm / 3.8 deg over 54 against 4.38 mm / 10.2 deg, trained
isolation 1.50 mm / 2.1 deg over 135 against 1.53 mm / 3.2 deg; the peg board's insertion does not move.

It works on recorded pictures too (a real cell's upward-looking camera at a station between the
bins), at any resolution, the in-hand picture at the goal's ``pixel_size``.

Examples:
    >>> import math, torch
    >>> from torchrl_pp import geometry as geo
    >>> size = round(geo.IN_HAND_SPAN / (geo.PIXEL_SIZE / 3))                  # 132 px at 1.04 mm
    >>> look = torch.zeros(1, size, size); look[0, 48:84, 58:74] = 0.06       # a 17 x 37 mm bar between the jaws
    >>> goal = torch.zeros(1, 330, 330); goal[0, 150:186, 170:186] = 0.02     # the goal: that bar in the place bin
    >>> place = torch.zeros(1, 330, 330)
    >>> plan = torch.tensor([0.020, -0.001, 0.02, 0.05])                     # 6.8 mm and 2.9 deg off
    >>> pose, info = refine_place_in_hand(look, goal, place, plan, jaw_width=0.017, pixel_size=geo.PIXEL_SIZE / 3)
    >>> [round(1000 * float(v), 1) for v in pose[:2]], round(math.degrees(float(pose[3])), 1), info["aligned"]
    ([13.5, -3.1], 0.1, True)

    The bar lies 13.5 mm right of the place bin's centre and 3.1 mm below it in the goal, centred
    on the TCP in the hand: the TCP goes there, unturned (to the search's 0.25 deg and mm).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from torchrl_pp import geometry as geo
from torchrl_pp.silhouette import carried_pose, goal_template, search_fit, valid_pixels

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["refine_place_in_hand", "held_height", "fingers_mask"]

# m: the heights the silhouettes are compared at (the cost's clip): a cost of SEEN is every pixel wrong
_SEEN = 0.01
# cost (m) per radian of turn away from the plan's: 2 % of the pixels, so that of two fits a noise
# apart (a wedge's two ends look alike from below) the plan's turn wins, while an object turned in
# the jaws (a T-block's 60 deg: a fifth of its pixels and more) is turned back
_TURN_PRIOR = 0.02 * _SEEN


def fingers_mask(size: int, *, jaw_width: float, pixel_size: float, margin: int = 1) -> torch.Tensor:
    """``(size, size)`` bool: the in-hand picture's pixels the fingers' pads cover (and ``margin``
    pixels around them), the jaws ``jaw_width`` apart along the hand's x axis."""
    rows = torch.arange(size, dtype=torch.float64)
    x, y = geo.pixel_to_metric(rows[:, None], rows[None, :], size=size, pixel_size=pixel_size)
    pad = margin * pixel_size
    inner, outer = jaw_width / 2 - pad, jaw_width / 2 + geo.FINGER_THICKNESS + pad
    return (x.abs() >= inner) & (x.abs() <= outer) & (y.abs() <= geo.FINGER_WIDTH / 2 + pad)


def _underside(look: torch.Tensor, *, jaw_width: float, seen_below: float, pixel_size: float):
    """The in-hand picture's pixels that read a depth and are not the fingers' (``valid``), those of
    them that are the held object's (``seen``), and its underside's ``core``: off its rim (edge
    pixels mix depths) and 3 pixels off the pads."""
    size = look.shape[-1]
    valid = valid_pixels(look) & ~fingers_mask(size, jaw_width=jaw_width, pixel_size=pixel_size)
    seen = (look > seen_below) & valid
    core = seen & ~fingers_mask(size, jaw_width=jaw_width, pixel_size=pixel_size, margin=3)
    core = torch.from_numpy(cv2.erode(core.numpy().astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool))
    return valid, seen, core


def _underside_tilt(x: torch.Tensor, y: torch.Tensor, depth: torch.Tensor) -> float:
    """Degrees the plane fitted (least squares) to the underside's depths at ``(x, y)`` tilts from level."""
    if len(x) < 3:
        return 0.0
    a = torch.stack([x, y, torch.ones_like(x)], -1)
    gx, gy, _ = torch.linalg.lstsq(a, depth[:, None]).solution[:, 0].tolist()
    return math.degrees(math.atan(math.hypot(gx, gy)))


def refine_place_in_hand(in_hand_image: torch.Tensor, goal_image: torch.Tensor, place_image: torch.Tensor,
                         place_pose: torch.Tensor, *, jaw_width: float, turn_deg: float = 180.0,
                         threshold: float = 0.003, ring: int = 2, max_gap: float = 0.015, max_mismatch: float = 0.2,
                         seen_below: float = 0.01, max_tilt_deg: float = 8.0,
                         pixel_size: float = geo.PIXEL_SIZE) -> tuple[torch.Tensor, dict]:
    """The place pose that lays the held object's silhouette onto the goal's, searched near ``place_pose``.

    Args:
        in_hand_image: ``(1, h, w)`` the in-hand picture (:data:`~torchrl_pp.geometry.IN_HAND_PLANE`),
            at ``pixel_size``, centred on the TCP.
        goal_image, place_image: ``(C, H, W)`` heightmaps of the place bin (channel 0, metres) at ``pixel_size``.
        place_pose: the planned place ``(x, y, z, theta)`` in the place bin's frame.
        jaw_width: the jaws' width now (m): the fingers' pixels carry no weight.
        turn_deg: the search's half width in turn about the plan's (180, the default: every turn; of
            fits alike, the one nearest the plan's turn wins).
        threshold: height (m) the goal must add to a pixel for it to be the object's.
        ring: pixels around the goal's object that must stay empty.
        max_gap: the plan is kept when the goal adds nothing within this distance (m) of its place point.
        max_mismatch: the plan is kept when the best fit's silhouettes still differ on more than this
            share of the template's pixels.
        seen_below: an in-hand pixel is the object's where it reads deeper than this (m) below the
            picture's plane (the palm's underside reads about 0).
        max_tilt_deg: the plan is kept when the underside the look sees tilts more than this (a
            plane fitted to its depths): an object held off its centre of mass hangs turned about the
            jaws' axis, its silhouette is foreshortened, and it turns back flat as it is set down,
            where the plan, made from the heights before the grasp, expects it.
        pixel_size: metres per pixel of all three pictures.

    Returns:
        ``(pose, info)``: the refined place pose ``(4,)`` (its ``z`` is the plan's) and a dict with
        ``aligned`` (False: the plan is returned), ``mismatch`` and ``plan_mismatch`` (the share of
        the template's pixels that differ, after and at the plan), ``turn_deg`` and ``shift_mm``,
        ``tilt_deg`` (the underside's tilt), ``goal_height`` (m: the goal's object's median height
        above what the place image shows under it, for :func:`held_height`; NaN without a goal object).
    """
    if in_hand_image.dim() != 3 or in_hand_image.shape[-1] != in_hand_image.shape[-2]:
        raise ValueError(f"in_hand_image must be (1, h, h), got {tuple(in_hand_image.shape)}")
    plan = place_pose.detach().double().cpu()
    xp, yp = float(plan[0]), float(plan[1])
    unchanged = dict(aligned=False, mismatch=math.nan, plan_mismatch=math.nan, turn_deg=0.0, shift_mm=0.0,
                     tilt_deg=math.nan, goal_height=math.nan)
    template = goal_template(goal_image, place_image, (xp, yp), threshold=threshold, ring=ring, max_gap=max_gap,
                              pixel_size=pixel_size)
    if template is None:
        return place_pose.clone(), unchanged
    inside = template["inside"]
    # the goal's object's height above what it stands on, for held_height to be checked against
    unchanged["goal_height"] = float(template["goal"][inside].median() - (template["goal"] - template["added"])[inside].median())
    template["heights"] = _SEEN * inside.double()  # silhouettes, not heights: the look sees the underside
    # the goal's rim where it adds a little (a wedge's thin end, a frustum's foot) is the object's
    # outline as the look sees it, but below the threshold: it is neither inside nor empty
    template["weights"] = template["weights"] * ~(~inside & (template["added"] > threshold / 3))
    look = in_hand_image[0].float().cpu()
    valid, seen, core = _underside(look, jaw_width=jaw_width, seen_below=seen_below, pixel_size=pixel_size)
    if int(seen.sum()) < 4:
        return place_pose.clone(), unchanged
    rows, cols = torch.nonzero(seen, as_tuple=True)
    x, y = geo.pixel_to_metric(rows.double(), cols.double(), size=look.shape[-1], pixel_size=pixel_size)
    # the tilt from the underside's core
    r2, c2 = torch.nonzero(core, as_tuple=True)
    x2, y2 = geo.pixel_to_metric(r2.double(), c2.double(), size=look.shape[-1], pixel_size=pixel_size)
    tilt = _underside_tilt(x2, y2, look[r2, c2].double())
    if tilt > max_tilt_deg:
        return place_pose.clone(), dict(unchanged, tilt_deg=tilt)
    held = torch.stack([_SEEN * seen.float(), valid.float()])[None]
    hand = [0.0, 0.0, 0.0, 0.0]  # the picture's frame is the hand's: the TCP at its centre, unturned
    # every turn is about the held object's centre as the look sees it
    cost, plan_cost, _, turn, shift, pivot = search_fit(held, template, hand, plan, turn_deg=turn_deg,
                                                     pixel_size=pixel_size, pivot=(float(x.mean()), float(y.mean())),
                                                     turn_prior=_TURN_PRIOR)
    if cost > max_mismatch * _SEEN:
        return place_pose.clone(), dict(unchanged, mismatch=cost / _SEEN, plan_mismatch=plan_cost / _SEEN, tilt_deg=tilt)
    tx, ty, theta = carried_pose(hand, template, turn, shift, pivot)
    pose = place_pose.clone()
    pose[0], pose[1], pose[3] = tx, ty, float(geo.wrap_angle(theta))
    return pose, dict(unchanged, aligned=True, mismatch=cost / _SEEN, plan_mismatch=plan_cost / _SEEN, tilt_deg=tilt,
                      turn_deg=math.degrees(geo.wrap_angle(theta - float(plan[3]))),
                      shift_mm=1000 * math.hypot(tx - xp, ty - yp))


def held_height(in_hand_image: torch.Tensor, grasp_image: torch.Tensor, grasp_pose: Sequence[float] | torch.Tensor, *,
                contact_height: float, jaw_width: float, seen_below: float = 0.01,
                pixel_size: float = geo.PIXEL_SIZE) -> float:
    """The held object's height (m): its top before the grasp above its underside as the look sees it.

    A silhouette from below does not tell objects whose undersides are alike (a triangular prism
    lying on its side and a cube, a hexagon and a cylinder); their heights differ. The top is the
    grasp image's median over the look's silhouette carried back to the grasp pose (a median: an
    object that lay partly on the held one does not count); the underside's height at the grasp is
    the TCP's height when the jaws closed less how far below the fingertips the look sees the
    underside's core. Compare it with ``goal_height`` of :func:`refine_place_in_hand` (measured on
    the shipped model's clutter insertion, 20 grasps of the goal's object: within 1.8 mm).

    Args:
        in_hand_image: ``(1, h, w)`` the in-hand picture (:data:`~torchrl_pp.geometry.IN_HAND_PLANE`)
            at ``pixel_size``.
        grasp_image: ``(C, H, W)`` the grasp bin's heightmap before the grasp (channel 0, metres).
        grasp_pose: the grasp ``(x, y, z, theta)`` in the grasp bin's frame (``z`` is not read).
        contact_height: the TCP's height (m, the grasp bin's frame) when the jaws closed.
        jaw_width: the jaws' width now (m): the fingers' pixels are not the object's.
        seen_below: an in-hand pixel is the object's where it reads deeper than this (m).
        pixel_size: metres per pixel of both pictures.

    Returns:
        The height (m), NaN where the look sees fewer than 4 of the object's pixels.

    Examples:
        >>> import torch
        >>> from torchrl_pp import geometry as geo
        >>> ps = geo.PIXEL_SIZE / 3
        >>> size = round(geo.IN_HAND_SPAN / ps)
        >>> look = torch.zeros(1, size, size); look[0, 56:76, 56:76] = 0.06   # a 21 mm square 1 cm below the fingertips
        >>> grasp = torch.zeros(1, 330, 330); grasp[0, 155:175, 155:175] = 0.025  # its top before: 25 mm up, mid-bin
        >>> round(1000 * held_height(look, grasp, (0.0, 0.0, 0.01, 0.0), contact_height=0.01, jaw_width=0.021,
        ...                          pixel_size=ps), 1)
        25.0

    The jaws closed with the TCP 1 cm above the floor and the underside hangs 1 cm below the
    fingertips: it stood on the floor, 25 mm tall.
    """
    look = in_hand_image[0].double().cpu()
    n = look.shape[-1]
    _, seen, core = _underside(look, jaw_width=jaw_width, seen_below=seen_below, pixel_size=pixel_size)
    if int(seen.sum()) < 4:
        return math.nan
    underside = look[core] if int(core.sum()) >= 4 else look[seen]
    bottom = float(contact_height) - (float(underside.median()) - geo.IN_HAND_PLANE)
    rows, cols = torch.nonzero(seen, as_tuple=True)
    x, y = geo.pixel_to_metric(rows.double(), cols.double(), size=n, pixel_size=pixel_size)
    gx, gy, theta = float(grasp_pose[0]), float(grasp_pose[1]), float(grasp_pose[3])
    c, s = math.cos(theta), math.sin(theta)
    size = grasp_image.shape[-1]
    r, q = geo.metric_to_pixel(gx + c * x - s * y, gy + s * x + c * y, size=size, pixel_size=pixel_size)
    r, q = r.round().long().clamp(0, size - 1), q.round().long().clamp(0, size - 1)
    return float(grasp_image[0].double().cpu()[r, q].median()) - bottom
