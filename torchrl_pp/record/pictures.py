"""Pictures of an inference: the paper's Fig. 6 heatmaps and the chosen grasp and place.

Every function returns a ``uint8`` ``H x W x 3`` RGB array (what ``wandb.Image`` or a
TensorBoard ``add_image(..., dataformats="HWC")`` take); :func:`save_png` writes one.

* :func:`rotation_averaged_map`: a ``psi`` or ``xi_p`` map (one per rotation, in the
  rotated frames) resampled into the bin image's pixels and averaged over rotations, as
  the paper's Fig. 6 does (max over primitives for ``psi``), over safe cells only.
* :func:`heatmap_picture`: that map as a blue-to-red heatmap over the depth image, with the
  sampled proposals as white dots.
* :func:`draw_gripper`: the jaws of a pose as two short lines at ``theta``.
* :func:`inference_picture`: grasp heatmap | place heatmap | goal, with the chosen actions,
  from a :class:`~torchrl_pp.policy.inference.PickPlacePolicy` run with ``keep_maps=True``.

Examples:
    >>> import torch
    >>> from torchrl_pp.nets import PickPlaceNets, NetConfig
    >>> from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions
    >>> policy = PickPlacePolicy(PickPlaceNets(NetConfig(width=0.25)), options=PolicyOptions(rotations=3, num_proposals=5),
    ...                          keep_maps=True)
    >>> imgs = [torch.rand(1, 110, 110) * 0.02 for _ in range(3)]
    >>> plan = policy.plan(*imgs)
    >>> pic = inference_picture(plan, *imgs, policy=policy)
    >>> pic.dtype, pic.shape[-1]
    (dtype('uint8'), 3)
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from torchrl_pp import geometry as geo

if TYPE_CHECKING:
    from pathlib import Path

    from torchrl_pp.policy.inference import PickPlacePolicy

__all__ = ["rotation_averaged_map", "depth_to_rgb", "heatmap_picture", "draw_gripper", "draw_poses",
           "inference_picture", "save_png"]


def rotation_averaged_map(logits: torch.Tensor, angles: torch.Tensor, *, stride: int, size: int = geo.CANVAS,
                          pixel_size: float = geo.PIXEL_SIZE, window: int = geo.WINDOW) -> torch.Tensor:
    """Average ``sigmoid(logits)`` over rotations in the bin image's pixel frame.

    Args:
        logits: ``(A, h, w)`` or ``(A, P, h, w)`` (max over primitives), ``-inf`` = unsafe.
        angles: ``(A,)`` rotations the maps were computed at.
        stride: map stride in pixels (2 grasp, 1 place).
        size: image side in pixels.

    Returns:
        ``(size, size)`` float map in ``[0, 1]``: pixel ``(r, c)`` is the mean, over the
        rotations in which it is a safe cell, of the map value at the cell whose window is
        centred there (bilinear); NaN where no rotation has a safe cell.

    Examples:
        >>> import torch
        >>> m = rotation_averaged_map(torch.zeros(3, 79, 79), torch.zeros(3), stride=1)
        >>> m.shape, round(float(m[55, 55]), 3)
        (torch.Size([110, 110]), 0.5)
    """
    lg = logits.float().amax(1) if logits.dim() == 4 else logits.float()  # best primitive
    p = torch.sigmoid(lg)
    valid = (lg > -math.inf).float()
    A, h, w = p.shape
    r, c = torch.meshgrid(torch.arange(size).float(), torch.arange(size).float(), indexing="ij")
    x, y = geo.pixel_to_metric(r, c, size=size, pixel_size=pixel_size)
    num, den = torch.zeros(size, size), torch.zeros(size, size)
    for a in range(A):
        pose = torch.stack([x, y, angles[a].expand_as(x)], -1)
        cell = geo.pose_to_cell(pose, stride=stride, window=window, size=size, pixel_size=pixel_size)
        # grid_sample's align_corners=True: -1/+1 are the first/last cell centres
        grid = torch.stack([cell[..., 1] / (w - 1) * 2 - 1, cell[..., 0] / (h - 1) * 2 - 1], -1)[None]
        both = torch.stack([p[a] * valid[a], valid[a]])[:, None]
        s = F.grid_sample(both, grid.expand(2, -1, -1, -1), mode="bilinear", padding_mode="zeros",
                          align_corners=True)[:, 0]
        num += s[0]
        den += s[1]
    # mean over the rotations in which the pixel is a safe cell; NaN where it never is
    return torch.where(den > 1e-3, num / den.clamp_min(1e-3), torch.full_like(num, math.nan))


def depth_to_rgb(image: torch.Tensor, *, max_height: float | None = None) -> np.ndarray:
    """Channel 0 of a ``(C, H, W)`` heightmap as grey RGB (RGBD: the colour channels)."""
    img = image.detach().float().cpu()
    if img.shape[0] >= 4:  # RGBD: show the colour
        rgb = img[1:4].clamp(0, 1).permute(1, 2, 0).numpy()
        return (rgb * 255).astype(np.uint8)
    d = img[0]
    top = float(d.max()) if max_height is None else max_height
    g = (d / max(top, 1e-6)).clamp(0, 1).numpy()
    g = (40 + 215 * g).astype(np.uint8)
    return np.repeat(g[..., None], 3, -1)


def _colormap(values: np.ndarray) -> np.ndarray:
    """[0, 1] -> RGB uint8, low blue to high red (the paper's Fig. 6)."""
    v = (np.clip(values, 0, 1) * 255).astype(np.uint8)
    bgr = cv2.applyColorMap(v, cv2.COLORMAP_JET)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _to_px(x, y, size, pixel_size, scale):
    r, c = geo.metric_to_pixel(torch.as_tensor(x), torch.as_tensor(y), size=size, pixel_size=pixel_size)
    return int(round((float(c) + 0.5) * scale - 0.5)), int(round((float(r) + 0.5) * scale - 0.5))


def heatmap_picture(image: torch.Tensor, heat: torch.Tensor, *, proposals: torch.Tensor | None = None,
                    pixel_size: float = geo.PIXEL_SIZE, scale: int = 4, alpha: float = 0.55,
                    normalize: bool = True) -> np.ndarray:
    """A heatmap over the depth image, proposals as white dots.

    Args:
        image: ``(C, H, W)`` heightmap.
        heat: ``(H, W)`` map (e.g. :func:`rotation_averaged_map`).
        proposals: ``(n, >=2)`` proposal poses ``x, y, ...`` in metres.
        scale: upscaling of the picture (nearest for the image, so pixels stay visible).
        alpha: heatmap opacity.
        normalize: stretch ``heat`` to ``[0, 1]`` (untrained maps are nearly flat).
    """
    size = image.shape[-1]
    h = heat.detach().float().cpu().numpy()
    ok = np.isfinite(h)
    h = np.where(ok, h, 0.0)
    if normalize and ok.any():
        lo, hi = h[ok].min(), h[ok].max()
        h = (h - lo) / max(hi - lo, 1e-9)
    base = depth_to_rgb(image).astype(np.float32)
    a = np.where(ok, alpha, 0.0)[..., None]  # no overlay where no cell is safe
    pic = (1 - a) * base + a * _colormap(h).astype(np.float32)
    pic = cv2.resize(pic.astype(np.uint8), (size * scale, size * scale), interpolation=cv2.INTER_NEAREST)
    if proposals is not None:
        for p in proposals.tolist():
            cv2.circle(pic, _to_px(p[0], p[1], size, pixel_size, scale), max(1, scale // 2), (255, 255, 255), -1)
    return pic


def draw_gripper(picture: np.ndarray, pose: Sequence[float] | torch.Tensor, *, opening: float, size: int = geo.CANVAS,
                 pixel_size: float = geo.PIXEL_SIZE, jaw_length: float = 0.02,
                 color: Sequence[int] = (255, 255, 255), thickness: int = 2) -> np.ndarray:
    """Draw the two jaws of ``pose`` (``x, y, [z,] theta``) as lines across the closing
    direction at ``±opening/2``, joined by a thin line, on a picture of a ``size`` image
    upscaled by ``picture.shape[0] / size``. Draws in place and returns the picture."""
    pose = [float(v) for v in (pose.tolist() if torch.is_tensor(pose) else pose)]
    x, y, th = pose[0], pose[1], pose[-1]
    scale = picture.shape[0] / size
    ex = (math.cos(th), math.sin(th))   # gripper x: closing direction
    ey = (-math.sin(th), math.cos(th))  # gripper y: along the jaws
    ends = []
    for s in (-1, 1):
        cx, cy = x + s * opening / 2 * ex[0], y + s * opening / 2 * ex[1]
        a = _to_px(cx - jaw_length / 2 * ey[0], cy - jaw_length / 2 * ey[1], size, pixel_size, scale)
        b = _to_px(cx + jaw_length / 2 * ey[0], cy + jaw_length / 2 * ey[1], size, pixel_size, scale)
        cv2.line(picture, a, b, tuple(int(v) for v in color), thickness, cv2.LINE_AA)
        ends.append(_to_px(cx, cy, size, pixel_size, scale))
    cv2.line(picture, ends[0], ends[1], tuple(int(v) for v in color), 1, cv2.LINE_AA)
    cv2.circle(picture, _to_px(x, y, size, pixel_size, scale), max(2, thickness), tuple(int(v) for v in color), -1)
    return picture


def draw_poses(image: torch.Tensor, poses: Sequence[Sequence[float] | torch.Tensor] | torch.Tensor, *,
               openings: Sequence[float], scale: int = 4, colors: Sequence[Sequence[int]] | None = None,
               pixel_size: float = geo.PIXEL_SIZE) -> np.ndarray:
    """The depth image with grippers drawn at ``poses`` (one opening per pose)."""
    size = image.shape[-1]
    pic = cv2.resize(depth_to_rgb(image), (size * scale, size * scale), interpolation=cv2.INTER_NEAREST)
    colors = colors or [(0, 255, 0)] * len(poses)
    for p, o, col in zip(poses, openings, colors):
        draw_gripper(pic, p, opening=o, size=size, pixel_size=pixel_size, color=col)
    return pic


def _label(pic: np.ndarray, text: str) -> np.ndarray:
    cv2.putText(pic, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return pic


def inference_picture(plan: dict, grasp_image: torch.Tensor, place_image: torch.Tensor,
                      goal_image: torch.Tensor, *, policy: PickPlacePolicy, scale: int = 4) -> np.ndarray:
    """Grasp heatmap | place heatmap | goal, proposals dotted, chosen grasp and place drawn (and, with the
    policy's ``goal_prior``, its disc around the goal's object's match, cyan).

    Args:
        plan: :meth:`PickPlacePolicy.plan`'s dict from a policy with ``keep_maps=True``
            (or ``policy.last[i]`` after a TensorDict call).
        grasp_image, place_image, goal_image: the ``(C, H, W)`` images planned on.
        policy: the policy (angles, strides, openings, pixel size).
    """
    size = grasp_image.shape[-1]
    ps = policy.pixel_size
    prim = int(plan["grasp_primitive"])
    if "grasp_logits" in plan:
        gheat = rotation_averaged_map(plan["grasp_logits"], plan["angles"], stride=policy.nets.grasp.stride,
                                      size=size, pixel_size=ps)
        pheat = rotation_averaged_map(plan["place_logits"], plan["place_angles"], stride=1, size=size, pixel_size=ps)
        g = heatmap_picture(grasp_image, gheat, proposals=plan["grasp_proposal_poses"], pixel_size=ps, scale=scale)
        p = heatmap_picture(place_image, pheat, proposals=plan["place_proposal_poses"], pixel_size=ps, scale=scale)
    else:  # random exploration: no maps
        g = draw_poses(grasp_image, [], openings=[], scale=scale)
        p = draw_poses(place_image, [], openings=[], scale=scale)
    draw_gripper(g, plan["grasp_pose"], opening=policy.openings[prim], size=size, pixel_size=ps, color=(0, 255, 0))
    match = plan.get("goal_match")
    if match is not None and bool(torch.isfinite(match).all()):  # goal_prior: the disc the grasps were kept in
        r, c = geo.metric_to_pixel(float(match[0]), float(match[1]), size=size, pixel_size=ps)
        cv2.circle(g, (int(round((c + 0.5) * scale)), int(round((r + 0.5) * scale))),
                   int(round(policy.goal_prior / ps * scale)), (0, 255, 255), 2)
    draw_gripper(p, plan["place_pose"], opening=policy.openings[prim], size=size, pixel_size=ps, color=(255, 0, 255))
    goal = draw_poses(goal_image, [plan["place_pose"]], openings=[policy.openings[prim]], scale=scale,
                      colors=[(255, 0, 255)], pixel_size=ps)
    _label(g, f"grasp psi={float(plan['psi'][0]):.2f} prim={prim}")
    _label(p, f"place xi_p={float(plan['xi_p'][0]):.2f} xi={float(plan['xi'][0]):.2f}")
    _label(goal, f"goal score={float(plan['score'][0]):.2f}")
    sep = np.full((g.shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([g, sep, p, sep, goal], 1)


def save_png(path: Path | str, picture: np.ndarray) -> str:
    """Write an RGB ``uint8`` picture as PNG (cv2 writes BGR); returns the path."""
    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(picture), cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return str(path)


def before_goal_result(before, goal, result, *, scale: int = 3):
    """A place-before | goal | result strip (RGB uint8), the paper's Fig. 2 layout."""
    import numpy as np

    top = float(max(goal[0].max(), result[0].max(), before[0].max(), 0.01))
    panels = []
    for name, img in (("place before", before), ("goal", goal), ("result", result)):
        pic = depth_to_rgb(img, max_height=top)
        pic = np.ascontiguousarray(np.kron(pic, np.ones((scale, scale, 1), np.uint8)))
        panels.append(_label(pic, name))
        panels.append(np.full((pic.shape[0], 4, 3), 255, np.uint8))
    return np.concatenate(panels[:-1], 1)
