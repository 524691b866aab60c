"""A picture of the cell: both bins' heightmaps, a goal and the result of an oracle action.

Examples:
    >>> # doctest: +SKIP
    >>> from torchrl_pp.envs.demo import render_demo
    >>> render_demo("out", seed=0)
    PosixPath('out/demo.png')
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

__all__ = ["render_demo", "colorize"]


def colorize(height: np.ndarray, *, max_height: float = 0.06, scale: int = 3) -> np.ndarray:
    """Colour-map a ``(H, W)`` heightmap (m) to a BGR uint8 image (0 m dark blue, ``max_height`` yellow)."""
    h = np.clip(height / max_height, 0.0, 1.0)
    img = cv2.applyColorMap((h * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((28, img.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, img], 0)


def render_demo(out_dir: Path | str, *, seed: int = 0, object_set: str = "primitives", num_objects: int = 8,
                actions: int = 3, noise: bool = True) -> Path:
    """Run a few oracle actions and write ``out_dir/demo.png``.

    The panels show, for the last action: the grasp bin and the place bin before it, the goal
    (a demonstrated single-object layout) and the place bin after it (the "result"), with the
    grasp and place poses marked. Heights are colour-mapped from 0 (dark) to 6 cm (yellow).

    Args:
        out_dir: folder to write into (created).
        seed: env seed.
        object_set: object set name or mesh folder.
        num_objects: objects in the grasp bin.
        actions: oracle actions run before the pictured one.
        noise: depth-camera noise model on or off.

    Returns:
        the PNG's path.
    """
    from torchrl_pp import keys as K
    from torchrl_pp.geometry import metric_to_pixel

    from .oracle import OraclePolicy
    from .pick_place_env import PickPlaceEnv

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = PickPlaceEnv(object_set=object_set, num_objects=num_objects, goal_mode="random", noise=noise, seed=seed)
    policy = OraclePolicy()
    td = env.reset()
    for _ in range(max(0, actions)):
        td = env.step(policy(td))["next"].clone()
    td = env.step(policy(td))
    nxt = td["next"]
    scale = 3

    def mark(img, pose, color):
        r, c = metric_to_pixel(float(pose[0]), float(pose[1]))
        p = (int((c + 0.5) * scale), int((r + 0.5) * scale))
        cv2.drawMarker(img, p, color, cv2.MARKER_CROSS, 14, 2)
        return img

    g = mark(colorize(td[K.GRASP_IMAGE][0].numpy(), scale=scale), td[K.GRASP_POSE], (0, 0, 255))
    p = colorize(td[K.PLACE_IMAGE][0].numpy(), scale=scale)
    goal = mark(colorize(td[K.GOAL_IMAGE][0].numpy(), scale=scale), td[K.PLACE_POSE], (0, 0, 255))
    res = colorize(nxt[K.RESULT_IMAGE][0].numpy(), scale=scale)
    err = float(nxt[K.PLACE_ERROR_MM])
    deg = float(nxt[K.PLACE_ERROR_DEG])
    tiles = [_label(g, "grasp bin (before)"), _label(p, "place bin (before)"), _label(goal, "goal"),
             _label(res, f"result: {err:.1f} mm {deg:.1f} deg" if np.isfinite(err) else "result")]
    sep = np.full((tiles[0].shape[0], 6, 3), 255, np.uint8)
    row = np.concatenate(sum([[t, sep] for t in tiles], [])[:-1], 1)
    path = out / "demo.png"
    cv2.imwrite(str(path), row)
    env.close()
    return path
