"""Evaluation of a trained model in simulation, beside the paper's real-robot numbers (§IV).

Experiments:

* **placement error** (§IV-B, Fig. 5): a demonstrated goal shows one object of the grasp
  bin's types at a random pose in the empty place bin; the policy makes one pick-and-place
  action; the error is measured two ways — from the simulator's ground-truth poses
  (symmetry-aware, :mod:`torchrl_pp.envs.metrics`) and from the images as the paper did
  (:func:`torchrl_pp.placement_error.image_placement_error`). Isolation: one object in the
  grasp bin; clutter: many, and only places of the goal's object type count.
* compared systems: the model (``N`` proposals, greedy), the **separated** system (``N = 1``),
  **random** actions, and the ground-truth **oracle** (an upper bound).

Every figure carries n, mean and standard error; seeds are disjoint from training's.
Outputs: ``report.json`` (every number), ``report.md`` (tables with the paper's figures
beside ours) and ``placement_error.png`` (the bar chart of Fig. 5).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

from torchrl_pp import keys as K
from torchrl_pp.errors import UserError
from torchrl_pp.model_io import load_model

# Paper's real-robot results (REFERENCE.md §3): (mm, deg).
PAPER_PLACEMENT = {
    ("default", "isolation", "primitives"): (2.7, 2.6), ("default", "isolation", "screws"): (6.5, 2.6),
    ("default", "isolation", "unknown"): (5.9, 4.1), ("default", "clutter", "primitives"): (3.6, 5.1),
    ("default", "clutter", "screws"): (9.1, 4.5), ("default", "clutter", "unknown"): (9.2, 6.0),
    ("separated", "isolation", "primitives"): (12.9, 14.9), ("separated", "isolation", "screws"): (18.2, 11.0),
    ("separated", "isolation", "unknown"): (25.8, 31.7), ("separated", "clutter", "primitives"): (15.6, 18.6),
    ("separated", "clutter", "screws"): (15.8, 9.8), ("separated", "clutter", "unknown"): (24.3, 27.8),
}
CLUTTER_OBJECTS = {"primitives": 25, "screws": 80, "unknown": 10}


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"n": 0, "mean": float("nan"), "sem": float("nan"), "median": float("nan")}
    sem = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else float("nan")
    return {"n": int(v.size), "mean": float(v.mean()), "sem": sem, "median": float(np.median(v))}


def _fmt(s: dict, unit: str = "") -> str:
    if not s["n"]:
        return "–"
    sem = "" if not np.isfinite(s["sem"]) else f" ± {s['sem']:.1f}"
    return f"{s['mean']:.1f}{sem}{unit} (n={s['n']})"


@dataclass
class System:
    name: str
    policy: object


def make_systems(nets, *, rotations: int, proposals: int, seed: int, baselines: bool = True):
    """The compared systems: default (N proposals, greedy), separated (N=1), random, oracle."""
    from torchrl_pp.envs import OraclePolicy
    from torchrl_pp.exploration import RandomPickPlacePolicy
    from torchrl_pp.inference import PickPlacePolicy

    def model(n):
        return PickPlacePolicy(nets, rotations=rotations, num_proposals=n, selection="greedy",
                               generator=torch.Generator().manual_seed(seed))

    systems = [System("default", model(proposals))]
    if baselines:
        systems += [System("separated", model(1)), System("random", RandomPickPlacePolicy(seed=seed)),
                    System("oracle", OraclePolicy())]
    return systems


def placement_experiment(env, policy, *, episodes: int, max_steps: int | None = None) -> dict:
    """Run ``policy`` until ``episodes`` placements against a goal were scored (or ``max_steps``)."""
    from torchrl_pp.placement_error import image_placement_error

    gt_mm, gt_deg, im_mm, im_deg, grasps, toppled = [], [], [], [], [], []
    steps = 0
    max_steps = max_steps or episodes * 4
    td = env.reset()
    while len(gt_mm) < episodes and steps < max_steps:
        with torch.no_grad():
            td = policy(td)
        td = env.step(td)
        nxt = td["next"]
        grasps.append(bool(nxt[K.GRASP_SUCCESS].item()))
        mm, deg = float(nxt[K.PLACE_ERROR_MM].item()), float(nxt[K.PLACE_ERROR_DEG].item())
        if np.isfinite(mm):
            gt_mm.append(mm)
            gt_deg.append(deg)
            toppled.append(bool(nxt[K.TOPPLED].item()))
            a, b = image_placement_error(td[K.PLACE_IMAGE].numpy(), td[K.GOAL_IMAGE].numpy(),
                                         nxt[K.RESULT_IMAGE].numpy())
            im_mm.append(a)
            im_deg.append(b)
        td = env.step_mdp(td)
        steps += 1
    # image measure vs ground truth, on the placements both measured
    pairs = [(g, i) for g, i in zip(gt_mm, im_mm) if np.isfinite(i)]
    agree = float(np.median([abs(g - i) for g, i in pairs])) if pairs else float("nan")
    return {
        "translation_mm": _stats(gt_mm), "rotation_deg": _stats(gt_deg),
        "image_translation_mm": _stats(im_mm), "image_rotation_deg": _stats(im_deg),
        "image_vs_truth_median_abs_mm": agree,
        "grasp_rate": _stats([float(g) for g in grasps]),
        "toppled": int(sum(toppled)), "steps": steps,
    }


def evaluate_model(model_path, *, episodes: int = 20, baselines: bool = True, out_dir=None, logger=None,
                   quick: bool = False, objects: str | None = None, seed: int = 10_000, noise: bool = True,
                   clutter: bool | None = None) -> dict:
    """Evaluate a model file (or run folder) and write ``report.json``, ``report.md`` and the chart.

    Args:
        model_path: a ``model.pt``, a run folder or its ``checkpoints/`` folder.
        episodes: scored placements per system and setting.
        baselines: also run separated, random and oracle.
        out_dir: report folder (default: the model's folder ``/eval-<timestamp>``).
        logger: a TorchRL logger to receive the numbers.
        quick: a small version (3 placements, isolation only) for tests and CI.
        objects: object set or mesh folder (default: the recipe's).
        seed: evaluation seed (training uses the recipe's small seeds).
        noise: the depth-camera noise model.
        clutter: also evaluate in clutter (default: not with ``quick``).

    Returns:
        ``{"results": ..., "markdown": str, "out_dir": str}``.
    """
    from torchrl_pp.envs import PickPlaceEnv

    loaded = load_model(model_path)
    recipe = loaded.recipe or {}
    policy_cfg = recipe.get("policy", {})
    env_cfg = recipe.get("env", {})
    object_set = objects or env_cfg.get("object_set", "primitives")
    rotations = int(policy_cfg.get("rotations", 37))
    proposals = int(policy_cfg.get("proposals", 200))
    if quick:
        episodes = min(episodes, 3)
    clutter = (not quick) if clutter is None else clutter
    out_dir = Path(out_dir) if out_dir else loaded.path.parent / f"eval-{datetime.now():%Y%m%d-%H%M%S}"
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = [("isolation", 1)] + ([("clutter", CLUTTER_OBJECTS.get(object_set, 25))] if clutter else [])
    systems = make_systems(loaded.nets, rotations=rotations, proposals=proposals, seed=seed, baselines=baselines)

    results = {"model": str(loaded.path), "object_set": object_set, "noise": noise, "episodes": episodes,
               "seed": seed, "rotations": rotations, "proposals": proposals, "placement": {}}
    t0 = time.time()
    for setting, n_obj in settings:
        env = PickPlaceEnv(object_set=object_set, num_objects=n_obj, goal_mode="random", noise=noise,
                           rgb=bool(env_cfg.get("rgb", False)), seed=seed)
        for sys_ in systems:
            env.set_seed(seed)
            r = placement_experiment(env, sys_.policy, episodes=episodes)
            results["placement"][f"{sys_.name}/{setting}"] = r
            if logger is not None:
                for metric in ("translation_mm", "rotation_deg", "grasp_rate"):
                    logger.log_scalar(f"eval/{sys_.name}/{setting}/{metric}", r[metric]["mean"], step=0)
        env.close()
    results["wall_time_s"] = round(time.time() - t0, 1)
    md = report_markdown(results)
    (out_dir / "report.json").write_text(json.dumps(results, indent=2))
    (out_dir / "report.md").write_text(md)
    _bar_chart(results, out_dir / "placement_error.png")
    return {"results": results, "markdown": md, "out_dir": str(out_dir)}


def report_markdown(results: dict) -> str:
    obj = results["object_set"]
    lines = [f"## Placement error, {obj} (simulation, noise {'on' if results['noise'] else 'off'}, "
             f"{results['rotations']} rotations, N={results['proposals']})", "",
             "| system | setting | translation (truth) | rotation (truth) | translation (image) | rotation (image) "
             "| grasp rate | paper (real robot) |", "|---|---|---|---|---|---|---|---|"]
    for key, r in results["placement"].items():
        system, setting = key.split("/")
        paper = PAPER_PLACEMENT.get((system, setting, obj))
        paper_s = f"{paper[0]} mm / {paper[1]}°" if paper else "–"
        g = r["grasp_rate"]
        grasp = f"{100 * g['mean']:.0f} % (n={g['n']})" if g["n"] else "–"
        lines.append(f"| {system} | {setting} | {_fmt(r['translation_mm'], ' mm')} | {_fmt(r['rotation_deg'], '°')} | "
                     f"{_fmt(r['image_translation_mm'], ' mm')} | {_fmt(r['image_rotation_deg'], '°')} | {grasp} | {paper_s} |")
    lines += ["", "Truth: the simulator's object poses (symmetry-aware). Image: the 2D transform that aligns the goal "
              "with the result (OpenCV ECC), as the paper measured by hand. Mean ± standard error (n placements)."]
    return "\n".join(lines)


def _bar_chart(results: dict, path: Path) -> None:
    """Fig. 5-style grouped bars (translation mm, rotation deg) per system and setting, with the paper's marks."""
    import cv2

    items = list(results["placement"].items())
    W, H, pad = 120 + 110 * max(1, len(items)), 360, 50
    img = np.full((H, W, 3), 255, np.uint8)
    vals = [v for _, r in items for v in (r["translation_mm"]["mean"], r["rotation_deg"]["mean"]) if np.isfinite(v)]
    top = max([10.0] + vals) * 1.15
    y0 = H - pad
    cv2.line(img, (pad, y0), (W - 10, y0), (0, 0, 0), 1)
    for t in np.linspace(0, top, 6):
        y = int(y0 - (H - 2 * pad) * t / top)
        cv2.line(img, (pad - 4, y), (W - 10, y), (225, 225, 225), 1)
        cv2.putText(img, f"{t:.0f}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    obj = results["object_set"]
    for i, (key, r) in enumerate(items):
        x = pad + 20 + 110 * i
        system, setting = key.split("/")
        paper = PAPER_PLACEMENT.get((system, setting, obj))
        for j, (m, colour) in enumerate((("translation_mm", (200, 120, 40)), ("rotation_deg", (40, 140, 230)))):
            v = r[m]["mean"]
            if np.isfinite(v):
                h = int((H - 2 * pad) * v / top)
                cv2.rectangle(img, (x + 40 * j, y0 - h), (x + 40 * j + 34, y0), colour, -1)
                cv2.putText(img, f"{v:.1f}", (x + 40 * j, y0 - h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
            if paper:
                py = int(y0 - (H - 2 * pad) * paper[j] / top)
                cv2.line(img, (x + 40 * j - 2, py), (x + 40 * j + 36, py), (0, 0, 0), 2)
        cv2.putText(img, system, (x, y0 + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        cv2.putText(img, setting, (x, y0 + 32), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (80, 80, 80), 1)
    cv2.putText(img, f"placement error ({obj}): blue = translation [mm], orange = rotation [deg], black bar = paper",
                (pad, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1)
    cv2.imwrite(str(path), img)


def evaluate_cli(args) -> None:
    """``torchrl-pp eval CHECKPOINT``."""
    report = evaluate_model(args.checkpoint, episodes=args.episodes or 20, quick=args.quick, objects=args.objects,
                            out_dir=args.out, seed=args.seed, noise=not args.no_noise)
    print(report["markdown"])
    print(f"\nreport: {report['out_dir']}/report.md")
