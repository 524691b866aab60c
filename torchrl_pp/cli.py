"""The ``torchrl-pp`` command (also ``python -m torchrl_pp``).

Subcommands: ``train RECIPE [key=value ...]``, ``resume RUN_DIR``, ``eval CHECKPOINT``,
``infer CHECKPOINT --grasp IMG --place IMG --goal IMG``, ``demo``, ``recipes``.
Bad input ends with a one-line ``torchrl-pp: error: <problem> Fix: <fix>`` and exit code 2,
never a traceback; ``TORCHRL_PP_DEBUG=1`` shows the traceback too.
"""
from __future__ import annotations

import argparse
import os
import sys

from torchrl_pp.errors import UserError


def _train_epilog() -> str:
    from torchrl_pp.config import help_lines, recipe_names

    return ("recipes: " + ", ".join(recipe_names()) + " (or a path to a YAML file)\n\n"
            "overrides (key=value, dotted; values parsed as YAML):\n" + "\n".join(help_lines()))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="torchrl-pp", description="Self-supervised precise pick-and-place (Berscheid et al. 2020) on TorchRL + SAPIEN.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    t = sub.add_parser("train", help="Train from a recipe.", formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_train_epilog(), description="Run a recipe: collect with SAPIEN, train, checkpoint, evaluate.")
    t.add_argument("recipe", help="Recipe name (see below) or path to a YAML recipe.")
    t.add_argument("overrides", nargs="*", help="key=value overrides of recipe fields, e.g. collect.total_actions=200.")
    t.add_argument("--run-dir", default=None, help="Use this run folder instead of out_dir/name-<timestamp>.")
    t.add_argument("--no-eval", action="store_true", help="Skip the final evaluation table.")

    r = sub.add_parser("resume", help="Continue a killed or finished run from its last checkpoint.")
    r.add_argument("run_dir", help="The run folder (holds config.yaml and checkpoints/).")
    r.add_argument("overrides", nargs="*", help="key=value overrides, e.g. collect.total_actions=2000 to extend a run.")
    r.add_argument("--no-eval", action="store_true", help="Skip the final evaluation table.")

    e = sub.add_parser("eval", help="Evaluate a checkpoint (placement error, selection, insertion, ...).")
    e.add_argument("checkpoint", help="A run folder, its checkpoints/ folder, or one checkpoint.")
    e.add_argument("--quick", action="store_true",
                   help="A small version of every experiment (tests, CI): under a minute on a 2-core CPU "
                        "(33-44 s measured with models/quickstart.pt).")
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
    e.add_argument("--place-rotations", type=int, default=None, metavar="N",
                   help="Place angles over the full turn (0: the grasp's half turn); default: the recipe's policy.place_rotations.")
    e.add_argument("--rerank-top", type=int, default=None, metavar="K",
                   help="Re-rank the K best pairs with the model's Window Match NN (0: off); default: the recipe's policy.rerank_top.")
    e.add_argument("--rerank-merge-weight", type=float, default=None, metavar="W",
                   help="Re-ranked pairs score log psi + W log xi + log xi_w; default: the recipe's policy.rerank_merge_weight.")
    e.add_argument("--align-place", action=argparse.BooleanOptionalAction, default=None,
                   help="Refine the model's greedy places by laying the grasp image's heights onto the goal's object "
                        "(ours, over every turn); default: the recipe's policy.align_place.")
    e.add_argument("--align-fine", type=int, default=None, metavar="F",
                   help="With --align-place, the cameras also render heights F times finer and the alignment reads "
                        "those (1: the nets' 3.125 mm images); default: the recipe's policy.align_fine (3: 1.04 mm).")
    e.add_argument("--align-candidates", type=int, default=None, metavar="K",
                   help="With --align-place, where the chosen grasp's fit fails the alignment's check, try the next "
                        "grasps, K in all, and take the first that fits (1: off); default: the recipe's "
                        "policy.align_candidates.")
    e.add_argument("--avoid-failed-grasp", type=float, default=0.0, metavar="MM",
                   help="After a failed grasp, the models' next grasp keeps MM away from it (ours; 0: off, the paper): "
                        "a failed grasp often leaves a pile as it was, and the nets would choose a like grasp again.")
    e.add_argument("--avoid-memory", type=int, default=1, metavar="N",
                   help="With --avoid-failed-grasp: keep away from each of the last N failed grasps since a successful "
                        "one (1: the last only), so a try that sets several wrong objects back does not return to the first.")
    e.add_argument("--goal-prior", type=float, default=0.0, metavar="MM",
                   help="Keep the models' grasps within MM of where the goal's object's heights match best in the grasp "
                        "image (ours; 0: off, the paper; e.g. 20); with --avoid-failed-grasp, a match near a remembered "
                        "failed grasp gives way to the next: in a pile the nets often choose another object.")
    e.add_argument("--in-hand-look", action="store_true",
                   help="After the lift, look at the held object from under the hand and move the place so its "
                        "silhouette lands on the goal's (ours: the paper's cell has no such camera; on the "
                        "--align-fine pictures): the object's slide and turn between the closing jaws no longer count.")
    e.add_argument("--place-search", type=float, default=0.0, metavar="MM",
                   help="A guarded place (ours; 0: off, the paper's): the last 3 cm slower, stopping at a lighter touch, "
                        "and where it stops 1.5 mm above the height the aligned plan expects (a rim, not the goal's "
                        "surface), a spiral search out to MM for a point where it goes deeper (e.g. 2.8 for the peg board).")
    e.add_argument("--grasp-retries", type=int, default=0, metavar="N",
                   help="Insertion: a try whose grasp closes on nothing, or whose object the cell set back "
                        "(--reject-mismatch, --reject-height), acts again on the new images, up to N times (ours; 0: one action per try). "
                        "A wrong object placed stays a failure, as the paper counts it.")
    e.add_argument("--reject-mismatch", type=float, default=0.0, metavar="SHARE",
                   help="With --in-hand-look: where the held object's silhouette still differs from the goal's object on "
                        "more than SHARE of its pixels (another object), set it back where it lay (ours; 0: off; e.g. "
                        "0.04); with --grasp-retries the insertion then acts again.")
    e.add_argument("--reject-height", type=float, default=0.0, metavar="MM",
                   help="With --in-hand-look: also set back a held object whose height (its top before the grasp above "
                        "the underside the look sees) differs from the goal's object's by more than MM (ours; 0: off; "
                        "e.g. 3): undersides alike, such as a prism's and a cube's, differ in height.")
    e.add_argument("--proposal-seed", choices=("scene", "run"), default="scene",
                   help="scene (default): the policies' proposal draws are reseeded from each scene's seed, so every "
                        "experiment and cell reproduces alone; run: one stream through the whole evaluation, so each "
                        "experiment's draws depend on the ones before it.")
    e.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: the fastest where other jobs share the cores).")
    e.add_argument("--counts", nargs="+", default=None, metavar="EXP=N",
                   help="Episodes per experiment, e.g. selection=20 insertion=10 (defaults: placement=30 noise_off=30 "
                        "selection=50 insertion=20 tolerance=10 multistep=10 sequence=5).")

    i = sub.add_parser("infer", help="Choose a grasp and a place for three images and draw the heatmaps.")
    i.add_argument("checkpoint", help="A run folder, its checkpoints/ folder, or one checkpoint.")
    i.add_argument("--grasp", required=True, help="Grasp-bin heightmap: .npy (H,W) or (C,H,W) float metres, or 16-bit PNG in 0.1 mm.")
    i.add_argument("--place", required=True, help="Place-bin heightmap (same formats).")
    i.add_argument("--goal", required=True, help="Goal heightmap of the place bin (same formats).")
    i.add_argument("--out", default="infer.png", help="Picture with heatmaps, proposals and the chosen actions.")
    i.add_argument("--selection", default="greedy", choices=["greedy", "sample", "random"], help="Selection function.")
    i.add_argument("--proposals", type=int, default=None, help="N proposals (1 = separated); default: the recipe's.")
    i.add_argument("--place-rotations", type=int, default=None, metavar="N",
                   help="Place angles over the full turn (0: the grasp's half turn); default: the recipe's.")
    i.add_argument("--rerank-top", type=int, default=None, metavar="K",
                   help="Greedy: re-rank the K best pairs with the model's Window Match NN (0: off); default: the recipe's.")
    i.add_argument("--align-place", action=argparse.BooleanOptionalAction, default=None,
                   help="Greedy: refine the place by laying the grasp image's heights onto the goal's object (ours); "
                        "default: the recipe's policy.align_place.")
    i.add_argument("--align-candidates", type=int, default=None, metavar="K",
                   help="With --align-place, try up to K grasps until one's fit passes the alignment's check (1: off); "
                        "default: the recipe's policy.align_candidates.")
    i.add_argument("--goal-prior", type=float, default=0.0, metavar="MM",
                   help="Keep the grasp within MM of where the goal's object's heights match best in the grasp image "
                        "(ours; 0: off, the paper; e.g. 20).")
    for k in ("grasp", "place", "goal"):
        i.add_argument(f"--fine-{k}", default=None, metavar="FILE",
                       help=f"With --align-place or --goal-prior: the {k} image's heights at F times the resolution (1 x F*110 x F*110, "
                            "e.g. the camera's picture before it is scaled), read by the alignment instead.")

    d = sub.add_parser("demo", help="Oracle pick-and-place episodes with pictures (no training).")
    d.add_argument("--out", default="demo", help="Folder for the pictures.")
    d.add_argument("--seed", type=int, default=0, help="Scene seed.")
    d.add_argument("--objects", default="primitives", help="Object set or folder of meshes.")

    c = sub.add_parser("curves", help="Plot a run's learning curves (grasp success, placement error, checkpoint selection, "
                                            "offline phase) as a PNG.")
    c.add_argument("run_dir", help="The run folder.")
    c.add_argument("--out", default=None, help="PNG path (default: RUN_DIR/curves.png).")

    a = sub.add_parser("audit", help="Audit a run's training samples against the paper's definitions "
                                         "(shares, positives, negatives, goals, keys) with a picture sheet.")
    a.add_argument("path", help="A run folder, or a transition-store folder (e.g. one recorded on a real cell).")
    a.add_argument("--batches", type=int, default=8, help="Batches drawn with the run's own sampler.")
    a.add_argument("--batch-size", type=int, default=128, help="Samples per batch.")
    a.add_argument("--seed", type=int, default=0, help="The draws' seed.")
    a.add_argument("--out", default=None, help="Folder for audit.json and samples.png (default: PATH/audit).")

    sub.add_parser("recipes", help="List the shipped recipes.")
    return p


