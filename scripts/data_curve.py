"""The curve that says what data buys: a run's milestone models evaluated with the paper's system.

``run`` evaluates each ``milestones/model_ACTIONS.pt`` of a training run (``checkpoint.keep_models_at``; the
``paper`` recipe keeps 2,500 ... 25,000) with the ``paper`` profile, one ``torchrl-pp eval`` process per part of
the suite (the parts of ``scripts/make_results.py``), into ``docs/results/data-curve/ACTIONS/PART.json``; a part
already there is skipped, so a run that grows is evaluated as its milestones appear. ``table`` writes
``docs/results/data-curve/README.md`` (the figures against actions beside the paper's, with the shipped general
model's ``general-paper`` reports at its 4,500 actions) and ``curve.png``.

Usage::

    python scripts/data_curve.py run RUN_DIR [--parts placement-primitives selection-primitives ...] [--jobs 2]
    python scripts/data_curve.py table
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from make_results import PARTS  # noqa: E402  (the suite's parts, shared with the shipped models' results)

CURVE = ROOT / "docs" / "results" / "data-curve"
#: the parts a milestone is evaluated on unless ``--parts`` names others
CURVE_PARTS = ["placement-primitives", "selection-primitives", "selection-unknown", "insertion"]
#: shipped models set beside the curve: name -> (training actions, their ``paper``-profile reports)
SHIPPED = {"general.pt": (4500, ROOT / "docs" / "results" / "general-paper")}


def milestones(run_dir: Path) -> dict[int, Path]:
    """``{actions: model file}`` of a run's milestone models."""
    found = {}
    for path in sorted((run_dir / "milestones").glob("model_*.pt")):
        m = re.fullmatch(r"model_(\d+)\.pt", path.name)
        if m:
            found[int(m.group(1))] = path
    return found


def run_part(model: Path, actions: int, part: str, *, threads: int) -> str:
    out_dir = CURVE / str(actions)
    if (out_dir / f"{part}.json").exists():
        return f"{actions} {part}: already there"
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        local = Path(tmp) / f"model_{actions:06d}.pt"  # the reports name the milestone, not the run's folder
        shutil.copy(model, local)
        cmd = [sys.executable, "-m", "torchrl_pp", "eval", local.name, "--profile", "paper", *PARTS[part],
               "--threads", str(threads), "--no-progress", "--out", str(Path(tmp) / "out")]
        log = out_dir / f"{part}.log"
        with log.open("w") as f:
            done = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=tmp)
        if done.returncode:
            return f"{actions} {part}: failed (exit {done.returncode}), see {log.relative_to(ROOT)}"
        for name in ("report.json", "report.md"):
            shutil.copy(Path(tmp) / "out" / name, out_dir / f"{part}{Path(name).suffix}")
        log.unlink()
    return f"{actions} {part}: {out_dir.relative_to(ROOT)}/{part}.json"


def cmd_run(args) -> None:
    found = milestones(args.run_dir)
    if not found:
        sys.exit(f"data_curve: error: no milestones/model_*.pt in {args.run_dir}. Fix: train with "
                 "checkpoint.keep_models_at (the paper recipe keeps them), or give the run's folder")
    jobs = [(path, a, part) for a, path in sorted(found.items()) for part in args.parts]
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        for line in pool.map(lambda j: run_part(*j, threads=args.threads), jobs):
            print(line, flush=True)


def cmd_table(args) -> None:
    from torchrl_pp.eval.data_curve import curve_points, curve_table, plot_data_curve

    folders = {d.name: (int(d.name), d) for d in sorted(CURVE.iterdir()) if d.is_dir() and d.name.isdigit()} \
        if CURVE.is_dir() else {}
    if not folders:
        sys.exit(f"data_curve: error: no evaluated milestones in {CURVE.relative_to(ROOT)}. Fix: run "
                 "`python scripts/data_curve.py run RUN_DIR` first")
    folders.update({name: spec for name, spec in SHIPPED.items() if spec[1].is_dir()})
    points = curve_points(folders)
    png = plot_data_curve(points, CURVE / "curve.png", milestones=", ".join(f"{a:,}" for a, _ in
                                                                          sorted(v for k, v in folders.items() if k.isdigit())))
    text = ("# The paper's system against training actions\n\n"
            "Made by `python scripts/data_curve.py run RUN_DIR` and `python scripts/data_curve.py table` from the "
            "milestone models of a `torchrl-pp train paper` run (`checkpoint.keep_models_at`), each evaluated with the "
            "`paper` profile (the Grasp, Place and Merge NN alone, one action per try), and the shipped general model's "
            "`general-paper` reports at its 4,500 collected actions; nothing here is edited by hand. Simulation with "
            "the depth-noise model on, evaluation seeds disjoint from training's; mean ± standard error (n). The paper's "
            "values are its real robot's after about 25,000 actions (§IV). The general model's collection is "
            "`paper_fullbin`'s (4,500 actions, 1 → 3 → 6–25 objects) with a 2,000-step offline phase of ours; how the "
            "run behind the milestones was made and what it met: [docs/experiments/2026-12-25-paper-at-scale.md]"
            "(../../experiments/2026-12-25-paper-at-scale.md).\n\n"
            + curve_table(points) + f"\n![the figures against actions]({Path(png).name})\n")
    (CURVE / "README.md").write_text(text)
    print(f"wrote {(CURVE / 'README.md').relative_to(ROOT)} and {Path(png).relative_to(ROOT)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="evaluate a run's milestone models with the paper profile")
    r.add_argument("run_dir", type=Path, help="the training run's folder (holding milestones/)")
    r.add_argument("--parts", nargs="+", default=CURVE_PARTS, choices=sorted(PARTS), help="parts of the suite")
    r.add_argument("--jobs", type=int, default=1, help="parts evaluated side by side")
    r.add_argument("--threads", type=int, default=1, help="torch threads per evaluation")
    sub.add_parser("table", help="write docs/results/data-curve/README.md and curve.png from the reports")
    args = p.parse_args()
    cmd_run(args) if args.cmd == "run" else cmd_table(args)


if __name__ == "__main__":
    main()
