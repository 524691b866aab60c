"""The ``torchrl-pp`` command (also ``python -m torchrl_pp``).

Subcommands: ``train RECIPE [key=value ...]``, ``resume RUN_DIR``, ``eval CHECKPOINT [--profile NAME|FILE]
[profile.FIELD=VALUE ...]``, ``infer CHECKPOINT --grasp IMG --place IMG --goal IMG``, ``demo``, ``curves``,
``audit``, ``recipes``, ``models``.
Bad input ends with a one-line ``torchrl-pp: error: <problem> Fix: <fix>`` and exit code 2,
never a traceback; ``TORCHRL_PP_DEBUG=1`` shows the traceback too.
"""
from __future__ import annotations

import argparse
import os
import sys

from torchrl_pp.errors import UserError


def _train_epilog(recipe: str | None = None) -> str:
    """``train --help``'s list of fields: with ``recipe``, each with that recipe's value, else the global defaults."""
    from torchrl_pp.config.recipe import help_lines, load_recipe, recipe_names

    head = "recipes: " + ", ".join(recipe_names()) + " (or a path to a YAML file; `torchrl-pp recipes` says what each is for)\n\n"
    if recipe is None:
        return head + "overrides (key=value, dotted; values parsed as YAML), with the defaults:\n" + "\n".join(help_lines())
    try:
        cfg = load_recipe(recipe)
    except UserError as err:
        return head + f"({err})\n\noverrides, with the defaults:\n" + "\n".join(help_lines())
    return (head + f"overrides (key=value, dotted; values parsed as YAML), with the values of the recipe '{recipe}':\n"
            + "\n".join(help_lines(values=cfg)))


def _eval_epilog() -> str:
    """``eval --help``'s profiles (purpose, the whole suite's time) and profile fields."""
    from torchrl_pp.config.profile import profile_fields_help, profile_summaries

    lines = ["profiles (--profile NAME; the time of the whole suite at the default counts, on a 2-core CPU):"]
    for p in profile_summaries():
        lines.append(f"  {p['name']}: {p['purpose']}")
        lines.append(f"    suite: {p['suite']}")
        lines.append(f"    fields: {p['profile'].describe()}")
    lines += ["", "profile fields (profile.FIELD=VALUE; values parsed as YAML; default: the paper's cell):"]
    lines += profile_fields_help()
    return "\n".join(lines)