def _disk_full(err: BaseException) -> bool:
    """Whether ``err`` comes from a full disk: ENOSPC, or torch.save's stream error while the disk is full."""
    import errno
    import shutil

    if isinstance(err, OSError):
        return err.errno == errno.ENOSPC
    return "iostream error" in str(err) and shutil.disk_usage(os.getcwd()).free < 64 * 2**20


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    # argparse stops filling a positional list at the first option (`resume --no-eval DIR k=v`
    # leaves k=v unrecognised): hand the key=value words that follow an option to the overrides
    args, extra = parser.parse_known_args(argv)
    if extra:
        if hasattr(args, "overrides") and all("=" in e and not e.startswith("-") for e in extra):
            args.overrides = list(args.overrides) + extra
        else:
            parser.error("unrecognized arguments: " + " ".join(extra))
    try:
        if args.command == "train":
            from torchrl_pp.config import load_recipe

            cfg = load_recipe(args.recipe, args.overrides)  # config errors before heavy imports
            from torchrl_pp.trainer import train

            train(cfg, run_dir=args.run_dir, evaluate=not args.no_eval)
        elif args.command == "resume":
            from torchrl_pp.trainer import resume

            resume(args.run_dir, overrides=args.overrides, evaluate=not args.no_eval)
        elif args.command == "eval":
            from torchrl_pp.evaluate import evaluate_cli

            evaluate_cli(args)
        elif args.command == "infer":
            from torchrl_pp.infer_cli import infer_cli

            infer_cli(args)
        elif args.command == "demo":
            from torchrl_pp.envs.demo import render_demo

            path = render_demo(args.out, seed=args.seed, object_set=args.objects)
            print(f"wrote {path}")
        elif args.command == "curves":
            from torchrl_pp.curves import curves_cli

            curves_cli(args)
        elif args.command == "audit":
            from torchrl_pp.audit import audit_cli

            audit_cli(args)
        elif args.command == "recipes":
            from torchrl_pp.config import recipe_names

            print("\n".join(recipe_names()))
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
