"""How well does the Merge NN rank places? A diagnostic for one model, in isolation.

For each episode (one object of each type in turn, noise on, evaluation seeds) the default
system chooses a grasp and a place and the env executes them. Then, for the chosen grasp and
the object's in-hand pose measured after the lift, every place cell (all rotations x 79 x 79)
is scored densely, and each cell's landing error (where the object would end up, released
rigidly) is computed from ground truth. Printed per episode and on average:

- ``chosen``: the executed plan's error;
- ``merge*``: the Merge NN's best cell over all cells (the proposals do not limit it);
- ``xip*``: the Place NN's best cell (it ignores the grasp);
- ``floor``: the best cell there is (resolution and the rotation range limit it);
- ``rank``: how many cells the Merge NN ranks above the best one;
- ``near`` / ``in top``: cells within 3 mm and 5 deg, and how many of them are among the
  200 cells of highest ``xi_p`` (roughly the proposals).

Usage::

    python scripts/diagnostics/merge_ranking.py models/general.pt --episodes 18
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch

from torchrl_pp import geometry as geo
from torchrl_pp import keys as K
from torchrl_pp.envs import PickPlaceEnv
from torchrl_pp.eval.common import make_systems
from torchrl_pp.nets.model_io import load_model


def landing_errors(in_hand, poses, goal, symmetry):
    """Translation (mm) and rotation (deg) errors of an object held at ``in_hand`` placed at each of ``poses``."""
    c, s = torch.cos(poses[:, 2]), torch.sin(poses[:, 2])
    x = poses[:, 0] + c * in_hand[0] - s * in_hand[1]
    y = poses[:, 1] + s * in_hand[0] + c * in_hand[1]
    mm = 1000 * torch.hypot(x - goal[0], y - goal[1])
    if symmetry == 0:
        return mm, torch.zeros_like(mm)
    period = 2 * math.pi / symmetry
    d = torch.remainder(poses[:, 2] + in_hand[2] - goal[2] + period / 2, period) - period / 2
    return mm, torch.rad2deg(d.abs())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="Model file or run folder.")
    ap.add_argument("--episodes", type=int, default=18, help="Scored placements to analyse.")
    ap.add_argument("--objects", default="primitives", help="Object set.")
    ap.add_argument("--seed", type=int, default=10_000, help="First evaluation seed.")
    ap.add_argument("--threads", type=int, default=2, help="torch threads.")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    loaded = load_model(a.model)
    cfg = loaded.recipe.get("policy", {})
    policy = make_systems(loaded.nets, rotations=int(cfg.get("rotations", 37)), proposals=int(cfg.get("proposals", 200)),
                          seed=a.seed, names=["default"])[0].policy
    nets = loaded.nets.eval()
    env = PickPlaceEnv(object_set=a.objects, num_objects=1, goal_mode="random", noise=True, seed=a.seed)
    rows, ep, t0 = [], 0, time.time()
    while len(rows) < a.episodes and ep < 3 * a.episodes:
        env.configure(spawn_ids=(ep % len(env.catalogue),))
        env.set_seed(a.seed + ep)
        td = env.reset()
        ep += 1
        gimg, pimg, oimg = (td[k].float() for k in (K.GRASP_IMAGE, K.PLACE_IMAGE, K.GOAL_IMAGE))
        unfilled = env._unfilled_goal()
        with torch.no_grad():
            td = policy(td)
        chosen_cell = policy.last[0]["place_cell"]
        gp = td[K.GRASP_POSE].double()
        td = env.step(td)
        d = env.last_diag or {}
        if not np.isfinite(d.get("plan_mm", math.nan)):
            continue
        obj = env.catalogue[d["obj"]]
        goal = next(g[1:] for g in unfilled if g[0] == d["obj"])
        with torch.no_grad():
            canvas = geo.rotate_images(torch.cat([pimg, oimg], 0)[None], policy.place_angles)[0]
            plog, pemb = policy._dense_maps(nets.place, canvas)
            window = geo.crop_windows(gimg[None], gp[[0, 1, 3]][None].float())
            _, zg = nets.grasp(window)
            A, E, h, w = pemb.shape
            zp = pemb.permute(0, 2, 3, 1).reshape(-1, E)
            merge = nets.merge(zg.expand_as(zp), zp)[:, 0]
            cells = torch.stack(torch.unravel_index(torch.arange(zp.shape[0]), (A, h, w)), -1)
            poses = policy.cell_poses(cells, grasp=False, size=gimg.shape[-1]).double()
        valid = policy.masks(gimg.shape[-1])[1].flatten()
        mm, deg = landing_errors(env.last_in_hand, poses, goal, obj.symmetry)
        ml = merge.masked_fill(~valid, -1e9)
        pl = plog.flatten().masked_fill(~valid, -1e9)
        floor = int((mm + 0.3 * deg + 1e9 * (~valid)).argmin())
        chosen = int(np.ravel_multi_index(chosen_cell.numpy(), (A, h, w)))
        top = torch.topk(pl, 200).indices
        near = (mm < 3.0) & (deg < 5.0) & valid
        r = {k: (float(mm[i]), float(deg[i])) for k, i in
             (("chosen", chosen), ("merge*", int(ml.argmax())), ("xip*", int(pl.argmax())), ("floor", floor))}
        r.update(rank=int((ml > ml[floor]).sum()), near=int(near.sum()), top=int(near[top].sum()))
        rows.append(r)
        print(f"{len(rows):2d} {obj.name[:12]:12s} " + "  ".join(f"{k} {r[k][0]:5.1f} mm/{r[k][1]:5.1f}°" for k in
              ("chosen", "merge*", "xip*", "floor")) + f"  rank {r['rank']}  near {r['near']} in top {r['top']}", flush=True)
    print(f"\n{len(rows)} episodes, {time.time() - t0:.0f} s")
    for k in ("chosen", "merge*", "xip*", "floor"):
        v = np.array([r[k] for r in rows])
        print(f"{k:7s} mean {v[:, 0].mean():5.2f} mm (median {np.median(v[:, 0]):5.2f}) / {v[:, 1].mean():5.1f}°")
    print(f"rank of the best cell: median {np.median([r['rank'] for r in rows]):.0f}")


if __name__ == "__main__":
    main()
