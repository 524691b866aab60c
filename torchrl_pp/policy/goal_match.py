"""Where the goal's object lies in the grasp bin: its template from the goal, matched in the grasp image.

The goal minus the place-bin image before the action gives the heights of the object the goal
adds (:func:`goal_template`); matching them over rotations in the grasp image
(:func:`match_map`, ``cv2.matchTemplate``) scores every pixel as that object's centre. Two uses:

* the paper's **template-matching baseline** for selection (§IV-D; :func:`match_template`, the best
  match of the whole template, the object and the empty floor around it, as the paper describes);
* a **goal prior** for the nets' grasps (ours; ``PickPlacePolicy(goal_prior=...)``): the best few
  matches of the object's own pixels only (``masked=True``), where the neighbours that touch it in a
  pile do not count against it (:func:`goal_matches`). On the suite's 50 clutter insertion scenes (25
  objects), the object nearest the best masked match on the cameras' fine pictures was of the goal's
  type in 80 % (24 % unmasked, 66 % masked on the nets' 3.125 mm images).

Pure NumPy / OpenCV on heightmaps: no simulator.

Examples:
    >>> import numpy as np
    >>> before = np.zeros((110, 110), np.float32)
    >>> goal = before.copy(); goal[50:60, 50:70] = 0.03
    >>> tmpl = goal_template(before, goal)
    >>> grasp = np.zeros((110, 110), np.float32); grasp[20:30, 70:90] = 0.03
    >>> r, c, _, _ = match_template(grasp, tmpl)
    >>> abs(r - 24.5) <= 1 and abs(c - 79.5) <= 1
    True
    >>> grasp[30:40, 70:90] = 0.05  # a taller neighbour touching it, and a lower lookalike on the floor
    >>> grasp[80:90, 20:40] = 0.025
    >>> match_template(grasp, tmpl)[:2]  # the whole template: the floor around it counts
    (84.0, 29.0)
    >>> [(round(x, 3), round(y, 3)) for x, y, _ in goal_matches(grasp, before, goal, count=1, pixel_size=0.003125)]
    [(0.077, 0.095)]
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from torchrl_pp import geometry as geo

if TYPE_CHECKING:
    import torch

__all__ = ["goal_template", "match_map", "match_template", "goal_matches"]


def _height(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    return a[0] if a.ndim == 3 else a


def goal_template(before: np.ndarray | torch.Tensor, goal: np.ndarray | torch.Tensor, *, threshold: float = 0.003,
                  pad: int = 2) -> np.ndarray | None:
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


def match_map(image: np.ndarray | torch.Tensor, template: np.ndarray, *, angles: int = 36,
              masked: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Every pixel of ``image`` scored as the centre of ``template`` at its best rotation.

    Args:
        image: grasp-bin heightmap ``(H, W)`` or ``(C, H, W)``.
        template: from :func:`goal_template`.
        angles: rotations tried over 360 degrees.
        masked: compare the template's object pixels only (its nonzero ones), not the floor around it.

    Returns:
        ``(score, angle)``, each ``(H, W)``: the mean squared height difference at the best rotation
        (lower is better; ``inf`` where the template does not fit inside the image) and that
        rotation (rad).
    """
    import cv2

    img = _height(image)
    t = np.asarray(template, np.float32)
    h = t.shape[0]
    c = (h - 1) / 2
    mask = (t > 0).astype(np.float32)
    norm = float(mask.sum() if masked else t.size)
    best = angle = None
    for k in range(angles):
        rot = cv2.getRotationMatrix2D((c, c), 360.0 * k / angles, 1.0)
        rt = cv2.warpAffine(t, rot, (h, h), flags=cv2.INTER_LINEAR, borderValue=0)
        if masked:
            rm = cv2.warpAffine(mask, rot, (h, h), flags=cv2.INTER_NEAREST, borderValue=0)
            res = cv2.matchTemplate(img, rt, cv2.TM_SQDIFF, mask=rm)
        else:
            res = cv2.matchTemplate(img, rt, cv2.TM_SQDIFF)
        if best is None:
            best, angle = res, np.zeros_like(res)
        else:
            better = res < best
            best, angle = np.where(better, res, best), np.where(better, math.radians(360.0 * k / angles), angle)
    score = np.full(img.shape, np.inf, np.float32)
    rot_angle = np.zeros(img.shape, np.float32)
    o = int(c)  # the template's centre pixel: result (i, j) is the template centred at (i + o, j + o)
    score[o:o + best.shape[0], o:o + best.shape[1]] = best / norm
    rot_angle[o:o + best.shape[0], o:o + best.shape[1]] = angle
    return score, rot_angle


def match_template(image: np.ndarray | torch.Tensor, template: np.ndarray, *,
                   angles: int = 36) -> tuple[float, float, float, float]:
    """Best match of ``template`` in a heightmap over ``angles`` rotations (``cv2.matchTemplate``, squared difference).

    Args:
        image: grasp-bin heightmap ``(H, W)`` or ``(C, H, W)``.
        template: from :func:`goal_template`.
        angles: rotations tried over 360 degrees.

    Returns:
        ``(row, col, angle_rad, score)``: the template centre's pixel in ``image``, its rotation,
        and the mean squared height difference there (lower is better).
    """
    score, angle = match_map(image, template, angles=angles)
    r, c = divmod(int(np.argmin(score)), score.shape[1])
    return float(r), float(c), float(angle[r, c]), float(score[r, c])


def goal_matches(grasp_image: np.ndarray | torch.Tensor, place_image: np.ndarray | torch.Tensor,
                 goal_image: np.ndarray | torch.Tensor, *, count: int = 3, spacing: float = 0.02,
                 pixel_size: float = geo.PIXEL_SIZE, angles: int = 36,
                 masked: bool = True) -> list[tuple[float, float, float]]:
    """The best ``count`` places of the goal's object in the grasp image, each at least ``spacing`` from the others.

    The goal's object pixels only are matched (``masked``), at their heights: an object of another
    height or outline scores worse, whatever lies around it.

    Args:
        grasp_image, place_image, goal_image: heightmaps ``(H, W)`` or ``(C, H, W)`` of one pixel size.
        count: matches returned.
        spacing: metres between two matches (about an object's radius).
        pixel_size: metres per pixel of the images.
        angles: rotations tried.
        masked: ``False``: the whole template, the floor around the object too, as the paper's
            baseline matches it (for comparison; ``scripts/diagnostics/goal_match_accuracy.py``).

    Returns:
        ``[(x, y, score), ...]`` in the bin frame (m), best first; ``[]`` where the goal adds nothing.
    """
    tmpl = goal_template(place_image, goal_image)
    if tmpl is None:
        return []
    score, _ = match_map(grasp_image, tmpl, angles=angles, masked=masked)
    size = score.shape[1]
    rr, cc = np.mgrid[:score.shape[0], :size]
    out = []
    for _ in range(int(count)):
        r, c = divmod(int(np.argmin(score)), size)
        if not np.isfinite(score[r, c]):
            break
        x, y = geo.pixel_to_metric(r, c, size=size, pixel_size=pixel_size)
        out.append((float(x), float(y), float(score[r, c])))
        score[(rr - r) ** 2 + (cc - c) ** 2 < (spacing / pixel_size) ** 2] = np.inf
    return out
