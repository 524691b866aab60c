"""Seconds per action of the whole training loop at the paper's size, this checkout against a baseline.

The loop as `torchrl-pp train paper` runs it: 37 rotations, N = 200, full-width nets, the model
acting from the first action (no bootstrap), the recipe's 0.5 gradient steps of 64 per action,
its collector backend and workers; every run starts its env and its worker processes, and that
time counts. Runs of this checkout and of the baseline checkout alternate (``--repeats`` each), so
both see the same machine; the ratio is what the issue of a faster loop asks for.

    python bench/bench_paper_loop.py --baseline ../main-checkout --actions 40
    python bench/bench_paper_loop.py --actions 40 collect.workers=2   # an override for both sides

The baseline is a folder holding another version of this project (e.g. a ``git worktree`` of
main); it runs in the same virtual environment, its ``torchrl_pp`` package first on ``PYTHONPATH``
with its own ``envs/`` and ``recipes/`` as ``torchrl_pp.envs`` and ``torchrl_pp.recipes`` (a
temporary folder of links lays that out, as the installed package does).
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def package_path(code: Path, into: Path) -> Path:
    """A folder where ``torchrl_pp`` is ``code``'s package with its ``envs/`` and ``recipes/`` inside it."""
    pkg = into / "torchrl_pp"
    pkg.mkdir(parents=True)
    for item in (code / "torchrl_pp").iterdir():
        if item.name not in ("envs", "recipes", "__pycache__"):
            (pkg / item.name).symlink_to(item)
    (pkg / "envs").symlink_to(code / "envs")
    (pkg / "recipes").symlink_to(code / "recipes")
    return into


def one_run(code: Path, args, extra: list[str]) -> float:
    """Wall seconds of one training run of ``args.actions`` actions with the code in ``code``."""
    overrides = [f"collect.total_actions={args.actions}", "exploration.bootstrap_actions=0",
                 f"collect.actions_per_batch={args.batch}", f"train.updates_per_batch={args.batch // 2}",
                 f"train.min_transitions={args.batch}", "logger.backend=none", "logger.picture_every=1000000",
                 "checkpoint.every_actions=1000000", "checkpoint.select_placements=0", "train.offline_updates=0",
                 *extra]
    with tempfile.TemporaryDirectory() as d:
        where = package_path(code, Path(d) / "code")
        env = dict(os.environ, PYTHONPATH=str(where))
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "torchrl_pp", "train", args.recipe, *overrides, "--run-dir", f"{d}/run",
                        "--no-eval"], env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       cwd=str(where))  # python -m puts the working folder first on sys.path
        return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("overrides", nargs="*", help="key=value recipe overrides for both sides.")
    p.add_argument("--recipe", default="paper", help="The recipe whose sizes the loop runs at.")
    p.add_argument("--actions", type=int, default=40, help="Actions per run (the env's start included).")
    p.add_argument("--batch", type=int, default=20, help="Actions per collector batch (half as many gradient steps).")
    p.add_argument("--repeats", type=int, default=1, help="Runs per side, alternating.")
    p.add_argument("--baseline", type=Path, default=None, help="Another checkout of this project to compare with.")
    args = p.parse_args()
    sides = [("this checkout", HERE)] + ([("baseline", args.baseline.resolve())] if args.baseline else [])
    times: dict[str, list[float]] = {name: [] for name, _ in sides}
    for _ in range(args.repeats):
        for name, code in sides:
            times[name].append(one_run(code, args, args.overrides))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(f"recipe {args.recipe}, {args.actions} actions per run, {args.batch // 2} gradient steps of the recipe's "
          f"batch per {args.batch} actions, overrides {args.overrides or 'none'}")
    per = {name: statistics.median(t) / args.actions for name, t in times.items()}
    for name, _ in sides:
        print(f"{name:14s} {per[name]:6.2f} s per action (median of {len(times[name])}, env start included)")
    if args.baseline:
        print(f"baseline / this checkout: {per['baseline'] / per['this checkout']:.2f}x")


if __name__ == "__main__":
    main()
