"""Benchmark of the simulated cell with the ground-truth oracle.

Prints (1) oracle pick-and-place actions per second in one process and in two (ParallelEnv,
two workers), images rendered every action, and in one process with the fine pictures of the
place alignment (``PickPlaceEnv(fine_images=3)``) beside the same run without them, and with the
look under the hand as well (``in_hand_look=True``); (2) oracle placement error over isolated
placements of each primitive (median / 90th percentile, mm and deg); (3) oracle grasp success
in clutter; (4) the first picture of a fresh process (its env made and reset), with the unlit
depth shader pack that height-only cameras use beside the lit pack of colour cameras (``rgb=True``),
which builds a lighting lookup table on the CPU before its first picture.

Examples::

    python bench/bench_env.py                      # full run (a few minutes on 2 cores)
    python bench/bench_env.py --actions 30 --placements 10 --clutter-actions 40 --no-parallel
"""
from __future__ import annotations

import argparse
import functools
import time

import numpy as np
import torch

from torchrl_pp import keys as K
from torchrl_pp.envs import OraclePolicy, PickPlaceEnv
from torchrl_pp.envs.objects import make_object_set


def throughput(actions: int, objects: int, seed: int, fine_images: int = 1, in_hand_look: bool = False) -> float:
    env = PickPlaceEnv(num_objects=objects, goal_mode="database", seed=seed, fine_images=fine_images,
                       in_hand_look=in_hand_look)
    pol = OraclePolicy()
    td = env.reset()
    td = env.step(pol(td))["next"].clone()  # warm-up (first render of the process)
    t = time.perf_counter()
    env.rollout(actions, pol, auto_reset=False, tensordict=td, break_when_any_done=False)
    dt = time.perf_counter() - t
    env.close()
    return actions / dt


def throughput_parallel(actions: int, objects: int, seed: int, workers: int = 2) -> float:
    from torchrl.envs import ParallelEnv

    env = ParallelEnv(workers, functools.partial(PickPlaceEnv, num_objects=objects, goal_mode="database"))
    env.set_seed(seed)
    pol = OraclePolicy()
    td = env.reset()
    td = env.step(pol(td))["next"].clone()
    t = time.perf_counter()
    env.rollout(actions, pol, auto_reset=False, tensordict=td, break_when_any_done=False)
    dt = time.perf_counter() - t
    env.close()
    return workers * actions / dt


def _throughput_worker(args):
    torch.set_num_threads(1)
    actions, objects, seed, start = args
    start.wait()  # both processes start measuring together
    return throughput(actions, objects, seed)


def throughput_two_processes(actions: int, objects: int, seed: int) -> float:
    """Two independent processes (spawned), each with its own env; returns their summed actions/s."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Manager() as m:
        start = m.Barrier(2)
        with ctx.Pool(2) as pool:
            rates = pool.map(_throughput_worker, [(actions, objects, seed + k, start) for k in range(2)])
    return float(sum(rates))


_FIRST_PICTURE = """
import time
t = time.perf_counter()
from torchrl_pp.envs import PickPlaceEnv
env = PickPlaceEnv(num_objects=1, seed=0, rgb={rgb})
t_import = time.perf_counter()
env.reset()
print(t_import - t, time.perf_counter() - t_import)
"""


def first_picture(rgb: bool) -> tuple[float, float]:
    """Seconds a fresh process takes to import the env and make it, then to reset it (its first picture)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _FIRST_PICTURE.format(rgb=rgb)], capture_output=True, text=True, check=True)
    made, reset = (float(v) for v in out.stdout.split()[-2:])
    return made, reset


def placement_errors(n: int, seed: int, noise: bool):
    rows = []
    for spec in make_object_set("primitives"):
        env = PickPlaceEnv(object_set=[spec], num_objects=1, goal_mode="random", noise=noise, seed=seed)
        td = env.rollout(n, OraclePolicy(), break_when_any_done=False)
        nxt = td["next"]
        mm = nxt[K.PLACE_ERROR_MM][:, 0].numpy()
        deg = nxt[K.PLACE_ERROR_DEG][:, 0].numpy()
        ok = np.isfinite(mm)
        rows.append((spec.name, int(ok.sum()), float(nxt[K.GRASP_SUCCESS].float().mean()), mm[ok], deg[ok],
                     int(nxt[K.TOPPLED].sum())))
        env.close()
    return rows


