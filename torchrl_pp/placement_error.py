"""Placement error from images, as the paper measured it (§IV-B), automated with OpenCV.

The paper found "the 2D transformation bringing s'_goal and s'_{t+1; place} in alignment"
by hand. Here: the placed object is what the goal (resp. the result) adds to the place-bin
image before the action; its height difference images are aligned by a Euclidean ECC
(``cv2.findTransformECC``) started from the centroid offset and a set of initial angles
(the template turned by each one), keeping the best correlation. The transform's rotation
is the rotational error; the displacement of the object's centroid is the translational
error. The rotation is taken modulo the object's symmetry when it is given (a person
measuring by hand knows it), else equally good fits go to the smallest angle.

Works on any heightmaps (simulated or recorded); no simulator needed.

Examples:
    >>> import numpy as np
    >>> before = np.zeros((110, 110), np.float32)
    >>> goal = before.copy(); goal[40:52, 40:70] = 0.02
    >>> result = before.copy(); result[42:54, 40:70] = 0.02   # 2 px = 6.25 mm lower in the image
    >>> mm, deg = image_placement_error(before, goal, result)
    >>> round(mm, 2), round(deg, 1)
    (6.25, 0.0)
"""
from __future__ import annotations

import math

import numpy as np

from torchrl_pp import geometry as geo


def object_mask(diff: np.ndarray, threshold: float, *, near: tuple[float, float] | None = None) -> np.ndarray:
    """``(H, W)`` bool: the connected part of ``diff > threshold`` that is the object.

    The largest part (noise and shadows make small specks), or with ``near = (row, col)`` the
    part with a pixel nearest that point (a goal that adds several objects: the one planned for).
    """
    import cv2

    mask = (diff > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return mask.astype(bool)
    if near is None:
        pick = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    else:
        rows, cols = np.nonzero(labels)
        k = int(np.argmin(np.hypot(rows - near[0], cols - near[1])))
        pick = int(labels[rows[k], cols[k]])
    return labels == pick


def image_placement_error(before, goal, result, *, pixel_size: float = geo.PIXEL_SIZE,
                          threshold: float = 0.003, angles: int = 12, symmetry: int | None = None) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) between the object in ``goal`` and in ``result``.

    Args:
        before: place-bin heightmap before the action, ``(H, W)`` or ``(C, H, W)`` metres.
        goal: the demonstrated goal heightmap of the same bin.
        result: the heightmap after the action.
        pixel_size: metres per pixel.
        threshold: height (m) an object must add to count as placed.
        angles: initial angles tried for the ECC alignment (over 360 degrees).
        symmetry: the object's rotational symmetry order when known (as a person measuring by
            hand knows it; 0: round): the angle is then taken modulo ``360 / symmetry``, as the
            ground truth is. ``None``: equally good fits go to the smallest angle, which depth
            noise can defeat on symmetric shapes.

    Returns:
        ``(mm, deg)``; ``(nan, nan)`` when either image shows no added object or the
        alignment fails.
    """
    import cv2

    def h(a):
        a = np.asarray(a, dtype=np.float32)
        return a[0] if a.ndim == 3 else a

    before, goal, result = h(before), h(goal), h(result)
    dg = np.clip(goal - before, 0, None)
    dr = np.clip(result - before, 0, None)
    mg, mr = object_mask(dg, threshold), object_mask(dr, threshold)
    if mg.sum() < 4 or mr.sum() < 4:
        return float("nan"), float("nan")
    dg = np.where(mg, dg, 0).astype(np.float32)
    dr = np.where(mr, dr, 0).astype(np.float32)
    cg = np.argwhere(mg).mean(0)[::-1]  # (x=col, y=row)
    cr = np.argwhere(mr).mean(0)[::-1]
    # warp maps template (goal) coordinates to input (result) coordinates: x_r = R x_g + t.
    # OpenCV's Euclidean ECC cannot leave |angle| < 90 deg (it fails to converge from a start
    # beyond that: measured, a screw turned by 180 deg came out as 0 deg), so each start angle
    # turns the template itself about its centroid and the ECC refines from a pure shift.
    fits = []  # (correlation, rotation)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-6)
    for k in range(angles):
        a = 2 * math.pi * k / angles
        Ra = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], np.float32)
        turn = np.hstack([Ra, (cg - Ra @ cg)[:, None]]).astype(np.float32)  # x' = Ra (x - cg) + cg
        template = cv2.warpAffine(dg, turn, dg.shape[::-1], flags=cv2.INTER_LINEAR)
        warp = np.hstack([np.eye(2), (cr - cg)[:, None]]).astype(np.float32)
        try:
            cc, warp = cv2.findTransformECC(template, dr, warp, cv2.MOTION_EUCLIDEAN, criteria, None, 3)
        except cv2.error:
            continue
        fits.append((float(cc), warp[:, :2] @ Ra))  # goal -> result rotation: the refinement after the turn
    if not fits:
        return float("nan"), float("nan")
    # a symmetric shape fits equally well at each equivalent angle: take the smallest of those
    best_cc = max(cc for cc, _ in fits)
    R = min((R for cc, R in fits if cc >= best_cc - 1e-3), key=lambda R: abs(math.atan2(R[1, 0], R[0, 0])))
    # A rigid motion moves the object's centroid exactly: the centroid offset is the
    # translation error, free of the ECC's sub-pixel drift on rasterised edges.
    mm = float(np.linalg.norm(cr - cg)) * pixel_size * 1000
    angle = math.atan2(R[1, 0], R[0, 0])
    deg = math.degrees(abs(angle) if symmetry is None else geo.rotation_error(angle, 0.0, symmetry=symmetry))
    return mm, deg
