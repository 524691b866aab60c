"""Make ``docs/results/`` and the README's results table from evaluation reports.

``docs/results/MODEL-PROFILE/`` holds the reports of one shipped model acting with one profile. The suite is run
in parts (an experiment on one object set), each its own ``torchrl-pp eval`` process writing ``PART.json`` and
``PART.md``; parts run side by side with ``--jobs`` on a machine with more cores. ``table`` writes the README's
table (between its markers), ``docs/results/README.md`` and the figures of ``models/manifest.yaml`` from the JSON
files; ``table --check`` fails when any of them disagrees with the reports, as ``tests/test_results_table.py``
does.

Usage::

    python scripts/make_results.py run --model general --profile paper [--parts placement-primitives ...] [--jobs 2]
    python scripts/make_results.py table [--check]
"""
from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
README = ROOT / "README.md"
MANIFEST = ROOT / "models" / "manifest.yaml"

#: the suite's parts: name -> ``torchrl-pp eval`` arguments (default counts and seed)
PARTS = {
    "placement-primitives": ["--only", "placement", "--objects", "primitives"],
    "placement-unknown": ["--only", "placement", "--objects", "unknown"],
    "placement-screws": ["--only", "placement", "--objects", "screws"],
    "selection-primitives": ["--only", "selection", "--objects", "primitives"],
    "selection-unknown": ["--only", "selection", "--objects", "unknown"],
    "insertion": ["--only", "insertion"],
    "multistep": ["--only", "multistep", "sequence"],
}
#: the parts run for each model unless ``--parts`` names others
MODEL_PARTS = {
    "general": ["placement-primitives", "placement-unknown", "selection-primitives", "selection-unknown",
                "insertion", "multistep"],
    "screws": ["placement-screws"],
}


def run_part(model: str, profile: str, part: str, *, threads: int, extra: list[str]) -> str:
    out_dir = RESULTS / f"{model}-{profile}"
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        # the path as the reports name it: relative to the repository, whichever checkout ran it
        cmd = [sys.executable, "-m", "torchrl_pp", "eval", f"models/{model}.pt", "--profile", profile,
               *PARTS[part], "--threads", str(threads), "--no-progress", "--out", tmp, *extra]
        log = out_dir / f"{part}.log"
        with log.open("w") as f:
            done = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)
        if done.returncode:
            return f"{part}: failed (exit {done.returncode}), see {log.relative_to(ROOT)}"
        shutil.copy(Path(tmp) / "report.json", out_dir / f"{part}.json")
        shutil.copy(Path(tmp) / "report.md", out_dir / f"{part}.md")
        for png in Path(tmp).glob("*.png"):
            shutil.copy(png, out_dir / f"{part}-{png.name}")
        log.unlink()
    return f"{part}: {out_dir.relative_to(ROOT)}/{part}.json"


def objects_of(part: str, report: dict) -> str:
    """The object set a part evaluated: its ``--objects`` argument, else the model's trained set."""
    args = PARTS.get(part, [])
    return args[args.index("--objects") + 1] if "--objects" in args else report.get("trained_objects", "–")


def index_markdown() -> str:
    """``docs/results/README.md``: what each folder holds, from its reports."""
    lines = ["# Results of the shipped models", "",
             "Made by `python scripts/make_results.py run` (one folder per model and profile, one report per part of "
             "the suite) and `python scripts/make_results.py table`; nothing here is edited by hand. Simulation with "
             "the depth-noise model on; mean ± standard error (n).", "",
             "| folder | part | experiments | object set | counts | seed | wall time |", "|---|---|---|---|---|---|---|"]
    RESULTS.mkdir(parents=True, exist_ok=True)
    for folder in sorted(p for p in RESULTS.iterdir() if p.is_dir()):
        for report in sorted(folder.glob("*.json")):
            r = json.loads(report.read_text())
            counts = ", ".join(f"{e} {r.get('counts', {}).get(e, '?')}" for e in r.get("experiments", []))
            wall = r.get("wall_time_s")
            lines.append(f"| `{folder.name}` | [{report.stem}]({folder.name}/{report.stem}.md) | "
                         f"{', '.join(r.get('experiments', []))} | {objects_of(report.stem, r)} | {counts} | "
                         f"{r.get('seed', '–')} | {f'{wall / 60:.0f} min' if wall else '–'} |")
    return "\n".join(lines) + "\n"


def table(check: bool) -> int:
    from torchrl_pp.eval.results import fill_manifest, replace_block, results_table

    wanted = {README: replace_block(README.read_text(), results_table(RESULTS)),
              RESULTS / "README.md": index_markdown(),
              MANIFEST: fill_manifest(MANIFEST.read_text(), RESULTS)}
    if check:
        stale = [p for p, want in wanted.items() if not p.exists() or p.read_text() != want]
        for p in stale:
            print(f"{p.relative_to(ROOT)} disagrees with docs/results: run `python scripts/make_results.py table`")
        return 1 if stale else 0
    for path, text in wanted.items():
        path.write_text(text)
    print("wrote README.md's results table, docs/results/README.md and models/manifest.yaml's figures")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="evaluate a shipped model with a profile into docs/results/MODEL-PROFILE/")
    run.add_argument("--model", required=True, choices=sorted(MODEL_PARTS), help="a shipped model (models/MODEL.pt)")
    run.add_argument("--profile", required=True, help="a profile name (paper, aligned, full)")
    run.add_argument("--parts", nargs="+", choices=sorted(PARTS), help="the parts to run (default: the model's)")
    run.add_argument("--jobs", type=int, default=1, help="parts run side by side (one core each)")
    run.add_argument("--threads", type=int, default=1, help="torch threads per part")
    run.add_argument("--eval-args", default="", help="more eval arguments in one string, e.g. '--seed 10001'")
    tab = sub.add_parser("table", help="write the README's results table and docs/results/README.md")
    tab.add_argument("--check", action="store_true", help="only check that they agree with the reports")
    args = parser.parse_args(argv)
    if args.command == "table":
        return table(args.check)
    parts = args.parts or MODEL_PARTS[args.model]
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        for line in pool.map(lambda p: run_part(args.model, args.profile, p, threads=args.threads, extra=shlex.split(args.eval_args)),
                             parts):
            print(line, flush=True)
    return table(check=False)


if __name__ == "__main__":
    raise SystemExit(main())
