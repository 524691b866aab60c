"""Does the goal's template match the goal's object in a pile? A diagnostic of :mod:`torchrl_pp.policy.goal_match`.

On the evaluation suite's clutter insertion scenes (the peg board's goal, 25 primitives in the grasp
bin, the same seeds as ``torchrl-pp eval --only insertion``), no action is taken: the goal minus the
place image is matched in the grasp image, and for each of the best few matches the script asks
whether the object nearest it (the simulator's ground truth) is of the goal's type. Two matchers:

- ``masked`` (the goal prior's, :func:`~torchrl_pp.policy.goal_match.goal_matches`): the object's own pixels;
- ``whole`` (the paper's template-matching baseline's match, ``goal_matches(masked=False)``): the
  object and the empty floor around it.

It prints each scene's best matches and, per shape and over all, the share whose best match (and one
of the best three) lies on the goal's type; ``--out`` keeps every row as JSON.

Usage::

    python scripts/diagnostics/goal_match_accuracy.py --pictures fine --matcher masked    # the prior's figures
    python scripts/diagnostics/goal_match_accuracy.py --pictures coarse --matcher whole   # the paper's baseline
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pictures", choices=("fine", "coarse"), default="fine",
                   help="fine: the cameras' 3x finer pictures (1.04 mm, what the prior reads); coarse: the nets' 3.125 mm images")
    p.add_argument("--matcher", choices=("masked", "whole"), default="masked",
                   help="masked: the object's pixels only (the goal prior); whole: with the floor around it (the paper's baseline)")
    p.add_argument("--tries", type=int, default=10, help="scenes per hole shape (the suite: 10)")
    p.add_argument("--seed", type=int, default=30_000,
                   help="the insertion experiment's base seed: 30000 is the suite's at --seed 10000 (its clutter tries 130000 on)")
    p.add_argument("--count", type=int, default=3, help="matches scored per scene")
    p.add_argument("--out", default=None, help="write every scene's row to this JSON file")
    args = p.parse_args(argv)

    from torchrl_pp import geometry as geo
    from torchrl_pp.envs import PickPlaceEnv
    from torchrl_pp.envs.objects import make_object_set
    from torchrl_pp.envs.peg_board import PegBoard
    from torchrl_pp.eval.common import scene_env
    from torchrl_pp.eval.insertion import insertion_scene
    from torchrl_pp.policy.goal_match import goal_matches

    cat = make_object_set("primitives")
    names = [o.name for o in cat]
    board = PegBoard(cat, clearance=0.001)
    fine = args.pictures == "fine"
    env = PickPlaceEnv(object_set="primitives", num_objects=1, goal_mode="random", noise=True, seed=10_000,
                       fine_images=3 if fine else 1)
    prefix = "fine_" if fine else ""
    rows = []
    with scene_env(env, object_set=cat, goal_mode="layout", layouts=[board.goal_layout(board.holes[0].shape)],
                   noise=True, seed=args.seed, fixtures=[board]) as e:
        for hj, hole in enumerate(board.holes):
            for k in range(args.tries):
                t_seed, ids = insertion_scene(names, hole, hj, k, seed=args.seed, setting="clutter")
                e.configure(spawn_ids=ids, layouts=[board.goal_layout(hole.shape)])
                e.set_seed(t_seed)
                td = e.reset()
                g, pl, goal = (td[prefix + n][0].numpy().astype(np.float32) for n in ("grasp_image", "place_image", "goal_image"))
                pixel = geo.PIXEL_SIZE * 110 / g.shape[-1]
                t0 = time.time()
                found = goal_matches(g, pl, goal, count=args.count, spacing=0.02, pixel_size=pixel,
                                     masked=args.matcher == "masked")
                dt = time.time() - t0
                objs = [(n, x, y) for n, _, x, y, *_ in e.object_poses(e.grasp_bin)]
                row = {"shape": hole.object_name, "seed": t_seed, "seconds": dt, "matches": []}
                for x, y, s in found:
                    d = [math.hypot(x - ox, y - oy) for _, ox, oy in objs]
                    j = int(np.argmin(d))
                    row["matches"].append({"x": x, "y": y, "score": s, "near": objs[j][0], "d_mm": 1000 * d[j]})
                rows.append(row)
                print(f"{hole.object_name:>16} {k}: " + ", ".join(f"{m['near']} at {m['d_mm']:.0f} mm" for m in row["matches"])
                      + f" ({dt:.2f} s)", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)

    def share(rs, top):
        return 100 * float(np.mean([any(m["near"] == r["shape"] for m in r["matches"][:top]) for r in rs]))

    print(f"\n{args.matcher} match, {args.pictures} pictures: the nearest object is of the goal's type")
    for shape in dict.fromkeys(r["shape"] for r in rows):
        rs = [r for r in rows if r["shape"] == shape]
        print(f"  {shape:>16}: best {share(rs, 1):.0f} %, one of the best three {share(rs, 3):.0f} % (n = {len(rs)})")
    print(f"  {'all':>16}: best {share(rows, 1):.0f} %, one of the best three {share(rows, 3):.0f} % (n = {len(rows)})")


if __name__ == "__main__":
    main()
