"""Actions per second of the whole loop: collection with the model in the loop + training.

Runs the quickstart recipe's sizes with the model acting from the first action (no
bootstrap), once with the in-process collector and once with W collector processes
(``multi_async``) while the learner trains, and prints both rates and their ratio.

    python bench/bench_loop.py --actions 60 --workers 2
"""
from __future__ import annotations

import argparse
import platform
import tempfile
import time
from datetime import date

from torchrl_pp.config.recipe import load_recipe
from torchrl_pp.training.trainer import train


def run(backend: str, workers: int, args) -> tuple[float, float]:
    cfg = load_recipe(args.recipe, [
        f"collect.total_actions={args.actions}", f"collect.actions_per_batch={args.batch}",
        f"collect.backend={backend}", f"collect.workers={workers}", "exploration.bootstrap_actions=0",
        f"train.min_transitions={args.batch}", f"train.updates_per_batch={args.updates}",
        "logger.backend=none", "logger.picture_every=1000000", "checkpoint.every_actions=1000000",
    ])
    with tempfile.TemporaryDirectory() as d:
        t0 = time.time()
        train(cfg, run_dir=f"{d}/run", evaluate=False)
        wall = time.time() - t0
    return args.actions / wall, wall


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default="quickstart", help="Recipe whose policy and net sizes are used.")
    p.add_argument("--actions", type=int, default=60, help="Actions per measurement.")
    p.add_argument("--batch", type=int, default=10, help="Actions per collector batch.")
    p.add_argument("--updates", type=int, default=10, help="Gradient steps per collector batch.")
    p.add_argument("--workers", type=int, default=2, help="Collector processes of the parallel measurement.")
    args = p.parse_args()
    one, t1 = run("sync", 1, args)
    many, t2 = run("multi_async", args.workers, args)
    print(f"\nmachine: {platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores; {date.today()}")
    print(f"recipe {args.recipe}: {args.actions} actions, {args.updates} gradient steps per {args.batch} actions")
    print(f"in-process collector (baseline): {one:.2f} actions/s ({t1:.0f} s, env start included)")
    print(f"{args.workers} collector processes:        {many:.2f} actions/s ({t2:.0f} s)  ratio {many / one:.2f}x")


if __name__ == "__main__":
    main()