def _train_help_recipe(argv) -> str | None:
    """The recipe of ``train RECIPE ... --help`` (its values fill the field list), else ``None``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) < 2 or argv[0] != "train" or not ({"-h", "--help"} & set(argv)):
        return None
    words = [a for a in argv[1:] if not a.startswith("-") and "=" not in a]
    return words[0] if words else None


def build_parser(*, train_recipe: str | None = None) -> argparse.ArgumentParser:
    """The command's parser, one subparser per subcommand (``_add_<command>``).

    Args:
        train_recipe: ``train --help`` lists that recipe's values (default: the global defaults).

    Examples:
        >>> args = build_parser().parse_args(["eval", "models/general.pt", "--quick", "--only", "selection"])
        >>> args.command, args.quick, args.only, args.seed
        ('eval', True, ['selection'], 10000)
    """
    p = argparse.ArgumentParser(prog="torchrl-pp", description="Self-supervised precise pick-and-place (Berscheid et al. 2020) on TorchRL + SAPIEN.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_train(sub, train_recipe)
    _add_resume(sub)
    _add_eval(sub)
    _add_infer(sub)
    _add_demo(sub)
    _add_curves(sub)
    _add_audit(sub)
    _add_listings(sub)
    return p


def _add_train(sub, train_recipe: str | None) -> None:
    """``train RECIPE [key=value ...]``: run a recipe."""
    t = sub.add_parser("train", help="Train from a recipe.", formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_train_epilog(train_recipe), description="Run a recipe: collect with SAPIEN, train, checkpoint, evaluate.")
    t.add_argument("recipe", help="Recipe name (see below) or path to a YAML recipe.")
    t.add_argument("overrides", nargs="*", help="key=value overrides of recipe fields, e.g. collect.total_actions=200.")
    t.add_argument("--run-dir", default=None, help="Use this run folder instead of out_dir/name-<timestamp>.")
    t.add_argument("--no-eval", action="store_true", help="Skip the final evaluation table.")


def _add_resume(sub) -> None:
    """``resume RUN_DIR [key=value ...]``: continue a run from its last checkpoint."""
    r = sub.add_parser("resume", help="Continue a killed or finished run from its last checkpoint.")
    r.add_argument("run_dir", help="The run folder (holds config.yaml and checkpoints/).")
    r.add_argument("overrides", nargs="*", help="key=value overrides, e.g. collect.total_actions=2000 to extend a run.")
    r.add_argument("--no-eval", action="store_true", help="Skip the final evaluation table.")


def _add_eval(sub) -> None:
    """``eval CHECKPOINT ...``: the suite's flags (:meth:`torchrl_pp.eval.settings.SuiteSettings.from_args` reads them)."""
    e = sub.add_parser("eval", help="Evaluate a checkpoint (placement error, selection, insertion, ...).",
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_eval_epilog(),
                       description="The paper's experiments (§IV) in simulation, with the model acting as its profile says.")
    e.add_argument("checkpoint", help="A model file, a run folder, its checkpoints/ folder, or one checkpoint.")
    e.add_argument("overrides", nargs="*", metavar="profile.FIELD=VALUE",
                   help="Profile fields over the profile, e.g. profile.goal_prior_mm=25 (the fields are below).")
    e.add_argument("--profile", default=None, metavar="NAME|FILE",
                   help="How the models act and what the cell does: paper, aligned, full (below) or a YAML file of "
                        "fields (base: NAME starts it from one); default: the model's own (models/general.pt: full).")
    e.add_argument("--quick", action="store_true",
                   help="A small version of every experiment (tests, CI): under a minute on a 2-core CPU with the "
                        "quickstart's model (33-44 s measured); longer with the paper-size models/general.pt.")
    e.add_argument("--no-progress", action="store_true",
                   help="No progress bars (default: one per experiment on stderr, with counts and an ETA).")
    e.add_argument("--episodes", type=int, default=None, help="Scored placements per system, object set and setting (default 30; --quick 1).")
    e.add_argument("--objects", default=None, help="Object set or folder of meshes for the placement and selection experiments.")
    e.add_argument("--out", default=None, help="Report folder (default: CHECKPOINT's run folder/eval-<timestamp>).")
    e.add_argument("--seed", type=int, default=10_000, help="Evaluation seed (disjoint from training seeds).")
    e.add_argument("--no-noise", action="store_true", help="Switch the depth-camera noise model off.")
    e.add_argument("--only", nargs="+", default=None, metavar="EXP",
                   help="Run only these experiments: placement noise_off selection insertion tolerance multistep sequence.")
    e.add_argument("--no-baselines", action="store_true", help="Only the model (no separated, random, oracle).")
    e.add_argument("--no-clutter", action="store_true", help="Placement and insertion in isolation only.")
    e.add_argument("--no-isolation", action="store_true",
                   help="Placement and insertion in clutter only, on the same scenes as the whole suite's clutter cells.")
    e.add_argument("--clutter-cap", type=int, default=None, metavar="N",
                   help="At most N objects in a clutter grasp bin (default: the paper's 25 trained, 80 screws, 10 unknown).")
    e.add_argument("--proposal-seed", choices=("scene", "run"), default="scene",
                   help="scene (default): the policies' proposal draws are reseeded from each scene's seed, so every "
                        "experiment and cell reproduces alone; run: one stream through the whole evaluation, so each "
                        "experiment's draws depend on the ones before it.")
    e.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: the fastest where other jobs share the cores).")
    e.add_argument("--counts", nargs="+", default=None, metavar="EXP=N",
                   help="Episodes per experiment, e.g. selection=20 insertion=10 (defaults: placement=30 noise_off=30 "
                        "selection=50 insertion=20 tolerance=10 multistep=10 sequence=5).")


def _add_infer(sub) -> None:
    """``infer CHECKPOINT --grasp IMG --place IMG --goal IMG``: one grasp and place for three images."""
    i = sub.add_parser("infer", help="Choose a grasp and a place for three images and draw the heatmaps.")
    i.add_argument("checkpoint", help="A run folder, its checkpoints/ folder, or one checkpoint.")
    i.add_argument("--grasp", required=True, help="Grasp-bin heightmap: .npy (H,W) or (C,H,W) float metres, or 16-bit PNG in 0.1 mm.")
    i.add_argument("--place", required=True, help="Place-bin heightmap (same formats).")
    i.add_argument("--goal", required=True, help="Goal heightmap of the place bin (same formats).")
    i.add_argument("--out", default="infer.png", help="Picture with heatmaps, proposals and the chosen actions.")
    i.add_argument("--profile", default=None, metavar="NAME|FILE",
                   help="Act as this profile says (paper, aligned, full, or a YAML file); default: the model's own.")
    i.add_argument("overrides", nargs="*", metavar="profile.FIELD=VALUE",
                   help="Profile fields over it, e.g. profile.goal_prior_mm=25 (`torchrl-pp eval --help` lists them).")
    for k in ("grasp", "place", "goal"):
        i.add_argument(f"--fine-{k}", default=None, metavar="FILE",
                       help=f"With the profile's align_place or goal_prior_mm: the {k} image's heights at F times the resolution "
                            "(1 x F*110 x F*110, e.g. the camera's picture before it is scaled), read by them instead.")


def _add_demo(sub) -> None:
    """``demo``: oracle episodes with pictures."""
    d = sub.add_parser("demo", help="Oracle pick-and-place episodes with pictures (no training).")
    d.add_argument("--out", default="demo", help="Folder for the pictures.")
    d.add_argument("--seed", type=int, default=0, help="Scene seed.")
    d.add_argument("--objects", default="primitives", help="Object set or folder of meshes.")