def clutter(actions: int, objects: int, seed: int):
    env = PickPlaceEnv(num_objects=objects, goal_mode="database", seed=seed)
    td = env.rollout(actions, OraclePolicy(), break_when_any_done=False)
    attempted = td[K.GRASP_POSE][:, 2] < 0.2  # the oracle found an object to grasp (else a parked no-op)
    clean = attempted & ~td["oracle_forced"][:, 0]  # ... and its jaws had clearance on the heightmap
    ok = td["next", K.GRASP_SUCCESS][:, 0]
    put_back = int(td["next", "objects_put_back"][-1])
    env.close()
    rate = (lambda m: float(ok[m].float().mean()) if m.any() else float("nan"))
    return int(attempted.sum()), rate(attempted), int(clean.sum()), rate(clean), put_back


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--actions", type=int, default=200, help="actions for the throughput figures")
    p.add_argument("--objects", type=int, default=10, help="objects in the cell for the throughput figures")
    p.add_argument("--placements", type=int, default=100, help="isolated placements per primitive")
    p.add_argument("--clutter-actions", type=int, default=200)
    p.add_argument("--clutter-objects", type=int, default=20)
    p.add_argument("--no-parallel", action="store_true", help="skip the two-process figure")
    p.add_argument("--first-picture", type=int, default=2, metavar="N",
                   help="fresh processes timed per shader pack for the first picture (0: skip)")
    p.add_argument("--fine-images", type=int, default=3,
                   help="also time one process rendering the place alignment's fine pictures this many times finer (1: skip)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                   help="depth noise in the placement-error runs (the oracle uses ground truth anyway)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"torch threads 1; images rendered every action ({a.objects} objects, noise on)")
    if a.actions > 0:
        plain = throughput(a.actions, a.objects, a.seed)
        print(f"oracle actions/s, one process:  {plain:6.1f}")
        if a.fine_images > 1:
            fine = throughput(a.actions, a.objects, a.seed, fine_images=a.fine_images)
            print(f"oracle actions/s, one process, fine_images={a.fine_images}: {fine:6.1f} "
                  f"({fine / plain:.2f} x the plain one-process figure above, same run)")
            look = throughput(a.actions, a.objects, a.seed, fine_images=a.fine_images, in_hand_look=True)
            print(f"oracle actions/s, one process, fine_images={a.fine_images} and in_hand_look: {look:6.1f} "
                  f"({look / fine:.2f} x the fine_images figure above; {1 / look - 1 / fine:.3f} s more per action)")
        if not a.no_parallel:
            print(f"oracle actions/s, two independent processes (sum): "
                  f"{throughput_two_processes(a.actions, a.objects, a.seed):6.1f}")
            print(f"oracle actions/s, ParallelEnv with 2 workers: {throughput_parallel(a.actions, a.objects, a.seed):6.1f}")
    if a.placements > 0:
        print(f"\nisolated placements ({a.placements} per primitive): error vs goal, median / p90")
        print(f"{'object':18s} {'n':>4s} {'grasp':>6s} {'mm med':>7s} {'mm p90':>7s} {'deg med':>8s} {'deg p90':>8s} topple")
        allmm, alldeg = [], []
        for name, n, gs, mm, deg, top in placement_errors(a.placements, a.seed, a.noise):
            allmm.append(mm)
            alldeg.append(deg)
            q = (lambda v, k: float(np.percentile(v, k)) if len(v) else float("nan"))
            print(f"{name:18s} {n:4d} {gs:6.2f} {q(mm, 50):7.3f} {q(mm, 90):7.3f} {q(deg, 50):8.3f} {q(deg, 90):8.3f} {top:5d}")
        mm, deg = np.concatenate(allmm), np.concatenate(alldeg)
        print(f"{'all':18s} {len(mm):4d} {'':6s} {np.median(mm):7.3f} {np.percentile(mm, 90):7.3f} "
              f"{np.median(deg):8.3f} {np.percentile(deg, 90):8.3f}")
    if a.first_picture > 0:
        print(f"\nfirst picture of a fresh process (env reset), {a.first_picture} processes each, alternating:")
        times = {False: [], True: []}
        for _ in range(a.first_picture):
            for rgb in (False, True):
                times[rgb].append(first_picture(rgb)[1])
        depth, colour = (float(np.median(times[k])) for k in (False, True))
        print(f"  depth pack ('trivial', height cameras): median {depth:6.2f} s")
        print(f"  lit pack ('default', rgb=True colour cameras): median {colour:6.2f} s "
              f"({colour / depth:.1f} x the depth pack's, same run)")
    if a.clutter_actions > 0:
        n, rate, nc, rate_c, pb = clutter(a.clutter_actions, a.clutter_objects, a.seed)
        print(f"\noracle grasp success in clutter ({a.clutter_objects} objects, {a.clutter_actions} actions): "
              f"{rate_c * 100:.1f}% of {nc} clear grasps; {rate * 100:.1f}% of all {n} attempts "
              f"(incl. blocked ones tried when no grasp was clear); {pb} objects put back")


if __name__ == "__main__":
    main()