def _add_curves(sub) -> None:
    """``curves RUN_DIR``: a run's learning curves."""
    c = sub.add_parser("curves", help="Plot a run's learning curves (grasp success, placement error, checkpoint selection, "
                                            "offline phase) as a PNG.")
    c.add_argument("run_dir", help="The run folder.")
    c.add_argument("--out", default=None, help="PNG path (default: RUN_DIR/curves.png).")


def _add_audit(sub) -> None:
    """``audit PATH``: a run's training samples against the paper's definitions."""
    a = sub.add_parser("audit", help="Audit a run's training samples against the paper's definitions "
                                         "(shares, positives, negatives, goals, keys) with a picture sheet.")
    a.add_argument("path", help="A run folder, or a transition-store folder (e.g. one recorded on a real cell).")
    a.add_argument("--batches", type=int, default=8, help="Batches drawn with the run's own sampler.")
    a.add_argument("--batch-size", type=int, default=128, help="Samples per batch.")
    a.add_argument("--seed", type=int, default=0, help="The draws' seed.")
    a.add_argument("--out", default=None, help="Folder for audit.json and samples.png (default: PATH/audit).")


def _add_listings(sub) -> None:
    """``recipes`` and ``models``: what is shipped."""
    sub.add_parser("recipes", help="The shipped recipes: what each is for and how long it takes here.")
    m = sub.add_parser("models", help="The shipped models: purpose, recipe, default profile, figures, size and sha256.")
    m.add_argument("--json", action="store_true", help="Print the same as JSON.")


def _disk_full(err: BaseException) -> bool:
    """Whether ``err`` comes from a full disk: ENOSPC, or torch.save's stream error while the disk is full."""
    import errno
    import shutil

    if isinstance(err, OSError):
        return err.errno == errno.ENOSPC
    return "iostream error" in str(err) and shutil.disk_usage(os.getcwd()).free < 64 * 2**20


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(train_recipe=_train_help_recipe(argv))
    # argparse stops filling a positional list at the first option (`resume --no-eval DIR k=v`
    # leaves k=v unrecognised): hand the key=value words that follow an option to the overrides
    args, extra = parser.parse_known_args(argv)
    if extra and args.command in ("eval", "infer"):
        from torchrl_pp.config.profile import legacy_flag_error

        err = legacy_flag_error(extra)
        if err is not None:
            print(f"torchrl-pp: error: {err}", file=sys.stderr)
            return 2
    if extra:
        if hasattr(args, "overrides") and all("=" in e and not e.startswith("-") for e in extra):
            args.overrides = list(args.overrides) + extra
        else:
            parser.error("unrecognized arguments: " + " ".join(extra))
    try:
        if args.command == "train":
            from torchrl_pp.config.recipe import load_recipe

            cfg = load_recipe(args.recipe, args.overrides)  # config errors before heavy imports
            from torchrl_pp.training.trainer import train

            train(cfg, run_dir=args.run_dir, evaluate=not args.no_eval)
        elif args.command == "resume":
            from torchrl_pp.training.trainer import resume

            resume(args.run_dir, overrides=args.overrides, evaluate=not args.no_eval)
        elif args.command == "eval":
            from torchrl_pp.eval.suite import evaluate_cli

            evaluate_cli(args)
        elif args.command == "infer":
            from torchrl_pp.cli.infer import infer_cli

            infer_cli(args)
        elif args.command == "demo":
            from torchrl_pp.envs.demo import render_demo

            path = render_demo(args.out, seed=args.seed, object_set=args.objects)
            print(f"wrote {path}")
        elif args.command == "curves":
            from torchrl_pp.record.curves import curves_cli

            curves_cli(args)
        elif args.command == "audit":
            from torchrl_pp.data.audit import audit_cli

            audit_cli(args)
        elif args.command == "recipes":
            from torchrl_pp.config.recipe import recipe_summaries

            rows = recipe_summaries()
            width = max(len(r["name"]) for r in rows)
            for r in rows:
                print(f"{r['name']:<{width}}  {r['purpose']}")
                print(f"{'':<{width}}  time: {r['time']}")
        elif args.command == "models":
            from torchrl_pp.nets.model_manifest import models_cli

            models_cli(args)
    except UserError as err:
        if os.environ.get("TORCHRL_PP_DEBUG"):
            raise
        print(f"torchrl-pp: error: {err}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as err:
        if os.environ.get("TORCHRL_PP_DEBUG") or not _disk_full(err):
            raise
        print("torchrl-pp: error: the disk is full (a file could not be written); what was stored and "
              "checkpointed before is kept. Fix: free disk space, then `torchrl-pp resume RUN_DIR`.", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("torchrl-pp: interrupted; `torchrl-pp resume RUN_DIR` continues from the last checkpoint", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
